//! Running a model over a pair set: per-pair results and the mean loss (evaluation mode),
//! and batch-norm recalibration over the training set.

use crate::data::dataset::PairSet;
use crate::error::Result;
use crate::eval::PairResult;
use crate::gpu::Gpu;
use crate::nn::{Mode, RelMobNet};
use crate::pose::LabelSet;
use crate::tensor::Tensor;

/// Runs the model over a pair set in evaluation mode: per-pair results and the mean loss
/// against `labels` (the loss kernel's, as in training).
pub fn evaluate(
    gpu: &Gpu,
    model: &RelMobNet,
    set: &PairSet,
    labels: LabelSet,
    batch: usize,
) -> Result<(Vec<PairResult>, f64)> {
    let _g = crate::autograd::no_grad();
    let mut results = Vec::with_capacity(set.samples.len());
    let mut total_loss = 0.0;
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    for chunk in idx.chunks(batch.max(1)) {
        let b = set.batch(chunk, labels);
        let x = Tensor::from_slice(gpu, &b.images, b.dims)?;
        let tt = Tensor::from_slice(gpu, &b.t, [chunk.len(), 3])?;
        let tq = Tensor::from_slice(gpu, &b.q, [chunk.len(), 4])?;
        let out = model.forward_stacked(&x, Mode::Eval)?;
        let loss = crate::ops::loss::pose_loss(&out.translation, &out.rotation, &tt, &tq)?;
        // One readback a batch: [t of every pair | q of every pair | the batch's loss].
        let n = chunk.len();
        let flat = crate::ops::layout::concat_batch(&[
            &out.translation.reshape([3 * n])?,
            &out.rotation.reshape([4 * n])?,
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

/// Recomputes every batch-norm running statistic over the first `pairs` training pairs (all
/// when `None`) as a cumulative average (PyTorch's momentum = None), then restores the
/// layers' momentum. Returns the number of pairs used.
pub fn recalibrate_batch_norm(
    gpu: &Gpu,
    model: &mut RelMobNet,
    train: &PairSet,
    pairs: Option<usize>,
    batch: usize,
) -> Result<usize> {
    let used = pairs.unwrap_or(usize::MAX).min(train.samples.len());
    let mut saved = Vec::new();
    for bn in model.features.batch_norms_mut() {
        let c = bn.running_mean.numel();
        bn.running_mean = Tensor::from_slice(gpu, &vec![0.0; c], [c])?;
        bn.running_var = Tensor::from_slice(gpu, &vec![1.0; c], [c])?;
        bn.num_batches_tracked.store(0, std::sync::atomic::Ordering::Relaxed);
        saved.push(bn.momentum.take());
    }
    {
        let _g = crate::autograd::no_grad();
        let idx: Vec<usize> = (0..used).collect();
        for chunk in idx.chunks(batch.max(1)) {
            let b = train.batch(chunk, LabelSet::MetricTranslation);
            let x = Tensor::from_slice(gpu, &b.images, b.dims)?;
            model.features.forward(&x, Mode::Train)?;
            gpu.submit()?;
        }
    }
    for (bn, m) in model.features.batch_norms_mut().into_iter().zip(saved) {
        bn.momentum = m;
    }
    Ok(used)
}
