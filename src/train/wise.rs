//! Weight-space ensembling of the fine-tuned backbone with the one the run started from
//! (WiSE-FT: Wortsman et al., "Robust fine-tuning of zero-shot models", CVPR 2022): before
//! the final head fit, each backbone parameter w becomes w0 + α·(w − w0). Fine-tuning on
//! metric translations teaches translation and erases the pretrained backbone's rotation
//! features (docs/TRAINING.md); the interpolated backbone keeps part of both, and the heads
//! are then fitted on its features. The batch-norm statistics are recalibrated afterwards
//! (they are buffers, not parameters, and are not interpolated).

use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::{Module, RelMobNet, Slot};
use crate::tensor::Tensor;
use crate::weights;

use super::config::TrainConfig;

/// The backbone a run started from: a fresh model from its seed with `--weights` loaded, as
/// the run itself began (so a resumed run finds the same start).
pub fn starting_model(gpu: &Gpu, cfg: &TrainConfig) -> Result<RelMobNet> {
    let mut model = RelMobNet::new(gpu, cfg.seed)?;
    if let Some(path) = &cfg.weights {
        weights::load_start(gpu, &mut model, path)?;
    }
    Ok(model)
}

/// Moves every backbone parameter of `model` to w0 + alpha·(w − w0), w0 being `start`'s; one
/// equal to its start stays the same tensor. Returns the number of tensors moved.
pub fn interpolate_backbone(model: &mut RelMobNet, start: &mut RelMobNet, alpha: f64) -> Result<usize> {
    let mut from = Vec::new();
    start.features.visit("features", &mut |name, slot| {
        if let Slot::Param(t) = slot {
            from.push((name, t.clone()));
        }
    });
    let mut moved = Vec::new();
    model.features.visit("features", &mut |name, slot| {
        if let Slot::Param(t) = slot {
            moved.push((name, t));
        }
    });
    if moved.len() != from.len() {
        return Err(Error::InvalidArgument(format!(
            "WiSE-FT: the model has {} backbone parameters, its start {}",
            moved.len(),
            from.len()
        )));
    }
    let mut changed = 0;
    for ((name, w), (start_name, w0)) in moved.iter_mut().zip(&from) {
        if *name != *start_name || w.dims() != w0.dims() {
            return Err(Error::InvalidArgument(format!(
                "WiSE-FT: {name} {} does not match the start's {start_name} {}",
                w.shape(),
                w0.shape()
            )));
        }
        let (now, then) = (w.to_vec()?, w0.to_vec()?);
        if now == then {
            // Not moved by the fine-tuning (a frozen block): kept as the same tensor.
            continue;
        }
        let mixed: Vec<f32> =
            now.iter().zip(&then).map(|(&w, &w0)| (w0 as f64 + alpha * (w as f64 - w0 as f64)) as f32).collect();
        let mixed = Tensor::from_slice(w.gpu(), &mixed, w.shape().clone())?;
        **w = if w.requires_grad() { mixed.requires_grad_leaf() } else { mixed };
        changed += 1;
    }
    Ok(changed)
}
