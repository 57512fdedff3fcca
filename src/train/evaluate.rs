//! Running a model over a pair set: per-pair results and the mean loss (evaluation mode),
//! and batch-norm recalibration over the training set.

use crate::data::dataset::PairSet;
use crate::error::Result;
use crate::eval::PairResult;
use crate::gpu::Gpu;
use crate::nn::{Mode, RelMobNet, FEATURES};
use crate::pose::LabelSet;
use crate::tensor::Tensor;
use crate::train::head_fit;
use crate::train::reuse::{Fingerprint, Kept, Source};

/// Runs the model over a pair set in evaluation mode: per-pair results and the mean loss
/// against `labels` (the loss kernel's, as in training). The backbone runs once per image,
/// not once per pair side ([`head_fit::image_features`]): in evaluation mode an image's
/// features do not depend on its batch, and a test set's pairs share their frames (500 of the
/// built-in scene's pairs use 494 frames, where a pair-by-pair pass runs 1 000 images).
/// The heads then run on [`HEAD_BATCH`] pairs of cached features at a time.
pub fn evaluate(gpu: &Gpu, model: &RelMobNet, set: &PairSet, labels: LabelSet) -> Result<(Vec<PairResult>, f64)> {
    let features = head_fit::image_features(gpu, model, set, head_fit::FEATURE_BATCH)?;
    evaluate_features(gpu, model, set, &features, labels)
}

/// Pairs the heads take at once in an evaluation: two [n, 1 920] · [1 920, 1 024] GEMMs, with
/// one readback a batch.
pub const HEAD_BATCH: usize = 256;

/// [`evaluate`] on the per-image `features` of `set` ([`head_fit::image_features`]).
pub fn evaluate_features(
    gpu: &Gpu,
    model: &RelMobNet,
    set: &PairSet,
    features: &[f32],
    labels: LabelSet,
) -> Result<(Vec<PairResult>, f64)> {
    head_fit::check_features("evaluate_features", set, features)?;
    let _g = crate::autograd::no_grad();
    let mut results = Vec::with_capacity(set.samples.len());
    let mut total_loss = 0.0;
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    for chunk in idx.chunks(HEAD_BATCH) {
        let (x, t, q) = head_fit::pair_batch(set, features, chunk, labels);
        let n = chunk.len();
        let x = Tensor::from_slice(gpu, &x, [n, 2 * FEATURES])?;
        let (tt, tq) = (Tensor::from_slice(gpu, &t, [n, 3])?, Tensor::from_slice(gpu, &q, [n, 4])?);
        let (translation, rotation) = model.heads_forward(&x)?;
        let loss = crate::ops::loss::pose_loss(&translation, &rotation, &tt, &tq)?;
        // One readback a batch: [t of every pair | q of every pair | the batch's loss].
        let flat = crate::ops::layout::concat_batch(&[
            &translation.reshape([3 * n])?,
            &rotation.reshape([4 * n])?,
            &loss.reshape([1])?,
        ])?;
        let values: Vec<f32> = flat.to_vec()?;
        let (t, rest) = values.split_at(3 * n);
        let (q, loss) = rest.split_at(4 * n);
        total_loss += loss[0] as f64;
        for (k, &i) in chunk.iter().enumerate() {
            let tp = [t[3 * k] as f64, t[3 * k + 1] as f64, t[3 * k + 2] as f64];
            let qp = [q[4 * k] as f64, q[4 * k + 1] as f64, q[4 * k + 2] as f64, q[4 * k + 3] as f64];
            let s = &set.samples[i];
            // Errors are against the label set's translation (unit vectors in stage 1).
            let mut truth = s.rel;
            if labels == LabelSet::UnitTranslation {
                let n = truth.translation.length();
                if n > 1e-12 {
                    truth.translation /= n;
                }
            }
            results.push(PairResult::new(&set.scene_names[s.scene], &s.name1, &s.name2, &truth, tp, qp));
        }
    }
    Ok((results, total_loss / set.samples.len().max(1) as f64))
}

