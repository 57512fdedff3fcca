//! GEMM launchers that read a batch of NCHW activations in place: `gemm_planes` (a
//! pointwise convolution's forward and input gradient over small images) and
//! `NtDot` (its weight gradient, and a linear layer's product). Kernels in shaders/matmul/ (nt_dot.wgsl, planes.wgsl).

use crate::error::{Error, Result};
use crate::ops::elementwise::FusedActivation;
use crate::ops::matmul::{
    ov, refuse_act_with_accumulate, tile_shape, tiled_groups, use_texels, vec4_spec, GemmKernel, Params, GEMM_NT_DOT,
    GEMM_NT_DOT_TEXELS, GEMM_PLANES, GEMM_PLANES_TALL_TEXELS, GEMM_PLANES_TEXELS,
};
use crate::tensor::{expect_shape, Tensor};

/// A pointwise convolution's product over a batch of images in NCHW, in place:
/// C\[img\] (+)= act(A_kmajorᵀ · B\[img\] (+ bias per row)) for B [images, k, plane] and
/// C [images, m, plane], A stored K-major [k, m] (m a multiple of 4). The images are the
/// columns of one product, so small planes fill the tiles without the transposes to
/// [k, images·plane] and back: the vec4 kernel in planes mode where `plane` is a multiple
/// of 4, else `gemm_planes` (column-by-column loads and stores).
#[derive(Clone, Copy, Debug)]
pub struct PlanesGemm {
    /// Rows of C (output channels).
    pub m: usize,
    /// The products' depth (input channels).
    pub k: usize,
    /// Pixels of one image's plane (H·W).
    pub plane: usize,
    pub images: usize,
    /// Applied to every stored value (not with `accumulate`).
    pub act: FusedActivation,
    /// The texel kernel's thread tile.
    pub tile: PlaneTile,
}

/// The thread tile of the texel planes kernel: 8 rows × 16 pixels of one image, or 16 rows ×
/// 8 pixels (`gemm_planes_tall_texels`), the same loads and FMAs a k step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PlaneTile {
    /// Tall where 16-pixel tiles would compute at least a tenth more columns than 8-pixel
    /// ones ([`tall_tiles_pay`]): the 3×6 and 6×11 planes of a 96×170 input.
    #[default]
    Auto,
    /// 8 rows × 16 pixels (tests and benchmarks).
    Wide,
    /// 16 rows × 8 pixels (tests and benchmarks).
    Tall,
}

impl PlaneTile {
    /// Whether the tall tile runs on planes of `plane` pixels.
    pub fn tall(self, plane: usize) -> bool {
        match self {
            PlaneTile::Auto => tall_tiles_pay(plane),
            PlaneTile::Wide => false,
            PlaneTile::Tall => true,
        }
    }
}

/// Whether 16-pixel column tiles compute at least 10 % more columns of a `plane`-pixel image
/// than 8-pixel ones (18 pixels: 32 against 24; 66: 80 against 72; 135: 144 against 136, no).
pub fn tall_tiles_pay(plane: usize) -> bool {
    10 * 16 * plane.div_ceil(16) >= 11 * 8 * plane.div_ceil(8)
}

/// A dispatch's workgroup grid and its (cols, rows) workgroup shape.
struct GridShape {
    groups: (u32, u32, u32),
    shape: (usize, usize),
}

/// The grid and workgroup shape of the tall tile (16 rows a thread row): `tile_shape` on m
/// counted in pairs of 8-row groups.
fn tall_grid(m: usize, col_tiles: usize, cols: usize) -> Result<GridShape> {
    let m16 = m.div_ceil(16) * 8;
    let shape = tile_shape(m16, col_tiles);
    Ok(GridShape { groups: planes_grid(m16, col_tiles, shape, cols)?, shape })
}

