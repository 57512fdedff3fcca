//! The weight gradient of a pointwise (1×1) convolution, dW = Σ_n G\[n\]·X\[n\]ᵀ, by the
//! NT-dot kernel in place, per-image GEMMs, or transposes and a split-K vec4 GEMM.

use crate::error::Result;
use crate::ops::conv::shape::{ConvShape, FOLD_BELOW_PIXELS};
use crate::ops::elementwise::FusedActivation;
use crate::ops::matmul::nchw;
use crate::ops::matmul::{self, Bias, Gemm, GemmKernel};
use crate::ops::output::add_or_return;
use crate::ops::{layout, reduce};
use crate::tensor::Tensor;

/// K elements per partial product of the NT-dot weight gradient.
const NT_DOT_CHUNK: usize = 512;

/// Pointwise dW = Σ_n G\[n\]·X\[n\]ᵀ. Where H·W and both channel counts are multiples of 4: the
/// NT-dot kernel on the operands in place, K split into chunks (`nchw::NtDot`).
/// Otherwise, for large images: one scalar-tiled GEMM summed over the
/// images (K = H·W per image, B read transposed). For small images (see [`FOLD_BELOW_PIXELS`])
/// both operands are first transposed to pixel-major rows ([N·H·W, C], NHWC), which makes
/// the product one vec4 GEMM with K = N·H·W; of dW and dWᵀ the one with more columns is
/// computed (wider tiles are fuller), dWᵀ then transposed back (it is small). On large
/// images the two transposes cost more than they save (measured: 115 vs 88 ms at 48×85).
pub fn pointwise_backward_weight(
    g: &Tensor,
    x: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    pointwise_backward_weight_with(g, x, s, into, PointwiseWeightGradKernel::NtDot)
}

#[doc(hidden)]
/// Kernel of the pointwise weight gradient (benchmarks compare them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointwiseWeightGradKernel {
    /// `gemm_nt_dot` on the operands in place where the sizes allow, else `Gemm`; through
    /// texel mirrors where the device has them on.
    NtDot,
    /// `NtDot` with storage-buffer loads only.
    NtDotBuffers,
    /// Per-image scalar-tiled GEMMs (large images) or transposes and a vec4 GEMM (small).
    Gemm,
}

#[doc(hidden)]
/// [`pointwise_backward_weight`] with a chosen kernel.
pub fn pointwise_backward_weight_with(
    g: &Tensor,
    x: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
    kernel: PointwiseWeightGradKernel,
) -> Result<Option<Tensor>> {
    let hw = s.h * s.w;
    let aligned = |t: &Tensor| t.buffer().1.is_multiple_of(16);
    if kernel != PointwiseWeightGradKernel::Gemm
        && hw.is_multiple_of(4)
        && s.cout.is_multiple_of(4)
        && s.cin.is_multiple_of(4)
        && aligned(g)
        && aligned(x)
    {
        // Both operands have K = H·W contiguous per image and channel: the NT-dot kernel
        // reads them in place with vec4 loads, K split into chunks so a small Cout × Cin
        // still fills the machine, then a fixed-order sum of the partials.
        let pair = s.cout * s.cin;
        // Chunks of ≥ 512 pixels, and at most 16 M floats of partials.
        let min_chunk = (s.n * hw * pair).div_ceil(16 << 20);
        let chunk = hw.min(NT_DOT_CHUNK.max(min_chunk)).next_multiple_of(4);
        let partials = Tensor::uninit(g.gpu(), [s.n * hw.div_ceil(chunk), pair])?;
        let loads = if kernel == PointwiseWeightGradKernel::NtDotBuffers {
            GemmKernel::TiledBuffers
        } else {
            GemmKernel::Tiled
        };
        let strides = (s.cout * hw, s.cin * hw);
        let product = nchw::NtDot {
            m: s.cout,
            n: s.cin,
            k: hw,
            batch: s.n,
            a_batch_stride: strides.0,
            b_batch_stride: strides.1,
            chunk,
            two_steps: true,
        };
        let count = product.run(g, x, None, &partials, loads)?;
        let into_flat = into.map(|t| t.reshape([pair])).transpose()?;
        return reduce::sum_axis_into(&partials, 1, count, pair, 1.0, into_flat.as_ref())?
            .map(|t| t.reshape([s.cout, s.cin, 1, 1]))
            .transpose();
    }
    if hw >= FOLD_BELOW_PIXELS {
        // One partial dW per image (so a small Cout × Cin still spreads over many
        // workgroups), then a fixed-order sum over the images: deterministic, no atomics.
        let gemm = Gemm {
            m: s.cout,
            n: s.cin,
            k: hw,
            batch: s.n,
            trans_a: false,
            trans_b: true,
            a_batch_stride: s.cout * hw,
            b_batch_stride: s.cin * hw,
            c_batch_stride: s.cout * s.cin,
            sum_batches: false,
            act: FusedActivation::None,
        };
        let partial = Tensor::uninit(g.gpu(), [s.n, s.cout * s.cin])?;
        gemm.run(g, x, Bias::None, &partial, false, GemmKernel::Tiled)?;
        let into_flat = into.map(|t| t.reshape([s.cout * s.cin])).transpose()?;
        return reduce::sum_axis_into(&partial, 1, s.n, s.cout * s.cin, 1.0, into_flat.as_ref())?
            .map(|t| t.reshape([s.cout, s.cin, 1, 1]))
            .transpose();
    }
    small_planes_weight_gradient(g, x, s, into)
}

