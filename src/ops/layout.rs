//! Layout changes: concatenation along dimension 1 (features of a [B, F] matrix, channels of
//! NCHW) and 2-D transposition.

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::output::{write_or_accumulate, Fresh};
use crate::ops::{groups_for, R, RW};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "layout",
    concat!(include_str!("../../shaders/layout.wgsl"), include_str!("../../shaders/lib/index.wgsl")),
    Params,
    [ov::WG, ov::T_ROWS, ov::T_COLS]
);

/// The family's override constants.
pub mod ov {
    use crate::gpu::Override;
    pub use crate::gpu::WG;
    pub const T_ROWS: Override<u32> = Override::<u32>::new("T_ROWS");
    pub const T_COLS: Override<u32> = Override::<u32>::new("T_COLS");
}

crate::kernel_params! {
    /// Mirrors `Params` in layout.wgsl.
    pub struct Params {
        pub outer: u32,
        pub part_cols: u32,
        pub whole_cols: u32,
        pub offset: u32,
        pub accumulate: u32,
        pub batches: u32,
        pub _pad: [u32; 2],
    }
}

pub const INSERT: KernelSpec = KernelSpec::new(&FAMILY, "insert", &[R, RW]);
pub const EXTRACT: KernelSpec = KernelSpec::new(&FAMILY, "extract", &[R, RW]);
pub const TRANSPOSE: KernelSpec = KernelSpec::new(&FAMILY, "transpose", &[R, RW]);
pub const SWAP01: KernelSpec = KernelSpec::new(&FAMILY, "swap01", &[R, RW]);
pub const TRANSPOSE_BATCHED: KernelSpec = KernelSpec::new(&FAMILY, "transpose_batched", &[R, RW]);
pub const TRANSPOSE_BATCHED4: KernelSpec = KernelSpec::new(&FAMILY, "transpose_batched4", &[R, RW]);

const WG: usize = 64;

/// The columns a launch moves: in each of `outer` rows of `whole` columns, the `part` columns
/// from `offset` (a transpose reads `outer` × `part` and ignores the rest).
#[derive(Clone, Copy)]
struct Block {
    outer: usize,
    part: usize,
    whole: usize,
    offset: usize,
}

fn launch(spec: &KernelSpec, src: &Tensor, dst: &Tensor, block: Block, acc: bool) -> Result<()> {
    let Block { outer, part, whole, offset } = block;
    let params = Params {
        outer: outer as u32,
        part_cols: part as u32,
        whole_cols: whole as u32,
        offset: offset as u32,
        accumulate: acc as u32,
        batches: 0,
        _pad: [0; 2],
    };
    src.gpu().dispatch(
        spec,
        &[ov::WG.set(WG)],
        &params,
        &[src.binding(), dst.binding()],
        grid(groups_for(outer * part, WG)),
    )
}

struct ConcatBackward {
    /// Columns (elements per outer index) of each input and of the whole.
    parts: Vec<usize>,
    whole: usize,
    outer: usize,
}
impl Backward for ConcatBackward {
    fn name(&self) -> &'static str {
        "concat"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let mut offset = 0;
        for (x, &part) in inputs.iter().zip(&self.parts) {
            grads.accumulate_with(x, |into| {
                write_or_accumulate(into, x.gpu(), x.shape().clone(), Fresh::Uninit, |d, accumulate| {
                    launch(&EXTRACT, g, d, Block { outer: self.outer, part, whole: self.whole, offset }, accumulate)
                })
            })?;
            offset += part;
        }
        Ok(())
    }
}

