//! AdaptiveAvgPool2d (PyTorch's bins, any output size) with backward.

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::{groups_for, R, RW};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "pool",
    concat!(include_str!("../../shaders/pool.wgsl"), include_str!("../../shaders/lib/index.wgsl")),
    Params,
    [ov::WG, ov::HW]
);

/// The family's override constants.
pub mod ov {
    use crate::gpu::Override;
    pub use crate::gpu::WG;
    pub const HW: Override<u32> = Override::<u32>::new("HW");
}

crate::kernel_params! {
    /// Mirrors `Params` in pool.wgsl.
    pub struct Params {
        pub planes: u32,
        pub h: u32,
        pub w: u32,
        pub oh: u32,
        pub ow: u32,
        pub accumulate: u32,
        pub _pad: [u32; 2],
    }
}

pub const FORWARD: KernelSpec = KernelSpec::new(&FAMILY, "forward", &[R, RW]);
pub const BACKWARD: KernelSpec = KernelSpec::new(&FAMILY, "backward", &[R, RW]);
pub const BACKWARD_GLOBAL: KernelSpec = KernelSpec::new(&FAMILY, "backward_global", &[R, RW]);
pub const BACKWARD_GLOBAL4: KernelSpec = KernelSpec::new(&FAMILY, "backward_global4", &[R, RW]);

const WG: usize = 64;

struct PoolBackward {
    params: Params,
}

impl Backward for PoolBackward {
    fn name(&self) -> &'static str {
        "adaptive_avg_pool2d"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let x = &inputs[0];
        let kernel = if self.params.oh == 1 && self.params.ow == 1 {
            PoolBackwardKernel::Global4
        } else {
            PoolBackwardKernel::General
        };
        grads.accumulate_with(x, |into| {
            let (dx, fresh) = crate::ops::grad_out(x.gpu(), into, x.shape().clone())?;
            launch_backward(g, &dx, Params { accumulate: into.is_some() as u32, ..self.params }, kernel)?;
            Ok(fresh)
        })
    }
}

#[doc(hidden)]
/// Kernel of the pooling backward (benchmarks compare them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoolBackwardKernel {
    /// Any output size: each input gathers from the bins that contain it.
    General,
    /// Global pooling only (1×1 output): a broadcast of dy / (H·W).
    Global,
    /// `Global` writing four values per access where dx is whole vec4s of at most two planes
    /// (N·C·H·W a multiple of 4, H·W ≥ 4) and 16-byte aligned, else `Global`.
    Global4,
}

fn launch_backward(g: &Tensor, dx: &Tensor, p: Params, kernel: PoolBackwardKernel) -> Result<()> {
    let hw = (p.h * p.w) as usize;
    let vec4 = hw >= 4 && dx.numel().is_multiple_of(4) && dx.buffer().1.is_multiple_of(16);
    let (spec, overrides, threads) = match kernel {
        PoolBackwardKernel::Global4 if vec4 => {
            (&BACKWARD_GLOBAL4, vec![ov::WG.set(WG), ov::HW.set(hw)], dx.numel() / 4)
        }
        PoolBackwardKernel::Global | PoolBackwardKernel::Global4 => {
            (&BACKWARD_GLOBAL, vec![ov::WG.set(WG), ov::HW.set(hw)], dx.numel())
        }
        PoolBackwardKernel::General => (&BACKWARD, vec![ov::WG.set(WG)], dx.numel()),
    };
    g.gpu().dispatch(spec, &overrides, &p, &[g.binding(), dx.binding()], grid(groups_for(threads, WG)))
}

#[doc(hidden)]
/// The input gradient of global average pooling of an [N, C, H, W] input, from dy [N, C, 1, 1],
/// with a chosen kernel (no autograd).
pub fn global_pool_backward_with(g: &Tensor, input_dims: [usize; 4], kernel: PoolBackwardKernel) -> Result<Tensor> {
    let [n, c, h, w] = input_dims;
    if g.numel() != n * c {
        return Err(Error::shape("adaptive_avg_pool2d backward", format!("dy {} for input {input_dims:?}", g.shape())));
    }
    let p = Params { planes: (n * c) as u32, h: h as u32, w: w as u32, oh: 1, ow: 1, accumulate: 0, _pad: [0; 2] };
    let dx = Tensor::uninit(g.gpu(), input_dims)?;
    launch_backward(g, &dx, p, kernel)?;
    Ok(dx)
}

/// `torch.nn.functional.adaptive_avg_pool2d(x, (oh, ow))` on x [N, C, H, W].
pub fn adaptive_avg_pool2d(x: &Tensor, oh: usize, ow: usize) -> Result<Tensor> {
    let [n, c, h, w] = match x.dims() {
        [n, c, h, w] => [*n, *c, *h, *w],
        _ => return Err(Error::shape("adaptive_avg_pool2d", format!("input must be [N, C, H, W], got {}", x.shape()))),
    };
    if oh == 0 || ow == 0 || h == 0 || w == 0 {
        return Err(Error::InvalidArgument(format!("adaptive_avg_pool2d: output {oh}×{ow} from input {}", x.shape())));
    }
    let params = Params {
        planes: (n * c) as u32,
        h: h as u32,
        w: w as u32,
        oh: oh as u32,
        ow: ow as u32,
        accumulate: 0,
        _pad: [0; 2],
    };
    let y = Tensor::uninit(x.gpu(), [n, c, oh, ow])?;
    x.gpu().dispatch(
        &FORWARD,
        &[ov::WG.set(WG)],
        &params,
        &[x.binding(), y.binding()],
        grid(groups_for(y.numel(), WG)),
    )?;
    Ok(record(y, &[x], || Box::new(PoolBackward { params })))
}

pub mod reference {
    /// Adaptive average pooling of [planes, h, w] to [planes, oh, ow].
    pub fn adaptive_avg_pool2d(x: &[f64], planes: usize, h: usize, w: usize, oh: usize, ow: usize) -> Vec<f64> {
        let mut y = Vec::with_capacity(planes * oh * ow);
        for p in 0..planes {
            for oy in 0..oh {
                let (y0, y1) = (oy * h / oh, ((oy + 1) * h).div_ceil(oh));
                for ox in 0..ow {
                    let (x0, x1) = (ox * w / ow, ((ox + 1) * w).div_ceil(ow));
                    let mut s = 0.0;
                    for iy in y0..y1 {
                        for ix in x0..x1 {
                            s += x[(p * h + iy) * w + ix];
                        }
                    }
                    y.push(s / ((y1 - y0) * (x1 - x0)) as f64);
                }
            }
        }
        y
    }
}
