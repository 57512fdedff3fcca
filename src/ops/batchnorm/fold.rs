//! Evaluation-mode batch norm folded into the convolution before it (inference): the
//! batch norm family's `fold` kernel, re-exported by `ops::batchnorm`.

use crate::error::{Error, Result};
use crate::gpu::grid;
use crate::ops::batchnorm::{ov, Params, FOLD, WG};
use crate::ops::groups_for;
use crate::tensor::{expect_shape, Tensor};

/// Evaluation-mode batch norm folded into the convolution weight `w` [C, ...] before it:
/// (w', b') with conv(x, w') + b' = batch_norm_eval(conv(x, w)) (PyTorch's
/// `fuse_conv_bn_eval`). No autograd: for inference.
pub fn fold_into_conv(
    w: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    running_mean: &Tensor,
    running_var: &Tensor,
    eps: f32,
) -> Result<(Tensor, Tensor)> {
    fold_with(w, [gamma, beta, running_mean, running_var], eps, false)
}

/// [`fold_into_conv`] for a pointwise convolution's weight [Cout, Cin, 1, 1], the folded
/// weight written K-major, [Cin, Cout] (what `conv::pointwise_kmajor_activation` reads).
pub fn fold_into_pointwise_kmajor(
    w: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    running_mean: &Tensor,
    running_var: &Tensor,
    eps: f32,
) -> Result<(Tensor, Tensor)> {
    match w.dims() {
        [_, _, 1, 1] => fold_with(w, [gamma, beta, running_mean, running_var], eps, true),
        _ => Err(Error::shape(
            "fold_into_pointwise_kmajor",
            format!("weight must be [Cout, Cin, 1, 1], got {}", w.shape()),
        )),
    }
}

fn fold_with(w: &Tensor, stats: [&Tensor; 4], eps: f32, kmajor: bool) -> Result<(Tensor, Tensor)> {
    let [gamma, beta, running_mean, running_var] = stats;
    let c = w.dims().first().copied().unwrap_or(0);
    for (what, t) in [("weight", gamma), ("bias", beta), ("running_mean", running_mean), ("running_var", running_var)] {
        w.check_same_gpu(t, "fold_into_conv")?;
        expect_shape("fold_into_conv", what, t, &[c])?;
    }
    let gpu = w.gpu();
    let folded_w = match kmajor {
        true => Tensor::uninit(gpu, [w.numel() / c.max(1), c])?,
        false => Tensor::uninit(gpu, w.shape().clone())?,
    };
    let folded_b = Tensor::uninit(gpu, [c])?;
    if c == 0 {
        return Ok((folded_w, folded_b));
    }
    let p = Params { n: w.numel() as u32, c: c as u32, hw: (w.numel() / c) as u32, eps, ..Default::default() };
    gpu.dispatch(
        &FOLD,
        &[ov::WG.set(WG), ov::FOLD_KMAJOR.set(kmajor)],
        &p,
        &[
            w.binding(),
            running_mean.binding(),
            running_var.binding(),
            gamma.binding(),
            beta.binding(),
            folded_w.binding(),
            folded_b.binding(),
        ],
        grid(groups_for(w.numel(), WG)),
    )?;
    Ok((folded_w, folded_b))
}
