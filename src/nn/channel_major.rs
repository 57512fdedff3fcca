//! Inference of the backbone's small-plane stages in channel-major order, [C, N, H, W].
//!
//! In NCHW a pointwise convolution over N images of a 3×6 or 6×11 plane is N short products
//! side by side, whose rows start anywhere in a texel (18 and 66 pixels are not multiples of
//! 4): the planes GEMM shifts every k step's loads and leaves a quarter (3×6) or a tenth (6×11)
//! of its column tiles empty. Channel-major, the same convolution is one product over N·H·W
//! contiguous columns, `[Cout, Cin] · [Cin, N·H·W]`, with full tiles and aligned loads. The
//! depthwise convolution sees [1, C·N, H, W] (one plane per image and channel, as in NCHW)
//! with each channel's folded weights repeated for its N planes; squeeze-excite pools the
//! same planes and scales them by the same products. Every output is the same f32 sum in
//! the same order as the NCHW path computes it: the same bits (kernels_tests/model.rs).
//! Evaluation mode without autograd only (`MobileNetV3Large::forward` decides).

use super::fold_cache::{folded, FoldLayout};
use super::layers::{Conv2d, ConvBnAct};
use crate::error::Result;
use crate::ops::conv::{self, Conv2dConfig};
use crate::ops::matmul::linear;
use crate::ops::{elementwise, layout, pool, squeeze_excite};
use crate::tensor::Tensor;

/// [N, C, H, W] → [C, N, H, W].
pub(super) fn to_channel_major(x: &Tensor) -> Result<Tensor> {
    let &[n, c, h, w] = x.dims() else { unreachable!("a backbone activation is 4-D") };
    layout::swap01(x, n, c, h * w, &[c, n, h, w])
}

/// [C, N, H, W] → [N, C, H, W].
pub(super) fn to_nchw(x: &Tensor) -> Result<Tensor> {
    let &[c, n, h, w] = x.dims() else { unreachable!("a backbone activation is 4-D") };
    layout::swap01(x, c, n, h * w, &[n, c, h, w])
}

/// A channel-major [C, N, H, W] tensor as one image of C channels and N·H·W pixels.
fn as_one_image(x: &Tensor) -> Result<Tensor> {
    let &[c, n, h, w] = x.dims() else { unreachable!("a backbone activation is 4-D") };
    x.reshape([1, c, 1, n * h * w])
}

/// A channel-major [C, N, H, W] tensor as one image of C·N planes.
fn as_planes(x: &Tensor) -> Result<Tensor> {
    let &[c, n, h, w] = x.dims() else { unreachable!("a backbone activation is 4-D") };
    x.reshape([1, c * n, h, w])
}

/// `times` (≥ 1) copies of x [1, L] stacked into [times, L]: blocks of 1, 2, 4… copies made
/// by doubling, those of the bits of `times` joined (O(log times) copies, not `times`).
fn repeat_rows(x: &Tensor, times: usize) -> Result<Tensor> {
    let mut block = x.clone();
    let mut parts = Vec::new();
    let mut left = times;
    while left > 0 {
        if left & 1 == 1 {
            parts.push(block.clone());
        }
        left >>= 1;
        if left > 0 {
            block = layout::concat_batch(&[&block, &block])?;
        }
    }
    let refs: Vec<&Tensor> = parts.iter().collect();
    layout::concat_batch(&refs)
}

impl ConvBnAct {
    /// The pointwise convolution, batch norm folded, activation fused: [Cin, N, H, W] →
    /// [Cout, N, H, W].
    pub(super) fn forward_channel_major(&self, x: &Tensor) -> Result<Tensor> {
        let &[_, n, h, w] = x.dims() else { unreachable!("a backbone activation is 4-D") };
        let (wt, b) = self.fold_kmajor()?;
        let y = conv::pointwise_kmajor_activation(&as_one_image(x)?, &wt, Some(&b), self.activation)?;
        y.reshape([wt.dims()[1], n, h, w])
    }

    /// `into += bn(conv(x))` channel-major, in the GEMM's epilogue (a projection and its
    /// skip connection); false where that cannot run in place (see
    /// `conv::pointwise_kmajor_add_into`), `into` untouched.
    pub(super) fn add_into_channel_major(&self, x: &Tensor, into: &Tensor) -> Result<bool> {
        let (wt, b) = self.fold_kmajor()?;
        conv::pointwise_kmajor_add_into(&as_one_image(x)?, &wt, Some(&b), &as_one_image(into)?)
    }

    /// The depthwise convolution, batch norm folded, activation fused, over the C·N planes:
    /// [C, N, H, W] → [C, N, OH, OW].
    pub(super) fn depthwise_channel_major(&self, x: &Tensor) -> Result<Tensor> {
        let &[c, n, _, _] = x.dims() else { unreachable!("a backbone activation is 4-D") };
        let (w, b) = self.fold_repeated(n)?;
        let cfg = Conv2dConfig { groups: c * n, ..self.conv.config };
        let y = conv::conv2d_activation(&as_planes(x)?, &w, Some(&b), cfg, self.activation)?;
        let &[_, _, oh, ow] = y.dims() else { unreachable!("a convolution's output is 4-D") };
        y.reshape([c, n, oh, ow])
    }

    /// The plain fold with each channel's weights and bias repeated for `images` planes:
    /// [C·images, 1, k, k] and [C·images], channel-major (kept like the other folds).
    fn fold_repeated(&self, images: usize) -> Result<(Tensor, Tensor)> {
        folded(&self.conv.weight, FoldLayout::RepeatedPerImage(images), || {
            let (w, b) = self.fold_plain()?;
            let &[c, _, kh, kw] = w.dims() else { unreachable!("a depthwise weight is 4-D") };
            let taps = kh * kw;
            let w = repeat_rows(&w.reshape([1, c * taps])?, images)?;
            let b = repeat_rows(&b.reshape([1, c])?, images)?;
            Ok((
                layout::swap01(&w, images, c, taps, &[c * images, 1, kh, kw])?,
                layout::swap01(&b, images, c, 1, &[c * images])?,
            ))
        })
    }
}

/// Squeeze-excite over a channel-major [C, N, H, W] tensor: each plane pooled, the two
/// layers on the [N, C] means (as in NCHW), each plane scaled by its image's factor.
pub(super) fn squeeze_excite(x: &Tensor, fc1: &Conv2d, fc2: &Conv2d) -> Result<Tensor> {
    let &[c, n, _, _] = x.dims() else { unreachable!("a backbone activation is 4-D") };
    let squeeze = fc1.weight.dims()[0];
    let w1 = fc1.weight.reshape([squeeze, c])?;
    let w2 = fc2.weight.reshape([c, squeeze])?;
    let planes = as_planes(x)?;
    let means = pool::adaptive_avg_pool2d(&planes, 1, 1)?.reshape([c, n])?;
    let pooled = layout::transpose2d(&means)?;
    let hidden = elementwise::relu(&linear::linear(&pooled, &w1, fc1.bias.as_ref())?)?;
    let scale = elementwise::hardsigmoid(&linear::linear(&hidden, &w2, fc2.bias.as_ref())?)?;
    let scale = layout::transpose2d(&scale)?.reshape([1, c * n])?;
    squeeze_excite::scale_channels(&planes, &scale)?.reshape(x.shape().clone())
}