impl PlanesGemm {
    /// Records the product into `c` (adding to it with `accumulate`).
    pub fn run(
        &self,
        a_kmajor: &Tensor,
        b: &Tensor,
        bias: Option<&Tensor>,
        c: &Tensor,
        accumulate: bool,
        which: GemmKernel,
    ) -> Result<()> {
        let PlanesGemm { m, k, plane, images, act, tile } = *self;
        refuse_act_with_accumulate("gemm_planes", act, accumulate)?;
        let aligned = |t: &Tensor| t.buffer().1.is_multiple_of(16);
        if !m.is_multiple_of(4) || !aligned(a_kmajor) {
            return Err(Error::InvalidArgument(format!(
                "gemm_planes needs m a multiple of 4 and a 16-byte aligned A, got m {m}"
            )));
        }
        let cols = images * plane;
        for (name, t, need) in [("A", a_kmajor, k * m), ("B", b, cols * k), ("C", c, cols * m)] {
            if t.numel() != need {
                return Err(Error::shape(
                    "gemm_planes",
                    format!("{name} has shape {} ({} elements), the product needs {need}", t.shape(), t.numel()),
                ));
            }
        }
        if let Some(t) = bias {
            expect_shape("gemm_planes", "bias", t, &[m])?;
        }
        if cols == 0 || m == 0 {
            return Ok(());
        }
        if cols * m.max(k) > u32::MAX as usize {
            return Err(Error::Limit("gemm_planes: operands above 2^32 elements are not supported".into()));
        }
        let params = Params {
            m: m as u32,
            n: cols as u32,
            k: k as u32,
            batch: 1,
            accumulate: accumulate as u32,
            bias_mode: if bias.is_some() { 2 } else { 0 },
            ..Params::default()
        };
        let bindings = [a_kmajor.binding(), b.binding(), bias.unwrap_or(a_kmajor).binding(), c.binding()];
        let gpu = a_kmajor.gpu();
        if plane.is_multiple_of(4) && aligned(b) && aligned(c) {
            // Groups of 4 columns stay inside one image: the vec4 kernel in planes mode.
            let (tc, tr) = tile_shape(m, cols.div_ceil(16));
            let groups = planes_grid(m, cols.div_ceil(16), (tc, tr), cols)?;
            let overrides =
                [ov::TILED_COLS.set(tc), ov::TILED_ROWS.set(tr), ov::PLANE4.set(plane / 4), ov::ACT.set(act as usize)];
            return gpu.dispatch(vec4_spec(a_kmajor, b, which), &overrides, &params, &bindings, groups);
        }
        // The texel kernel's column tiles of 16 pixels stay inside one image (gemm_planes_texels);
        // the buffer kernel's run on across images.
        let texels = use_texels(a_kmajor, b, which);
        if texels && tile.tall(plane) {
            let GridShape { groups, shape: (tc, tr) } = tall_grid(m, images * plane.div_ceil(8), cols)?;
            let overrides =
                [ov::TILED_COLS.set(tc), ov::TILED_ROWS.set(tr), ov::PLANE.set(plane), ov::ACT.set(act as usize)];
            return gpu.dispatch(&GEMM_PLANES_TALL_TEXELS, &overrides, &params, &bindings, groups);
        }
        let col_tiles = if texels { images * plane.div_ceil(16) } else { cols.div_ceil(16) };
        let (tc, tr) = tile_shape(m, col_tiles);
        let groups = planes_grid(m, col_tiles, (tc, tr), cols)?;
        let overrides = [
            ov::TILED_COLS.set(tc),
            ov::TILED_ROWS.set(tr),
            ov::PLANE.set(plane),
            ov::PLANE_K2.set(plane >= PLANE_K2_FROM),
            ov::ACT.set(act as usize),
        ];
        let spec = if texels { &GEMM_PLANES_TEXELS } else { &GEMM_PLANES };
        gpu.dispatch(spec, &overrides, &params, &bindings, groups)
    }
}

/// Planes from which `gemm_planes_texels` takes two k steps per loop iteration: measured
/// 7–10 % faster at 17×30 (510 pixels) and 10 % slower at 9×15 (135).
pub const PLANE_K2_FROM: usize = 256;

/// The planes GEMM's grid: the column tiles along x, which must stay within the device's
/// 65 535 workgroups (an error otherwise).
pub(crate) fn planes_grid(m: usize, col_tiles: usize, shape: (usize, usize), cols: usize) -> Result<(u32, u32, u32)> {
    let (gx, gy) = tiled_groups(m, col_tiles, shape);
    if gx > 65_535 {
        return Err(Error::Limit(format!("gemm_planes: {cols} columns exceed the workgroup grid")));
    }
    Ok((gx as u32, gy as u32, 1))
}

