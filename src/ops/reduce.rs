//! Sum and mean reductions (all elements, or one axis of a [outer, reduce, inner] view)
//! with backward. Deterministic: fixed-order trees, no atomics.

use crate::autograd::{record, Backward, GradSink};
use crate::error::Result;
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::output::{write_or_accumulate, Fresh};
use crate::ops::{groups_for, R, RW};
use crate::tensor::{Shape, Tensor};

pub static FAMILY: ShaderFamily =
    crate::shader_family!("reduce", include_str!("../../shaders/reduce.wgsl"), Params, [ov::WG]);

/// The family's override constants.
pub mod ov {
    pub use crate::gpu::WG;
}

crate::kernel_params! {
    /// Mirrors `Params` in reduce.wgsl.
    pub struct Params {
        pub outer: u32,
        pub reduce: u32,
        pub inner: u32,
        pub chunk: u32,
        pub chunks: u32,
        pub accumulate: u32,
        pub scale: f32,
        pub _pad: u32,
    }
}

pub const SUM_TREE: KernelSpec = KernelSpec::new(&FAMILY, "sum_tree", &[R, RW]);
pub const SUM_SERIAL: KernelSpec = KernelSpec::new(&FAMILY, "sum_serial", &[R, RW]);
pub const BROADCAST: KernelSpec = KernelSpec::new(&FAMILY, "broadcast", &[R, RW]);

const WG: u32 = 64;

/// The kernel's parameters for a [outer, reduce, inner] view, `chunks` chunks of `chunk`.
fn params(
    outer: usize,
    reduce: usize,
    inner: usize,
    chunk: usize,
    chunks: usize,
    accumulate: bool,
    scale: f32,
) -> Params {
    Params {
        outer: outer as u32,
        reduce: reduce as u32,
        inner: inner as u32,
        chunk: chunk as u32,
        chunks: chunks as u32,
        accumulate: accumulate as u32,
        scale,
        _pad: 0,
    }
}
/// Elements one workgroup of `sum_tree` sums per pass (64 per thread).
const CHUNK: usize = 4096;
/// Below this axis length one thread per output is cheaper than a workgroup per output.
const SERIAL_BELOW: usize = 256;

/// Sums `x` viewed as [outer, reduce, inner] over the middle axis into `dst` [outer, inner]
/// (or adds into it), multiplying by `scale`.
pub fn sum_axis_kernel(
    x: &Tensor,
    outer: usize,
    reduce: usize,
    inner: usize,
    scale: f32,
    dst: &Tensor,
    accumulate: bool,
) -> Result<()> {
    let gpu = x.gpu();
    if reduce <= SERIAL_BELOW {
        let params = params(outer, reduce, inner, 0, 1, accumulate, scale);
        return gpu.dispatch(
            &SUM_SERIAL,
            &[ov::WG.set(WG)],
            &params,
            &[x.binding(), dst.binding()],
            grid(groups_for(outer * inner, WG as usize)),
        );
    }
    let chunks = reduce.div_ceil(CHUNK);
    if chunks == 1 {
        let params = params(outer, reduce, inner, CHUNK, 1, accumulate, scale);
        return gpu.dispatch(
            &SUM_TREE,
            &[ov::WG.set(WG)],
            &params,
            &[x.binding(), dst.binding()],
            grid((outer * inner) as u32),
        );
    }
    // Partial sums [outer, chunks, inner], then reduce the chunk axis.
    let partial = Tensor::uninit(gpu, [outer, chunks, inner])?;
    let params = params(outer, reduce, inner, CHUNK, chunks, false, 1.0);
    gpu.dispatch(
        &SUM_TREE,
        &[ov::WG.set(WG)],
        &params,
        &[x.binding(), partial.binding()],
        grid((outer * chunks * inner) as u32),
    )?;
    sum_axis_kernel(&partial, outer, chunks, inner, scale, dst, accumulate)
}