/// `torch.cat(xs, dim=1)`: all inputs agree in every dimension but the second.
pub fn concat(xs: &[&Tensor]) -> Result<Tensor> {
    let first = xs.first().ok_or_else(|| Error::InvalidArgument("concat of no tensors".into()))?;
    let d0 = first.dims();
    if d0.len() < 2 {
        return Err(Error::shape("concat", format!("tensors need at least 2 dimensions, got {}", first.shape())));
    }
    let mut channels = 0;
    for x in xs {
        first.check_same_gpu(x, "concat")?;
        let d = x.dims();
        if d.len() != d0.len() || d[0] != d0[0] || d[2..] != d0[2..] {
            return Err(Error::shape(
                "concat",
                format!("{} and {} differ outside dimension 1", first.shape(), x.shape()),
            ));
        }
        channels += d[1];
    }
    let outer = d0[0];
    let mut shape = d0.to_vec();
    shape[1] = channels;
    let out = Tensor::uninit(first.gpu(), shape)?;
    let whole = out.numel() / outer.max(1);
    let parts: Vec<usize> = xs.iter().map(|x| x.numel() / outer.max(1)).collect();
    let mut offset = 0;
    for (x, &part) in xs.iter().zip(&parts) {
        launch(&INSERT, x, &out, Block { outer, part, whole, offset }, false)?;
        offset += part;
    }
    Ok(record(out, xs, || Box::new(ConcatBackward { parts, whole, outer })))
}

/// Transposes a [rows, cols] matrix into a new [cols, rows] tensor (no autograd: used on
/// weights inside ops whose backward handles the layout itself).
pub fn transpose2d(x: &Tensor) -> Result<Tensor> {
    let (rows, cols) = match x.dims() {
        [r, c] => (*r, *c),
        _ => return Err(Error::shape("transpose2d", format!("expected a matrix, got {}", x.shape()))),
    };
    let out = Tensor::uninit(x.gpu(), [cols, rows])?;
    launch(&TRANSPOSE, x, &out, Block { outer: rows, part: cols, whole: 0, offset: 0 }, false)?;
    Ok(out)
}

/// `torch.cat(xs, dim=0)`: stacks batches (all dims but the first must agree).
pub fn concat_batch(xs: &[&Tensor]) -> Result<Tensor> {
    let first = xs.first().ok_or_else(|| Error::InvalidArgument("concat_batch of no tensors".into()))?;
    let rest = &first.dims()[1..];
    let mut batch = 0;
    for x in xs {
        first.check_same_gpu(x, "concat_batch")?;
        if x.dims().is_empty() || &x.dims()[1..] != rest {
            return Err(Error::shape(
                "concat_batch",
                format!("{} and {} differ outside dimension 0", first.shape(), x.shape()),
            ));
        }
        batch += x.dims()[0];
    }
    let mut shape = first.dims().to_vec();
    shape[0] = batch;
    let out = Tensor::uninit(first.gpu(), shape)?;
    let whole = out.numel();
    let parts: Vec<usize> = xs.iter().map(|x| x.numel()).collect();
    let mut offset = 0;
    for (x, &part) in xs.iter().zip(&parts) {
        launch(&INSERT, x, &out, Block { outer: 1, part, whole, offset }, false)?;
        offset += part;
    }
    Ok(record(out, xs, || Box::new(ConcatBackward { parts, whole, outer: 1 })))
}

struct SliceRowsBackward {
    start: usize,
    rows: usize,
}

impl Backward for SliceRowsBackward {
    fn name(&self) -> &'static str {
        "slice_rows"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let x = &inputs[0];
        let row = x.numel() / x.dims()[0].max(1);
        let (part, offset) = (self.rows * row, self.start * row);
        grads.accumulate_with(x, |into| {
            write_or_accumulate(into, x.gpu(), x.shape().clone(), Fresh::Zeroed, |d, accumulate| {
                launch(&INSERT, g, d, Block { outer: 1, part, whole: x.numel(), offset }, accumulate)
            })
        })
    }
}

/// Rows `start .. start + rows` of x along dimension 0 (a copy).
pub fn slice_rows(x: &Tensor, start: usize, rows: usize) -> Result<Tensor> {
    let n = x.dims().first().copied().unwrap_or(0);
    if start + rows > n {
        return Err(Error::shape("slice_rows", format!("rows {start}..{} of {}", start + rows, x.shape())));
    }
    let row = x.numel() / n.max(1);
    let mut shape = x.dims().to_vec();
    shape[0] = rows;
    let out = Tensor::uninit(x.gpu(), shape)?;
    launch(&EXTRACT, x, &out, Block { outer: 1, part: rows * row, whole: x.numel(), offset: start * row }, false)?;
    Ok(record(out, &[x], || Box::new(SliceRowsBackward { start, rows })))
}

