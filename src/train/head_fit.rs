//! Heads fitted on frozen features (linear probing, the LP of LP-FT: Kumar et al., ICLR 2022).
//!
//! The backbone runs once over every image of a pair set in evaluation mode, under the
//! batch-norm statistics the evaluation uses, and its 960 pooled features per image are kept
//! on the host; the heads are then fitted with their own Adam on the cached 1 920-feature
//! pairs under the paper's loss. A head step is two small GEMMs a head instead of a backbone
//! pass, so thousands of them cost seconds, on far more pairs than fine-tuning can see. The
//! backbone is not touched. `tools/head_fit.py` is the same procedure in PyTorch.

use serde::{Deserialize, Serialize};

pub use super::head_fitter::{FitHeads, PairFeatures};
use super::head_fitter::{FitLayout, HeadFitter};
use super::reuse::{Fingerprint, Kept};
use crate::data::dataset::PairSet;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::{Mode, RelMobNet, FEATURES};
use crate::pose::LabelSet;
use crate::rng::Rng;
use crate::tensor::Tensor;

/// How a head fit runs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadFitConfig {
    /// Training pairs the fit sees (a seeded sample of the split, the training pairs among
    /// them); `None`: every training pair.
    pub pairs: Option<usize>,
    /// Adam steps.
    pub steps: usize,
    /// Pairs per step.
    pub batch: usize,
    /// Adam's learning rate.
    pub lr: f64,
}

impl HeadFitConfig {
    /// The fit in words: "4000 pairs, 500 Adam steps of 256 at lr 0.001".
    pub fn describe(&self) -> String {
        let pairs = self.pairs.map_or("every training pair".to_string(), |n| format!("{n} pairs"));
        format!("{pairs}, {} Adam steps of {} at lr {}", self.steps, self.batch, self.lr)
    }

    pub fn validate(&self) -> Result<()> {
        if self.pairs == Some(0) || self.steps == 0 || self.batch == 0 || !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "a head fit needs positive pairs, steps, batch and learning rate (got {self:?})"
            )));
        }
        Ok(())
    }
}

/// The pooled backbone features of every image of `set`, in evaluation mode under the model's
/// current running statistics: `FEATURES` values per image, in `set.images` order.
pub fn image_features(gpu: &Gpu, model: &RelMobNet, set: &PairSet, batch: usize) -> Result<Vec<f32>> {
    let _g = crate::autograd::no_grad();
    // The model does not change during the pass: each layer folds its batch norm once.
    let _folds = crate::nn::keep_folds();
    let (w, h) = set.image_size();
    let mut out = Vec::with_capacity(set.images.len() * FEATURES);
    for chunk in set.images.chunks(batch.max(1)) {
        let mut x = Vec::with_capacity(chunk.len() * 3 * w * h);
        chunk.iter().for_each(|im| x.extend_from_slice(&im.data));
        let x = Tensor::from_slice(gpu, &x, [chunk.len(), 3, h, w])?;
        let f = model.features.forward(&x, Mode::Eval)?;
        let pooled = crate::ops::pool::adaptive_avg_pool2d(&f, 1, 1)?;
        out.extend(pooled.to_vec()?);
    }
    Ok(out)
}

/// [`image_features`] of a model whose backbone has a fixed prefix: its kept outputs per frame
/// (`prefix_cache`), then the backbone from there; the same values.
fn image_features_after_prefix(gpu: &Gpu, model: &mut RelMobNet, set: &PairSet, batch: usize) -> Result<Vec<f32>> {
    let _g = crate::autograd::no_grad();
    let _folds = crate::nn::keep_folds();
    let k = model.features.fixed_prefix;
    let mut out = Vec::with_capacity(set.images.len() * FEATURES);
    let images: Vec<usize> = (0..set.images.len()).collect();
    for chunk in images.chunks(batch.max(1)) {
        let x = super::prefix_cache::prefix_outputs(gpu, model, set, chunk)?;
        let f = model.features.forward_from(k, &x, Mode::Eval)?;
        out.extend(crate::ops::pool::adaptive_avg_pool2d(&f, 1, 1)?.to_vec()?);
    }
    Ok(out)
}

/// Images a feature pass runs at once: more than a training micro-batch, since evaluation
/// keeps no activations for a backward pass, and small planes fill the GPU better in bulk.
pub const FEATURE_BATCH: usize = 32;

/// Feature passes a thread keeps (12–14 MB each for the built-in scene's fit sets, 2 MB for its
/// test set): an experiment's two-stage run makes seven before the one-stage run asks for its
/// first two again (the fit set's and the test set's under the pretrained backbone).
const KEPT_FEATURES: usize = 8;

thread_local! {
    static LAST_FEATURES: std::cell::RefCell<Kept<std::sync::Arc<Vec<f32>>>> =
        const { std::cell::RefCell::new(Kept::new(KEPT_FEATURES)) };
}

/// Whether [`cached_image_features`] ran the backbone or reused kept features.
pub use super::reuse::Source as FeatureSource;