/// The training pairs a recalibration runs over, in the order it batches them: `pairs` of
/// them (all when `None`) drawn uniformly at random over the whole set, every scene and walk,
/// with a seeded shuffle. A pair set is stored sorted by (scene, frame), so its first pairs
/// are neighbours on one walk of the first scene: never a sample.
pub fn recalibration_sample(set_len: usize, pairs: Option<usize>, seed: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..set_len).collect();
    crate::rng::Rng::new(seed ^ 0xba7c_4a11).shuffle(&mut order);
    order.truncate(pairs.unwrap_or(usize::MAX).min(set_len));
    order
}

/// Recomputes every batch-norm running statistic over a random sample of `pairs` training
/// pairs ([`recalibration_sample`]; all when `None`) as a cumulative average (PyTorch's
/// momentum = None), then restores the layers' momentum. Returns the number of pairs used.
/// The backbone's fixed prefix (`MobileNetV3Large::fixed_prefix`) keeps its statistics: the
/// layers after it are recalibrated on what it gives under them.
pub fn recalibrate_batch_norm(
    gpu: &Gpu,
    model: &mut RelMobNet,
    train: &PairSet,
    pairs: Option<usize>,
    batch: usize,
    seed: u64,
) -> Result<usize> {
    let sample = recalibration_sample(train.samples.len(), pairs, seed);
    recalibrate_over(gpu, model, train, &sample, batch)?;
    Ok(sample.len())
}

/// [`recalibrate_batch_norm`] over the pairs `sample` of `train`, in batches of `batch`.
fn recalibrate_over(gpu: &Gpu, model: &mut RelMobNet, train: &PairSet, sample: &[usize], batch: usize) -> Result<()> {
    let mut saved = Vec::new();
    for bn in model.features.trained_batch_norms_mut() {
        let c = bn.running_mean.numel();
        bn.running_mean = Tensor::from_slice(gpu, &vec![0.0; c], [c])?;
        bn.running_var = Tensor::from_slice(gpu, &vec![1.0; c], [c])?;
        bn.num_batches_tracked.store(0, std::sync::atomic::Ordering::Relaxed);
        saved.push(bn.momentum.take());
    }
    {
        let _g = crate::autograd::no_grad();
        let k = model.features.fixed_prefix;
        for chunk in sample.chunks(batch.max(1)) {
            if k > 0 {
                // Image-1s then image-2s, as a training batch stacks them.
                let (first, second): (Vec<usize>, Vec<usize>) =
                    chunk.iter().map(|&i| (train.samples[i].image1, train.samples[i].image2)).unzip();
                let images = [first, second].concat();
                let x = super::prefix_cache::prefix_outputs(gpu, model, train, &images)?;
                model.features.forward_from(k, &x, Mode::Train)?;
            } else {
                let b = train.batch(chunk, LabelSet::MetricTranslation);
                let x = Tensor::from_slice(gpu, &b.images, b.dims)?;
                model.features.forward(&x, Mode::Train)?;
            }
            gpu.submit()?;
        }
    }
    for (bn, m) in model.features.trained_batch_norms_mut().into_iter().zip(saved) {
        bn.momentum = m;
    }
    Ok(())
}

/// Each batch norm's statistics after a recalibration: running mean, running variance and
/// batches tracked.
type Statistics = std::sync::Arc<Vec<(Vec<f32>, Vec<f32>, i64)>>;

/// Recalibrations a thread keeps (about 120 KB each): an experiment's two-stage run makes four
/// (two stage ends, the WiSE-FT backbone, its start) before the one-stage run asks for the first again.
const KEPT_RECALIBRATIONS: usize = 6;

thread_local! {
    static LAST_RECALIBRATIONS: std::cell::RefCell<Kept<Statistics>> = const { std::cell::RefCell::new(Kept::new(KEPT_RECALIBRATIONS)) };
}

