//! The training step, written once: forward over the micro-batches of a batch (both
//! branches stacked), the pose loss, backward accumulating the gradients, one Adam update,
//! one submit; the loss and the non-finite-gradient flags come back in one wait. The
//! trainer, `relmobnet bench`, `examples/profile_step.rs` and the tests all call it.

use crate::autograd::Grads;
use crate::data::dataset::Batch;
use crate::error::{Error, Result};
use crate::gpu::{Gpu, PendingRead};
use crate::nn::{Mode, Module, RelMobNet};
use crate::optim::{Adam, AdamConfig};
use crate::tensor::Tensor;

/// A model and its optimizer.
pub struct Trainer {
    pub model: RelMobNet,
    pub adam: Adam,
    /// The backbone's learning rate as a share of the heads' (1: one rate, the paper's).
    pub backbone_lr_scale: f64,
    /// The whole step's learning-rate factor (a warm-up sets it below 1).
    pub lr_factor: f64,
}

/// What a step reports once its readbacks arrived.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOutcome {
    /// Σ of the per-pair losses over the batch (`translation_sum + rotation_sum`).
    pub loss_sum: f64,
    /// Σ over the batch of the translation term ‖t̂ − t‖.
    pub translation_sum: f64,
    /// Σ over the batch of the rotation term ‖q̂ − q‖.
    pub rotation_sum: f64,
    /// Indices into [`Trainer::parameters`] of the tensors whose gradient was not finite.
    pub nonfinite: Vec<usize>,
}

/// A recorded and submitted step whose loss and flags are still on their way.
pub struct PendingStep {
    losses: Vec<PendingRead>,
    flags: Option<PendingRead>,
}

impl PendingStep {
    pub fn wait(self) -> Result<StepOutcome> {
        let (mut translation_sum, mut rotation_sum) = (0.0, 0.0);
        for read in self.losses {
            let bytes = read.wait()?;
            translation_sum += bytemuck::pod_read_unaligned::<f32>(&bytes[..4]) as f64;
            rotation_sum += bytemuck::pod_read_unaligned::<f32>(&bytes[4..8]) as f64;
        }
        let nonfinite = match self.flags {
            Some(pending) => Adam::nonfinite_indices(&pending.wait()?),
            None => Vec::new(),
        };
        Ok(StepOutcome { loss_sum: translation_sum + rotation_sum, translation_sum, rotation_sum, nonfinite })
    }
}

impl Trainer {
    /// A trainer with a fresh Adam at `lr` (PyTorch's other defaults).
    pub fn new(model: RelMobNet, lr: f64) -> Result<Trainer> {
        let adam = Adam::new(AdamConfig { lr, ..AdamConfig::default() })?;
        Ok(Trainer { model, adam, backbone_lr_scale: 1.0, lr_factor: 1.0 })
    }

    /// Starts the optimizer afresh (each stage fine-tunes with a new Adam).
    pub fn reset_optimizer(&mut self) -> Result<()> {
        self.adam = Adam::new(self.adam.config)?;
        Ok(())
    }

    /// The parameters in the order the step's flags refer to.
    pub fn parameters(&mut self) -> Vec<(String, Tensor)> {
        self.model.parameters()
    }

    /// Records one optimizer step over `micro_batches` (the gradients of all of them summed,
    /// batch-norm statistics per micro-batch) and submits it.
    pub fn record_step(&mut self, gpu: &Gpu, micro_batches: &[Batch]) -> Result<PendingStep> {
        if micro_batches.is_empty() {
            return Err(Error::InvalidArgument("a training step needs at least one pair".into()));
        }
        let params = self.model.parameters();
        let param_refs: Vec<&Tensor> = params.iter().map(|(_, t)| t).collect();
        let mut grads = Grads::new();
        let mut losses = Vec::with_capacity(micro_batches.len());
        for b in micro_batches {
            let pairs = b.dims[0] / 2;
            let x = Tensor::from_slice(gpu, &b.images, b.dims)?;
            let tt = Tensor::from_slice(gpu, &b.t, [pairs, 3])?;
            let tq = Tensor::from_slice(gpu, &b.q, [pairs, 4])?;
            let out = self.model.forward_stacked(&x, Mode::Train)?;
            let d = crate::ops::loss::pose_distances(&out.translation, &out.rotation, &tt, &tq)?;
            crate::ops::reduce::sum(&d)?.backward_into(&mut grads)?;
            // [Σ‖t̂ − t‖, Σ‖q̂ − q‖]: the two terms apart, read back instead of their sum.
            losses.push(crate::ops::reduce::sum_axis(&d.detach(), 0)?);
        }
        let scales: Vec<f64> = if self.backbone_lr_scale == 1.0 && self.lr_factor == 1.0 {
            Vec::new()
        } else {
            let backbone = |name: &str| if name.starts_with("features.") { self.backbone_lr_scale } else { 1.0 };
            params.iter().map(|(name, _)| self.lr_factor * backbone(name)).collect()
        };
        self.adam.step_scaled(&param_refs, &grads, &scales)?;
        gpu.submit()?;
        let flags = self.adam.nonfinite_flags().map(|f| f.read_async()).transpose()?;
        let losses = losses.iter().map(|l| l.read_async()).collect::<Result<Vec<_>>>()?;
        Ok(PendingStep { losses, flags })
    }

    /// [`Trainer::record_step`], waited for.
    pub fn step(&mut self, gpu: &Gpu, micro_batches: &[Batch]) -> Result<StepOutcome> {
        self.record_step(gpu, micro_batches)?.wait()
    }
}
