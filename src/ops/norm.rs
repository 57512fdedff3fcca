//! Row-wise L2 norm of a matrix, with a gradient that is 0 (finite) at the zero vector.

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::output::{write_or_accumulate, Fresh};
use crate::ops::{groups_for, R, RW};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "norm",
    concat!(include_str!("../../shaders/norm.wgsl"), include_str!("../../shaders/lib/index.wgsl")),
    Params,
    [ov::WG]
);

/// The family's override constants.
pub mod ov {
    pub use crate::gpu::WG;
}

crate::kernel_params! {
    /// Mirrors `Params` in norm.wgsl.
    pub struct Params {
        pub rows: u32,
        pub cols: u32,
        pub accumulate: u32,
        pub _pad: u32,
    }
}

pub const FORWARD: KernelSpec = KernelSpec::new(&FAMILY, "l2norm_forward", &[R, RW]);
pub const BACKWARD: KernelSpec = KernelSpec::new(&FAMILY, "l2norm_backward", &[R, R, RW]);

const WG: usize = 64;

fn rows_cols(x: &Tensor) -> Result<(usize, usize)> {
    match x.dims() {
        [r, c] => Ok((*r, *c)),
        _ => Err(Error::shape("l2norm_rows", format!("expected a matrix [rows, cols], got {}", x.shape()))),
    }
}

struct L2NormBackward;
impl Backward for L2NormBackward {
    fn name(&self) -> &'static str {
        "l2norm_rows"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let x = &inputs[0];
        grads.accumulate_with(x, |into| l2norm_rows_backward(x, g, into))
    }
}

/// ‖x[r, :]‖₂ for every row: [rows, cols] → \[rows\].
pub fn l2norm_rows(x: &Tensor) -> Result<Tensor> {
    let (rows, cols) = rows_cols(x)?;
    let out = Tensor::uninit(x.gpu(), [rows])?;
    let params = Params { rows: rows as u32, cols: cols as u32, accumulate: 0, _pad: 0 };
    x.gpu().dispatch(
        &FORWARD,
        &[ov::WG.set(WG)],
        &params,
        &[x.binding(), out.binding()],
        grid(groups_for(rows, WG)),
    )?;
    Ok(record(out, &[x], || Box::new(L2NormBackward)))
}

/// The backward kernel: gx = g\[r\] · x / ‖x_r‖ (0 where the norm is 0).
pub fn l2norm_rows_backward(x: &Tensor, g: &Tensor, into: Option<&Tensor>) -> Result<Option<Tensor>> {
    let (rows, cols) = rows_cols(x)?;
    crate::tensor::expect_shape("l2norm_rows", "gradient", g, &[rows])?;
    let run = |gx: &Tensor, acc: bool| {
        let params = Params { rows: rows as u32, cols: cols as u32, accumulate: acc as u32, _pad: 0 };
        x.gpu().dispatch(
            &BACKWARD,
            &[ov::WG.set(WG)],
            &params,
            &[x.binding(), g.binding(), gx.binding()],
            grid(groups_for(rows * cols, WG)),
        )
    };
    write_or_accumulate(into, x.gpu(), x.shape().clone(), Fresh::Uninit, |gx, accumulate| run(gx, accumulate))
}

pub mod reference {
    pub fn l2norm_rows(x: &[f64], rows: usize, cols: usize) -> Vec<f64> {
        (0..rows).map(|r| x[r * cols..(r + 1) * cols].iter().map(|v| v * v).sum::<f64>().sqrt()).collect()
    }
}
