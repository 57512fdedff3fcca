//! One Adam step of a head fit (`train::head_fit`), in two layouts side by side.
//!
//! `Rows` runs the model's own heads through `linear`: x [B, 1 920]·Wᵀ, both operands with K
//! innermost, which takes the NT-dot kernel. `KMajor` (the fits' layout) keeps each trained
//! first layer's weight transposed, Wᵀ [1 920, 128], for the length of the fit and uploads each
//! batch's features transposed as well (the host builds the batch anyway), so that the forward
//! has K outermost in both operands and takes the tiled vec4 kernel: 2.5× the NT-dot kernel at
//! the fits' [256, 1 920]·[1 920, 128] (PERFORMANCE.md, thirteenth round). The two layouts run
//! the same arithmetic up to summation order.

use crate::autograd::no_grad;
use crate::error::Result;
use crate::gpu::Gpu;
use crate::nn::{PoseHead, RelMobNet, FEATURES};
use crate::ops::matmul::linear;
use crate::ops::{elementwise, layout};
use crate::optim::{Adam, AdamConfig};
use crate::tensor::Tensor;

/// Which heads a fit moves (the other keeps its weights).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitHeads {
    Both,
    /// The translation head alone (the stage switch: the rotation labels do not change).
    Translation,
}

/// A batch of pair features [n, 2·FEATURES] with its translation [n, 3] and rotation [n, 4] labels.
pub type PairFeatures = (Vec<f32>, Vec<f32>, Vec<f32>);

/// How a fit lays out its first layers' products.
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitLayout {
    /// The model's heads as they are (`linear`, the NT-dot kernel): the reference.
    Rows,
    /// First-layer weights and the batch's features transposed (the tiled vec4 kernel).
    KMajor,
}

/// The trained heads' parameters and their own Adam, for the length of one fit.
#[doc(hidden)]
pub struct HeadFitter {
    layout: FitLayout,
    which: FitHeads,
    /// `KMajor`: the translation and rotation heads' first-layer weights, transposed.
    w1_t: Option<[Tensor; 2]>,
    params: Vec<Tensor>,
    adam: Adam,
}

impl HeadFitter {
    /// A fitter of `which` heads of `model` from their current weights, with a fresh Adam at `lr`.
    pub fn new(model: &RelMobNet, which: FitHeads, lr: f64, layout: FitLayout) -> Result<HeadFitter> {
        let w1_t = match layout {
            FitLayout::Rows => None,
            FitLayout::KMajor => {
                let _g = no_grad();
                let t = layout::transpose2d(&model.t_head.fc1.weight)?.requires_grad_leaf();
                let q = layout::transpose2d(&model.q_head.fc1.weight)?;
                Some([t, if which == FitHeads::Both { q.requires_grad_leaf() } else { q }])
            }
        };
        let mut params = Vec::new();
        for (head, trained, i) in [(&model.t_head, true, 0), (&model.q_head, which == FitHeads::Both, 1)] {
            if trained {
                let w1 = w1_t.as_ref().map_or(&head.fc1.weight, |w| &w[i]);
                params.extend([w1, &head.fc1.bias, &head.fc2.weight, &head.fc2.bias].map(Tensor::clone));
            }
        }
        let adam = Adam::new(AdamConfig { lr, ..AdamConfig::default() })?;
        Ok(HeadFitter { layout, which, w1_t, params, adam })
    }

    /// One Adam step on a batch of pair features and labels; returns the batch's summed loss
    /// (unread, on the device). The caller submits.
    pub fn step(&mut self, gpu: &Gpu, model: &RelMobNet, batch: &PairFeatures) -> Result<Tensor> {
        let (x, t, q) = batch;
        let n = t.len() / 3;
        let xs = Tensor::from_slice(gpu, x, [n, 2 * FEATURES])?;
        let x_t = match self.layout {
            FitLayout::Rows => None,
            FitLayout::KMajor => Some(Tensor::from_slice(gpu, &transposed(x, n, 2 * FEATURES), [2 * FEATURES, n])?),
        };
        let t_hat = self.head(&model.t_head, 0, &xs, x_t.as_ref())?;
        let q_hat = if self.which == FitHeads::Both {
            self.head(&model.q_head, 1, &xs, x_t.as_ref())?
        } else {
            // The rotation head's output enters the loss but none of its gradients is needed.
            let _g = no_grad();
            self.head(&model.q_head, 1, &xs, x_t.as_ref())?
        };
        let (tt, tq) = (Tensor::from_slice(gpu, t, [n, 3])?, Tensor::from_slice(gpu, q, [n, 4])?);
        let loss = crate::ops::loss::pose_loss(&t_hat, &q_hat, &tt, &tq)?;
        let grads = loss.backward()?;
        let refs: Vec<&Tensor> = self.params.iter().collect();
        self.adam.step(&refs, &grads)?;
        Ok(loss)
    }

    /// Head `i` (0: translation, 1: rotation) on a batch, in this fitter's layout.
    fn head(&self, head: &PoseHead, i: usize, x: &Tensor, x_t: Option<&Tensor>) -> Result<Tensor> {
        let hidden = match (&self.w1_t, x_t) {
            (Some(w1_t), Some(x_t)) => linear::linear_k_major(x, x_t, &w1_t[i], Some(&head.fc1.bias))?,
            _ => head.fc1.forward(x)?,
        };
        head.fc2.forward(&elementwise::relu(&hidden)?)
    }

    /// Puts the fitted first-layer weights back into the model in its layout (the other
    /// parameters were updated in place).
    pub fn finish(self, model: &mut RelMobNet) -> Result<()> {
        if let Some([w1_t, _]) = &self.w1_t {
            let _g = no_grad();
            model.t_head.fc1.weight = layout::transpose2d(w1_t)?.requires_grad_leaf();
        }
        if let (Some([_, w1_t]), FitHeads::Both) = (&self.w1_t, self.which) {
            let _g = no_grad();
            model.q_head.fc1.weight = layout::transpose2d(w1_t)?.requires_grad_leaf();
        }
        Ok(())
    }
}

/// `x` [rows, cols] (row-major) transposed into [cols, rows].
fn transposed(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; x.len()];
    for (r, row) in x.chunks_exact(cols).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            out[c * rows + r] = v;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn transposed_moves_every_value() {
        let x: Vec<f32> = (0..6).map(|v| v as f32).collect();
        assert_eq!(super::transposed(&x, 2, 3), vec![0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
    }
}