/// Partial products of `gemm_nt_dot`: for each of `batch` pairs A\[b\] [m, k] and B\[b\] [n, k]
/// (K contiguous; batch b at b·a_batch_stride and b·b_batch_stride), K split into chunks of
/// `chunk`, written as [batch · ceil(k / chunk), m, n] into the partials for a fixed-order sum.
/// Needs m, n, k, chunk, the strides and the offsets to be multiples of 4.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NtDot {
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub batch: usize,
    pub a_batch_stride: usize,
    pub b_batch_stride: usize,
    pub chunk: usize,
    /// Two k steps per loop iteration, each accumulator written once (the `NT_K2` loop): the
    /// default; `false` is the one-step loop it replaced, kept for the benchmark beside it.
    pub two_steps: bool,
}

impl NtDot {
    /// One product of A [m, k] and B [n, k] in one chunk: a linear layer's x·Wᵀ.
    pub fn single(m: usize, n: usize, k: usize) -> NtDot {
        NtDot { m, n, k, batch: 1, a_batch_stride: m * k, b_batch_stride: n * k, chunk: k, two_steps: true }
    }

    /// Writes the partials; returns how many [m, n] partials there are. `which`: `Tiled` reads
    /// through texel mirrors where the device has them, `TiledBuffers` / `TiledTexels`
    /// choose. A `bias` \[n\] is added to every row, in one chunk only (chunk ≥ k): a linear
    /// layer's x·Wᵀ + b.
    pub fn run(
        &self,
        a: &Tensor,
        b: &Tensor,
        bias: Option<&Tensor>,
        partials: &Tensor,
        which: GemmKernel,
    ) -> Result<usize> {
        let NtDot { m, n, k, batch, a_batch_stride, b_batch_stride, chunk, two_steps } = *self;
        let aligned = |t: &Tensor| t.buffer().1.is_multiple_of(16);
        if [m, n, k, chunk, a_batch_stride, b_batch_stride].iter().any(|v| v % 4 != 0)
            || chunk == 0
            || !aligned(a)
            || !aligned(b)
            || !aligned(partials)
        {
            return Err(Error::InvalidArgument(format!(
                "gemm_nt_dot needs multiples of 4 and 16-byte offsets: m {m}, n {n}, k {k}, chunk {chunk}"
            )));
        }
        if let Some(t) = bias {
            expect_shape("gemm_nt_dot", "bias", t, &[n])?;
            if chunk < k || !aligned(t) {
                return Err(Error::InvalidArgument(format!(
                    "gemm_nt_dot adds a bias in one chunk from a 16-byte offset: chunk {chunk}, k {k}"
                )));
            }
        }
        let chunks = k.div_ceil(chunk);
        let count = batch * chunks;
        if partials.numel() < count * m * n
            || a.numel() < (batch - 1) * a_batch_stride + m * k
            || b.numel() < (batch - 1) * b_batch_stride + n * k
        {
            return Err(Error::shape("gemm_nt_dot", format!("operands too small for {batch}×({m}×{k})·({n}×{k})ᵀ")));
        }
        let params = Params {
            m: m as u32,
            n: n as u32,
            k: k as u32,
            batch: batch as u32,
            a_batch_stride: a_batch_stride as u32,
            b_batch_stride: b_batch_stride as u32,
            c_batch_stride: 0,
            accumulate: 0,
            bias_mode: if bias.is_some() { 1 } else { 0 },
            sum_batches: 0,
            chunk: chunk as u32,
            _pad: 0,
        };
        let y = count.min(65_535);
        let groups = ((m / 4 * (n / 4)).div_ceil(64) as u32, y as u32, count.div_ceil(y) as u32);
        let spec = if use_texels(a, b, which) { &GEMM_NT_DOT_TEXELS } else { &GEMM_NT_DOT };
        let bindings = [a.binding(), b.binding(), bias.unwrap_or(a).binding(), partials.binding()];
        a.gpu().dispatch(spec, &[ov::NT_K2.set(two_steps)], &params, &bindings, groups)?;
        Ok(count)
    }
}
