//! The fixed prefix's output per frame (`--freeze-blocks K`), kept on the host. A frozen
//! prefix normalises by fixed statistics, so what it gives a frame depends on the frame alone:
//! the feature passes and recalibrations after the first step compute it once per frame and
//! then run the backbone from `features.K` on (`MobileNetV3Large::forward_from`), the same
//! values as the whole forward. At 96×170 that is 80 × 6 × 11 values a frame for K = 8.
//!
//! Kept per thread for one prefix at a time, keyed by the prefix's values (its length, its
//! parameters' and statistics' bits: a two-stage and a one-stage run from the same start
//! freeze the same prefix) and the frame's scene, name and size; up to [`BUDGET_BYTES`],
//! beyond which frames are computed each time. The values are read once per set of tensor
//! identities (a frozen tensor is never written in place; loading or replacing one makes a
//! new one), not once per batch.

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::Arc;

use crate::data::dataset::PairSet;
use crate::error::Result;
use crate::gpu::Gpu;
use crate::nn::{Module, RelMobNet, Slot};
use crate::tensor::Tensor;

/// Host memory the kept outputs may take (the built-in scene's 4 094 frames take 86 MB at 96×170).
pub const BUDGET_BYTES: usize = 1 << 30;

/// Frames the prefix runs over at once when it computes the missing ones.
const PREFIX_BATCH: usize = 32;

/// A frame: its scene, name and image size.
type FrameKey = (String, String, usize, usize);

struct Kept {
    /// The prefix these outputs are of (`prefix_key`).
    key: u64,
    frames: HashMap<FrameKey, Arc<Vec<f32>>>,
    bytes: usize,
}

thread_local! {
    static KEPT: RefCell<Option<Kept>> = const { RefCell::new(None) };
    /// The value key of the last prefix seen, by its tensors' identities.
    static LAST_KEY: RefCell<Option<(Vec<u64>, u64)>> = const { RefCell::new(None) };
}

/// The key of a model's fixed prefix: FNV-1a of its length and of every parameter and
/// statistic in it, read from the device when these tensors were not seen last time.
fn prefix_key(model: &mut RelMobNet, gpu: &Gpu) -> Result<u64> {
    let k = model.features.fixed_prefix;
    let mut tensors = Vec::new();
    model.features.visit("features", &mut |name, slot| {
        let index: Option<usize> = name.strip_prefix("features.").and_then(|n| n.split('.').next()?.parse().ok());
        if let (true, Slot::Param(t) | Slot::Buffer(t)) = (index.is_some_and(|i| i < k), slot) {
            tensors.push(t.clone());
        }
    });
    let ids: Vec<u64> = [k as u64, gpu.context_id() as u64].into_iter().chain(tensors.iter().map(Tensor::id)).collect();
    if let Some(key) = LAST_KEY.with_borrow(|last| last.as_ref().filter(|(i, _)| *i == ids).map(|(_, key)| *key)) {
        return Ok(key);
    }
    let mut h = super::reuse::Fingerprint::new();
    h.eat(&(k as u64).to_le_bytes());
    for t in &tensors {
        h.eat(bytemuck::cast_slice(&t.to_vec()?));
    }
    let key = h.finish();
    LAST_KEY.with_borrow_mut(|last| *last = Some((ids, key)));
    Ok(key)
}

/// Each image of `set` named by the first pair that uses it: (scene index, frame name).
fn frame_names(set: &PairSet) -> Vec<Option<(usize, &str)>> {
    let mut names = vec![None; set.images.len()];
    for s in &set.samples {
        for (image, name) in [(s.image1, &s.name1), (s.image2, &s.name2)] {
            names[image].get_or_insert((s.scene, name.as_str()));
        }
    }
    names
}