/// Rows of K (pixels) per chunk of the small-plane weight gradient's split K, at least.
const SPLIT_MIN_ROWS: usize = 256;
/// Workgroups the split aims for (a GEMM of a few hundred outputs per side is a handful).
const SPLIT_WORKGROUPS: usize = 64;

/// dW of a pointwise convolution over small planes: both operands transposed to [K, C]
/// (K = images·H·W), then the vec4 GEMM over K split into chunks of whole images, one
/// partial dW per chunk, summed in a fixed order. Unsplit, a 80×184 dW is 3 workgroups
/// streaming K = 8160 rows each (one core idle a third of the time, B's rows out of cache
/// by the next SIMD group); split, each workgroup's rows stay in L2.
fn small_planes_weight_gradient(
    g: &Tensor,
    x: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    let hw = s.h * s.w;
    let xt = layout::transpose_batched(x, s.n, s.cin, hw)?; // [K, Cin]
    let gt = layout::transpose_batched(g, s.n, s.cout, hw)?; // [K, Cout]

    // The product's M is the smaller channel count (fewer clamped rows): dW or dWᵀ.
    let direct = s.cin >= s.cout;
    let (a, b, m, n) = if direct { (&gt, &xt, s.cout, s.cin) } else { (&xt, &gt, s.cin, s.cout) };
    let col_tiles = n.div_ceil(16);
    let (gx, gy) = matmul::tiled_groups(m, col_tiles, matmul::tile_shape(m, col_tiles));
    let splits = k_splits(s.n, hw, gx * gy);
    let kc = s.n / splits * hw;
    let gemm = Gemm {
        m,
        n,
        k: kc,
        batch: splits,
        trans_a: true,
        trans_b: false,
        a_batch_stride: kc * m,
        b_batch_stride: kc * n,
        c_batch_stride: m * n,
        sum_batches: false,
        act: FusedActivation::None,
    };
    let partial = Tensor::uninit(g.gpu(), [splits, m * n])?;
    gemm.run(a, b, Bias::None, &partial, false, GemmKernel::Tiled)?;
    if direct {
        let into_flat = into.map(|t| t.reshape([m * n])).transpose()?;
        return reduce::sum_axis_into(&partial, 1, splits, m * n, 1.0, into_flat.as_ref())?
            .map(|t| t.reshape([s.cout, s.cin, 1, 1]))
            .transpose();
    }
    let dwt = reduce::sum_axis_into(&partial, 1, splits, m * n, 1.0, None)?.unwrap().reshape([m, n])?;
    add_or_return(into, layout::transpose2d(&dwt)?.reshape([s.cout, s.cin, 1, 1])?)
}

/// Chunks of whole images to split K = images·hw into: the fewest that give the GEMM
/// (`groups` workgroups unsplit) SPLIT_WORKGROUPS, with chunks of at least SPLIT_MIN_ROWS.
fn k_splits(images: usize, hw: usize, groups: usize) -> usize {
    let mut splits = 1;
    for s in (2..=images).filter(|s| images.is_multiple_of(*s)) {
        if splits * groups >= SPLIT_WORKGROUPS || images / s * hw < SPLIT_MIN_ROWS {
            break;
        }
        splits = s;
    }
    splits
}