/// (x[..rows], x[rows..]) along dimension 0.
pub fn split_rows(x: &Tensor, rows: usize) -> Result<(Tensor, Tensor)> {
    let n = x.dims().first().copied().unwrap_or(0);
    Ok((slice_rows(x, 0, rows)?, slice_rows(x, rows, n.saturating_sub(rows))?))
}

/// Swaps the first two axes of x viewed as [a, b, rest] into a new [b, a, rest] tensor of
/// shape `out_shape` (no autograd: used inside ops whose backward handles the layout).
pub fn swap01(x: &Tensor, a: usize, b: usize, rest: usize, out_shape: &[usize]) -> Result<Tensor> {
    if a * b * rest != x.numel() || out_shape.iter().product::<usize>() != x.numel() {
        return Err(Error::shape(
            "swap01",
            format!("[{a}, {b}, {rest}] does not match {} or {out_shape:?}", x.shape()),
        ));
    }
    let out = Tensor::uninit(x.gpu(), out_shape.to_vec())?;
    let params = Params {
        outer: a as u32,
        part_cols: b as u32,
        whole_cols: rest as u32,
        offset: 0,
        accumulate: 0,
        batches: 0,
        _pad: [0; 2],
    };
    let y = b.clamp(1, 65_535);
    let groups = ((a * rest).div_ceil(WG) as u32, y as u32, b.div_ceil(y) as u32);
    x.gpu().dispatch(&SWAP01, &[ov::WG.set(WG)], &params, &[x.binding(), out.binding()], groups)?;
    Ok(out)
}

/// Transposes each [rows, cols] matrix of a batch: x viewed as [batch, rows, cols] becomes a
/// new [batch·cols, rows] tensor (NCHW → NHWC rows). No autograd: used inside ops.
pub fn transpose_batched(x: &Tensor, batch: usize, rows: usize, cols: usize) -> Result<Tensor> {
    transpose_batched_with(x, batch, rows, cols, TransposeKernel::Auto)
}

/// Kernel of [`transpose_batched`].
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TransposeKernel {
    /// Four destination values per store where `rows` is a multiple of 4, else one.
    #[default]
    Auto,
    /// One value per store: the twin the vec4 kernel is tested against.
    Scalar,
}

/// [`transpose_batched`] with a chosen kernel (tests and benchmarks).
#[doc(hidden)]
pub fn transpose_batched_with(
    x: &Tensor,
    batch: usize,
    rows: usize,
    cols: usize,
    kernel: TransposeKernel,
) -> Result<Tensor> {
    if batch * rows * cols != x.numel() {
        return Err(Error::shape(
            "transpose_batched",
            format!("[{batch}, {rows}, {cols}] does not match {}", x.shape()),
        ));
    }
    let out = Tensor::uninit(x.gpu(), [batch * cols, rows])?;
    let params = Params {
        outer: rows as u32,
        part_cols: cols as u32,
        whole_cols: 0,
        offset: 0,
        accumulate: 0,
        batches: batch as u32,
        _pad: [0; 2],
    };
    let vec4 = kernel == TransposeKernel::Auto && rows.is_multiple_of(4) && out.buffer().1.is_multiple_of(16);
    let (spec, threads) = if vec4 { (&TRANSPOSE_BATCHED4, x.numel() / 4) } else { (&TRANSPOSE_BATCHED, x.numel()) };
    x.gpu().dispatch(
        spec,
        &[ov::WG.set(WG), ov::T_ROWS.set(rows), ov::T_COLS.set(cols)],
        &params,
        &[x.binding(), out.binding()],
        grid(groups_for(threads, WG)),
    )?;
    Ok(out)
}