/// The input of `features.K` (K = the model's fixed prefix, at least 1) for the images
/// `images` of `set`, stacked in that order as one [n, C, h, w] tensor: the kept outputs, the
/// missing ones computed in evaluation mode (and kept, within the budget).
pub fn prefix_outputs(gpu: &Gpu, model: &mut RelMobNet, set: &PairSet, images: &[usize]) -> Result<Tensor> {
    let key = prefix_key(model, gpu)?;
    let names = frame_names(set);
    // An image no pair names has no key: computed, never kept.
    let frame = |i: usize| {
        let (scene, name) = names[i]?;
        Some((set.scene_names[scene].clone(), name.to_string(), set.images[i].width, set.images[i].height))
    };
    let mut found: Vec<Option<Arc<Vec<f32>>>> = KEPT.with_borrow(|kept| match kept {
        Some(k) if k.key == key => images.iter().map(|&i| frame(i).and_then(|f| k.frames.get(&f).cloned())).collect(),
        _ => vec![None; images.len()],
    });
    let dims = prefix_dims(model, set);
    let missing: Vec<usize> = (0..images.len()).filter(|&j| found[j].is_none()).collect();
    for chunk in missing.chunks(PREFIX_BATCH) {
        let outputs = run_prefix(gpu, model, set, &chunk.iter().map(|&j| images[j]).collect::<Vec<_>>(), dims)?;
        for (&j, out) in chunk.iter().zip(outputs) {
            found[j] = Some(keep(key, frame(images[j]), out));
        }
    }
    let mut x = Vec::with_capacity(images.len() * dims.iter().product::<usize>());
    found.iter().for_each(|f| x.extend_from_slice(f.as_ref().expect("every frame found or computed")));
    Tensor::from_slice(gpu, &x, [images.len(), dims[0], dims[1], dims[2]])
}

/// The prefix over `images` of `set`: one output of `dims` ([C, h, w]) per image.
fn run_prefix(
    gpu: &Gpu,
    model: &RelMobNet,
    set: &PairSet,
    images: &[usize],
    dims: [usize; 3],
) -> Result<Vec<Vec<f32>>> {
    let _g = crate::autograd::no_grad();
    let (w, h) = set.image_size();
    let mut x = Vec::with_capacity(images.len() * 3 * w * h);
    images.iter().for_each(|&i| x.extend_from_slice(&set.images[i].data));
    let x = Tensor::from_slice(gpu, &x, [images.len(), 3, h, w])?;
    let y = model.features.prefix_forward(&x)?;
    if y.dims()[1..] != dims {
        return Err(crate::error::Error::shape(
            "prefix_cache",
            format!("the prefix gave {}, its shape walk [_, {}, {}, {}]", y.shape(), dims[0], dims[1], dims[2]),
        ));
    }
    Ok(y.to_vec()?.chunks(dims.iter().product()).map(<[f32]>::to_vec).collect())
}

/// [C, h, w] of the prefix's output at `set`'s image size (a shape walk, no pass).
fn prefix_dims(model: &RelMobNet, set: &PairSet) -> [usize; 3] {
    let (w, h) = set.image_size();
    let shapes = crate::nn::backbone_shapes(h, w);
    match model.features.fixed_prefix.min(crate::nn::FIXABLE) {
        1 => [16, shapes.stem.0, shapes.stem.1],
        k => {
            let b = &shapes.blocks[k - 2];
            [b.config.output, b.oh, b.ow]
        }
    }
}

/// Keeps `out` for `frame` under `key` (dropping another prefix's outputs), within the budget.
fn keep(key: u64, frame: Option<FrameKey>, out: Vec<f32>) -> Arc<Vec<f32>> {
    let out = Arc::new(out);
    let Some(frame) = frame else { return out };
    KEPT.with_borrow_mut(|kept| {
        if kept.as_ref().is_none_or(|k| k.key != key) {
            *kept = Some(Kept { key, frames: HashMap::new(), bytes: 0 });
        }
        let k = kept.as_mut().expect("set above");
        let size = out.len() * 4;
        if k.bytes + size <= BUDGET_BYTES && k.frames.insert(frame, out.clone()).is_none() {
            k.bytes += size;
        }
    });
    out
}

/// Frames this thread keeps now (tests).
#[doc(hidden)]
pub fn kept_frames() -> usize {
    KEPT.with_borrow(|kept| kept.as_ref().map_or(0, |k| k.frames.len()))
}
