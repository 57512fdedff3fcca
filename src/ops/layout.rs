//! Layout changes: concatenation along dimension 1 (features of a [B, F] matrix, channels of
//! NCHW) and 2-D transposition.

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec};
use crate::ops::{groups_for, kernel, R, RW};
use crate::tensor::Tensor;

pub const SHADER: &str = include_str!("../../shaders/layout.wgsl");

/// Mirrors `Params` in layout.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub outer: u32,
    pub part_cols: u32,
    pub whole_cols: u32,
    pub offset: u32,
    pub accumulate: u32,
    pub _pad: [u32; 3],
}

pub const INSERT: KernelSpec = kernel("layout", SHADER, "insert", &[R, RW]);
pub const EXTRACT: KernelSpec = kernel("layout", SHADER, "extract", &[R, RW]);
pub const TRANSPOSE: KernelSpec = kernel("layout", SHADER, "transpose", &[R, RW]);

const WG: usize = 64;

fn launch(
    spec: &KernelSpec,
    src: &Tensor,
    dst: &Tensor,
    outer: usize,
    part: usize,
    whole: usize,
    offset: usize,
    acc: bool,
) -> Result<()> {
    let params = Params {
        outer: outer as u32,
        part_cols: part as u32,
        whole_cols: whole as u32,
        offset: offset as u32,
        accumulate: acc as u32,
        _pad: [0; 3],
    };
    src.gpu().dispatch(
        spec,
        &[("WG", WG as f64)],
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
            grads.accumulate_with(x, |into| match into {
                Some(d) => launch(&EXTRACT, g, d, self.outer, part, self.whole, offset, true).map(|_| None),
                None => {
                    let d = Tensor::uninit(x.gpu(), x.shape().clone())?;
                    launch(&EXTRACT, g, &d, self.outer, part, self.whole, offset, false)?;
                    Ok(Some(d))
                }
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
        launch(&INSERT, x, &out, outer, part, whole, offset, false)?;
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
    launch(&TRANSPOSE, x, &out, rows, cols, 0, 0, false)?;
    Ok(out)
}
