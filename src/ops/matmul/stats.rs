//! A pointwise convolution whose GEMM also writes the batch-norm statistics of its output:
//! per output channel, (count, mean, M2) of the values each thread stored, so the
//! training-mode batch norm after it merges those (`batchnorm::stats_merge`) instead of
//! reading the activations once more. Kernels: shaders/matmul/'s `gemm_tiled_texels_stats` and
//! `gemm_planes_texels_stats`, the texel GEMMs with the statistics in their epilogue. (The
//! statistics keep the planes kernel's wide tile on every plane: the tall tile would group a
//! channel's partial sums by 8 pixels instead of 16, a training run's rounding with them, for
//! about 1 % of a 170×96 step.)

use crate::error::{Error, Result};
use crate::gpu::KernelSpec;
use crate::ops::conv::shape::{ConvShape, FOLD_BELOW_PIXELS};
use crate::ops::matmul::nchw::{planes_grid, PLANE_K2_FROM};
use crate::ops::matmul::{ov, tile_shape, tiled_groups, Params, FAMILY};
use crate::ops::{layout, R, RW, T};
use crate::tensor::Tensor;

pub const GEMM_TILED_TEXELS_STATS: KernelSpec = KernelSpec::new(&FAMILY, "gemm_tiled_texels_stats", &[T, T, R, RW, RW]);
pub const GEMM_PLANES_TEXELS_STATS: KernelSpec =
    KernelSpec::new(&FAMILY, "gemm_planes_texels_stats", &[T, T, R, RW, RW]);

/// Partial statistics of a convolution's output, [channels, parts, 4]: for each channel,
/// `parts` (count, mean, M2, −) of disjoint sets of its values that together cover them.
pub struct ChannelPartials {
    pub(crate) tensor: Tensor,
    pub(crate) parts: usize,
    /// The dims of the output they describe.
    dims: Vec<usize>,
}

impl ChannelPartials {
    /// They describe `x` only if it has the output's dims (and so is that output).
    pub(crate) fn check(&self, x: &Tensor) -> Result<()> {
        if x.dims() != self.dims.as_slice() {
            return Err(Error::shape(
                "batch_norm",
                format!("partial statistics of a {:?} output given with x of shape {}", self.dims, x.shape()),
            ));
        }
        Ok(())
    }
}

/// Where the statistics kernels apply: a 1×1 convolution (stride 1, one group) with Cout a
/// multiple of 4 on a device that reads texel mirrors, and the layout of one of the texel
/// GEMMs the plain forward would also run (`conv::pointwise_forward_kmajor`).
enum Route {
    /// Per-image products (batch along z), planes a multiple of 4.
    PerImage,
    /// The images as columns of one product, planes a multiple of 4 (PLANE4).
    Planes4,
    /// The images as columns, column tiles within an image (gemm_planes_texels).
    PlanesTexels,
}

fn route(x: &Tensor, s: &ConvShape) -> Option<Route> {
    let hw = s.h * s.w;
    let pointwise = s.k == 1 && s.cfg.stride == 1 && s.cfg.groups == 1 && s.cfg.padding == 0;
    let gpu = x.gpu();
    if !gpu.gemm_statistics()
        || !pointwise
        || !s.cout.is_multiple_of(4)
        || !gpu.texels()
        || !gpu.texels_fit(&x.binding())
    {
        return None;
    }
    if !x.buffer().1.is_multiple_of(16) || s.n * s.cout * hw > u32::MAX as usize {
        return None;
    }
    let folds = s.n > 1 && (hw < FOLD_BELOW_PIXELS || !hw.is_multiple_of(4));
    match (folds, hw.is_multiple_of(4)) {
        (false, true) => Some(Route::PerImage),
        (true, true) => Some(Route::Planes4),
        (true, false) => Some(Route::PlanesTexels),
        (false, false) => None, // one image whose plane is not whole vec4s: the scalar GEMM
    }
}

/// y = conv1x1(x, w) without bias, and the partial statistics of each of y's channels; None
/// where no statistics kernel applies. No autograd (`conv::conv2d_with_stats` records it).
pub(crate) fn pointwise_forward(x: &Tensor, w: &Tensor, s: &ConvShape) -> Result<Option<(Tensor, ChannelPartials)>> {
    let Some(route) = route(x, s) else { return Ok(None) };
    let wt = layout::transpose2d(&w.reshape([s.cout, s.cin])?)?;
    if !x.gpu().texels_fit(&wt.binding()) {
        return Ok(None);
    }
    let (hw, images) = (s.h * s.w, s.n);
    let y = Tensor::uninit(x.gpu(), s.output_dims())?;
    let mut params = Params { m: s.cout as u32, k: s.cin as u32, batch: 1, ..Params::default() };
    let (spec, overrides, groups, parts) = match route {
        Route::PerImage => {
            let col_tiles = hw.div_ceil(16);
            let (tc, tr) = tile_shape(s.cout, col_tiles);
            let (gx, gy) = tiled_groups(s.cout, col_tiles, (tc, tr));
            params.n = hw as u32;
            params.batch = images as u32;
            params.b_batch_stride = (s.cin * hw) as u32;
            params.c_batch_stride = (s.cout * hw) as u32;
            let overrides = vec![ov::TILED_COLS.set(tc), ov::TILED_ROWS.set(tr)];
            (&GEMM_TILED_TEXELS_STATS, overrides, (gx as u32, gy as u32, images as u32), images * col_tiles)
        }
        Route::Planes4 => {
            let cols = images * hw;
            let (tc, tr) = tile_shape(s.cout, cols.div_ceil(16));
            params.n = cols as u32;
            let overrides = vec![ov::TILED_COLS.set(tc), ov::TILED_ROWS.set(tr), ov::PLANE4.set(hw / 4)];
            (
                &GEMM_TILED_TEXELS_STATS,
                overrides,
                planes_grid(s.cout, cols.div_ceil(16), (tc, tr), cols)?,
                cols.div_ceil(16),
            )
        }
        Route::PlanesTexels => {
            let col_tiles = images * hw.div_ceil(16);
            let (tc, tr) = tile_shape(s.cout, col_tiles);
            params.n = (images * hw) as u32;
            let overrides = vec![
                ov::TILED_COLS.set(tc),
                ov::TILED_ROWS.set(tr),
                ov::PLANE.set(hw),
                ov::PLANE_K2.set(hw >= PLANE_K2_FROM),
            ];
            (&GEMM_PLANES_TEXELS_STATS, overrides, planes_grid(s.cout, col_tiles, (tc, tr), images * hw)?, col_tiles)
        }
    };
    let stats = Tensor::uninit(x.gpu(), [s.cout, parts, 4])?;
    let bindings = [wt.binding(), x.binding(), wt.binding(), y.binding(), stats.binding()];
    x.gpu().dispatch(spec, &overrides, &params, &bindings, groups)?;
    Ok(Some((y, ChannelPartials { tensor: stats, parts, dims: s.output_dims().to_vec() })))
}