/// The same, into a fresh [outer·inner] tensor or added into `into`.
pub fn sum_axis_into(
    x: &Tensor,
    outer: usize,
    reduce: usize,
    inner: usize,
    scale: f32,
    into: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    write_or_accumulate(into, x.gpu(), [outer * inner], Fresh::Uninit, |d, accumulate| {
        sum_axis_kernel(x, outer, reduce, inner, scale, d, accumulate)
    })
}

/// dst (+)= scale · broadcast(src) for the [outer, reduce, inner] view.
pub fn broadcast_kernel(
    src: &Tensor,
    outer: usize,
    reduce: usize,
    inner: usize,
    scale: f32,
    dst: &Tensor,
    accumulate: bool,
) -> Result<()> {
    let params = params(outer, reduce, inner, 0, 1, accumulate, scale);
    let n = outer * reduce * inner;
    src.gpu().dispatch(
        &BROADCAST,
        &[ov::WG.set(WG)],
        &params,
        &[src.binding(), dst.binding()],
        grid(groups_for(n, WG as usize)),
    )
}

struct SumBackward {
    outer: usize,
    reduce: usize,
    inner: usize,
    scale: f32,
}
impl Backward for SumBackward {
    fn name(&self) -> &'static str {
        "sum"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let x = &inputs[0];
        grads.accumulate_with(x, |into| {
            write_or_accumulate(into, x.gpu(), x.shape().clone(), Fresh::Uninit, |d, accumulate| {
                broadcast_kernel(g, self.outer, self.reduce, self.inner, self.scale, d, accumulate)
            })
        })
    }
}

fn reduce_op(x: &Tensor, outer: usize, reduce: usize, inner: usize, scale: f32, out_shape: Shape) -> Result<Tensor> {
    let out = Tensor::uninit(x.gpu(), out_shape)?;
    sum_axis_kernel(x, outer, reduce, inner, scale, &out, false)?;
    Ok(record(out, &[x], || Box::new(SumBackward { outer, reduce, inner, scale })))
}

/// Sum of all elements, as a one-element tensor of shape \[1\].
pub fn sum(x: &Tensor) -> Result<Tensor> {
    reduce_op(x, 1, x.numel(), 1, 1.0, Shape::new(&[1]))
}

/// Mean of all elements, shape \[1\].
pub fn mean(x: &Tensor) -> Result<Tensor> {
    reduce_op(x, 1, x.numel(), 1, 1.0 / x.numel().max(1) as f32, Shape::new(&[1]))
}

fn axis_view(x: &Tensor, axis: usize) -> Result<(usize, usize, usize, Shape)> {
    let d = x.dims();
    if axis >= d.len() {
        return Err(crate::Error::shape("sum_axis", format!("axis {axis} out of range for shape {}", x.shape())));
    }
    let outer: usize = d[..axis].iter().product();
    let inner: usize = d[axis + 1..].iter().product();
    let mut out: Vec<usize> = d.to_vec();
    out.remove(axis);
    if out.is_empty() {
        out.push(1);
    }
    Ok((outer, d[axis], inner, Shape(out)))
}

/// Sum over one axis (the axis is removed from the shape).
pub fn sum_axis(x: &Tensor, axis: usize) -> Result<Tensor> {
    let (outer, reduce, inner, shape) = axis_view(x, axis)?;
    reduce_op(x, outer, reduce, inner, 1.0, shape)
}

/// Mean over one axis.
pub fn mean_axis(x: &Tensor, axis: usize) -> Result<Tensor> {
    let (outer, reduce, inner, shape) = axis_view(x, axis)?;
    reduce_op(x, outer, reduce, inner, 1.0 / reduce.max(1) as f32, shape)
}

pub mod reference {
    /// Sum over the middle axis of [outer, reduce, inner].
    pub fn sum_axis(x: &[f64], outer: usize, reduce: usize, inner: usize) -> Vec<f64> {
        let mut out = vec![0.0; outer * inner];
        for q in 0..outer {
            for r in 0..reduce {
                for i in 0..inner {
                    out[q * inner + i] += x[(q * reduce + r) * inner + i];
                }
            }
        }
        out
    }
}