/// [`image_features`] of a pair set, reused when one of this thread's last KEPT_FEATURES calls
/// saw the same backbone (weights and statistics, bit for bit) over the same pairs at the same
/// height (`train::reuse`).
pub fn cached_image_features(
    gpu: &Gpu,
    model: &mut RelMobNet,
    set: &PairSet,
    height: usize,
) -> Result<(std::sync::Arc<Vec<f32>>, FeatureSource)> {
    let key = fingerprint(model, set, height)?;
    if let Some(features) = LAST_FEATURES.with_borrow(|kept| kept.find(key)) {
        return Ok((features, FeatureSource::Reused));
    }
    let features = std::sync::Arc::new(match model.features.fixed_prefix {
        0 => image_features(gpu, model, set, FEATURE_BATCH)?,
        _ => image_features_after_prefix(gpu, model, set, FEATURE_BATCH)?,
    });
    LAST_FEATURES.with_borrow_mut(|kept| kept.keep(key, features.clone()));
    Ok((features, FeatureSource::Computed))
}

/// The backbone's parameters and buffers (their bits), the pairs' images and the input
/// height: equal fingerprints, equal features.
fn fingerprint(model: &mut RelMobNet, set: &PairSet, height: usize) -> Result<u64> {
    let mut h = Fingerprint::new();
    h.eat_backbone(model, true)?;
    h.eat_pairs(set, 0..set.samples.len());
    h.eat(&(height as u64).to_le_bytes());
    Ok(h.finish())
}

/// Fits `which` heads of `model` on the cached `features` of `set`'s images ([`image_features`])
/// against `labels`, from their current weights, with a fresh Adam. Returns the mean loss per
/// pair over the last steps (up to 50).
pub fn fit_heads(
    gpu: &Gpu,
    model: &mut RelMobNet,
    set: &PairSet,
    (features, labels): (&[f32], LabelSet),
    which: FitHeads,
    cfg: &HeadFitConfig,
    seed: u64,
) -> Result<f64> {
    fit_heads_in(gpu, model, set, (features, labels), (which, FitLayout::KMajor), cfg, seed)
}

/// [`fit_heads`] in a given layout (tests and benchmarks compare the two).
#[doc(hidden)]
pub fn fit_heads_in(
    gpu: &Gpu,
    model: &mut RelMobNet,
    set: &PairSet,
    (features, labels): (&[f32], LabelSet),
    (which, layout): (FitHeads, FitLayout),
    cfg: &HeadFitConfig,
    seed: u64,
) -> Result<f64> {
    cfg.validate()?;
    check_features("fit_heads", set, features)?;
    let mut fitter = HeadFitter::new(model, which, cfg.lr, layout)?;
    let mut order = PairOrder::new(set.samples.len(), seed);
    let mut tail = Vec::new();
    for step in 0..cfg.steps {
        let idx = order.next(cfg.batch);
        let loss = fitter.step(gpu, model, &pair_batch(set, features, &idx, labels))?;
        gpu.submit()?;
        if step + 50 >= cfg.steps {
            tail.push((loss.read_async()?, idx.len()));
        }
    }
    fitter.finish(model)?;
    let (mut sum, mut pairs) = (0.0, 0usize);
    for (read, n) in tail {
        sum += bytemuck::pod_read_unaligned::<f32>(&read.wait()?[..4]) as f64;
        pairs += n;
    }
    let mean = sum / pairs.max(1) as f64;
    if !mean.is_finite() {
        return Err(Error::NonFinite(format!("the head fit's loss is {mean} (lr {})", cfg.lr)));
    }
    Ok(mean)
}

/// An error naming `op` where `features` is not `FEATURES` values for each of the set's images.
pub(crate) fn check_features(op: &'static str, set: &PairSet, features: &[f32]) -> Result<()> {
    if features.len() != set.images.len() * FEATURES {
        return Err(Error::shape(
            op,
            format!("{} cached features for {} images of {FEATURES}", features.len(), set.images.len()),
        ));
    }
    Ok(())
}

/// The cached features of pairs `idx` side by side ([f(image 1), f(image 2)]) and their labels
/// (`features` holding `FEATURES` values for each of the set's images).
pub fn pair_batch(set: &PairSet, features: &[f32], idx: &[usize], labels: LabelSet) -> PairFeatures {
    let (mut x, mut t, mut q) = (Vec::new(), Vec::new(), Vec::new());
    let of = |image: usize| &features[image * FEATURES..(image + 1) * FEATURES];
    for &i in idx {
        let s = &set.samples[i];
        x.extend_from_slice(of(s.image1));
        x.extend_from_slice(of(s.image2));
        let (lt, lq) = labels.label(&s.rel);
        t.extend_from_slice(&lt);
        q.extend_from_slice(&lq);
    }
    (x, t, q)
}

/// Epochs of seeded shuffles, dealt out in batches (a batch never straddles two epochs).
struct PairOrder {
    rng: Rng,
    n: usize,
    left: Vec<usize>,
}

impl PairOrder {
    fn new(n: usize, seed: u64) -> PairOrder {
        PairOrder { rng: Rng::new(seed ^ 0x4ead_f17), n, left: Vec::new() }
    }

    fn next(&mut self, batch: usize) -> Vec<usize> {
        if self.left.is_empty() {
            self.left = (0..self.n).collect();
            self.rng.shuffle(&mut self.left);
        }
        let take = batch.min(self.left.len());
        self.left.split_off(self.left.len() - take)
    }
}