/// [`recalibrate_batch_norm`], or the statistics it gave when this thread last recalibrated
/// the same backbone (its parameters, bit for bit: the statistics it holds are reset anyway)
/// over the same sample of the same pairs at the same image size in the same batches
/// (`train::reuse`). Returns the pairs used and whether the backbone ran.
pub fn recalibrate_batch_norm_reusing(
    gpu: &Gpu,
    model: &mut RelMobNet,
    train: &PairSet,
    pairs: Option<usize>,
    batch: usize,
    seed: u64,
) -> Result<(usize, Source)> {
    let sample = recalibration_sample(train.samples.len(), pairs, seed);
    let mut h = Fingerprint::new();
    // A fixed prefix's statistics are an input of the recalibration, not reset by it.
    let fixed = model.features.fixed_prefix;
    h.eat_backbone(model, fixed > 0)?;
    h.eat(&(fixed as u64).to_le_bytes());
    h.eat_pairs(train, sample.iter().copied());
    let (w, height) = train.image_size();
    h.eat(&[w as u64, height as u64, batch as u64].map(u64::to_le_bytes).concat());
    let key = h.finish();
    if let Some(stats) = LAST_RECALIBRATIONS.with_borrow(|kept| kept.find(key)) {
        // The fixed prefix's statistics are in the key, so only the layers after it are restored
        // (new tensors there would also be another prefix to `prefix_cache`).
        for (bn, (mean, var, tracked)) in model.features.trained_batch_norms_mut().into_iter().zip(stats.iter()) {
            bn.running_mean = Tensor::from_slice(gpu, mean, bn.running_mean.shape().clone())?;
            bn.running_var = Tensor::from_slice(gpu, var, bn.running_var.shape().clone())?;
            bn.num_batches_tracked.store(*tracked, std::sync::atomic::Ordering::Relaxed);
        }
        return Ok((sample.len(), Source::Reused));
    }
    recalibrate_over(gpu, model, train, &sample, batch)?;
    let mut stats = Vec::new();
    for bn in model.features.trained_batch_norms_mut() {
        let tracked = bn.num_batches_tracked.load(std::sync::atomic::Ordering::Relaxed);
        stats.push((bn.running_mean.to_vec()?, bn.running_var.to_vec()?, tracked));
    }
    LAST_RECALIBRATIONS.with_borrow_mut(|kept| kept.keep(key, std::sync::Arc::new(stats)));
    Ok((sample.len(), Source::Computed))
}

#[cfg(test)]
mod tests {
    use super::recalibration_sample;

    /// A set stored as two scenes of 1 000 pairs each (sorted, as pair sets are): a sample of
    /// 400 must draw from both in proportion and mix them within its batches, where the first
    /// 400 pairs would all be scene 0's.
    #[test]
    fn recalibration_sample_is_uniform_over_a_sorted_set() {
        let sample = recalibration_sample(2000, Some(400), 7);
        assert_eq!(sample.len(), 400);
        let mut seen = sample.clone();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), 400, "pairs repeat in the sample");
        let second_scene = sample.iter().filter(|&&i| i >= 1000).count();
        // Hypergeometric: mean 200, sd 8.9; ±50 is 5.6 sd.
        assert!((150..=250).contains(&second_scene), "{second_scene} of 400 from the second scene");
        let mixed = sample.chunks(8).filter(|b| b.iter().any(|&i| i < 1000) && b.iter().any(|&i| i >= 1000)).count();
        assert!(mixed >= 40, "only {mixed} of 50 batches of 8 hold both scenes");
        assert_eq!(sample, recalibration_sample(2000, Some(400), 7), "not reproducible from its seed");
        assert_ne!(sample, recalibration_sample(2000, Some(400), 8), "the seed is not used");
        assert_eq!(recalibration_sample(300, None, 7).len(), 300);
        assert_eq!(recalibration_sample(300, Some(400), 7).len(), 300);
    }
}
