//! Squeeze-excite as torchvision's `SqueezeExcitation` (with its MobileNetV3 settings:
//! ReLU, then hard-sigmoid): s = hardsigmoid(fc2(relu(fc1(avgpool(x))))), y = x · s.
//! fc1 and fc2 are 1×1 convolutions on a 1×1 map, i.e. linear layers; the block is composed
//! from the pool, linear and elementwise kernels plus the channel-wise multiply here.

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::matmul::linear;
use crate::ops::{elementwise, groups_for, pool, R, RW};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "squeeze_excite",
    concat!(include_str!("../../shaders/squeeze_excite.wgsl"), include_str!("../../shaders/lib/index.wgsl")),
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
    /// Mirrors `Params` in squeeze_excite.wgsl.
    pub struct Params {
        pub planes: u32,
        pub hw: u32,
        pub accumulate: u32,
        pub _pad: u32,
    }
}

pub const SCALE_FORWARD: KernelSpec = KernelSpec::new(&FAMILY, "forward", &[R, R, RW]);
pub const SCALE_BACKWARD_INPUT: KernelSpec = KernelSpec::new(&FAMILY, "backward_input", &[R, R, RW]);
pub const SCALE_FORWARD4: KernelSpec = KernelSpec::new(&FAMILY, "forward4", &[R, R, RW]);
pub const SCALE_BACKWARD_INPUT4: KernelSpec = KernelSpec::new(&FAMILY, "backward_input4", &[R, R, RW]);
pub const SCALE_BACKWARD_SCALE: KernelSpec = KernelSpec::new(&FAMILY, "backward_scale", &[R, R, RW]);
pub const SCALE_BACKWARD_SCALE_ROWS: KernelSpec = KernelSpec::new(&FAMILY, "backward_scale_rows", &[R, R, RW]);

/// The scale gradient sums each plane in one thread when there are at least this many planes
/// (enough threads to fill the machine; criterion: 1.6× faster than a workgroup per plane
/// on 8×120 planes of 34×60, 7.7× on 8×960 planes of 9×15), else in a workgroup per plane.
const THREAD_PER_PLANE_FROM: usize = 512;

const WG: usize = 64;

fn plane_dims(x: &Tensor) -> Result<(usize, usize, usize)> {
    match x.dims() {
        [n, c, h, w] => Ok((*n, *c, h * w)),
        _ => Err(Error::shape("scale_channels", format!("input must be [N, C, H, W], got {}", x.shape()))),
    }
}

/// Kernels of the channel-wise multiply and its input gradient.
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ScaleKernel {
    /// Four values per storage-buffer access where the tensor allows it, else one.
    #[default]
    Auto,
    /// One value per access: the twin the vec4 kernels are tested against.
    Scalar,
}

impl ScaleKernel {
    /// The vec4 kernels need whole vec4s of at most two planes (N·C·HW a multiple of 4,
    /// HW ≥ 4) and 16-byte aligned x (or dy) and output.
    fn spec(
        self,
        (n, c, hw): (usize, usize, usize),
        [a, out]: [&Tensor; 2],
        forward: bool,
    ) -> (&'static KernelSpec, u32) {
        let elements = n * c * hw;
        let vec4 = self == ScaleKernel::Auto
            && hw >= 4
            && elements.is_multiple_of(4)
            && [a, out].iter().all(|t| t.buffer().1.is_multiple_of(16));
        match (vec4, forward) {
            (true, true) => (&SCALE_FORWARD4, groups_for(elements / 4, WG)),
            (true, false) => (&SCALE_BACKWARD_INPUT4, groups_for(elements / 4, WG)),
            (false, true) => (&SCALE_FORWARD, groups_for(elements, WG)),
            (false, false) => (&SCALE_BACKWARD_INPUT, groups_for(elements, WG)),
        }
    }
}

struct ScaleBackward {
    kernel: ScaleKernel,
}

impl Backward for ScaleBackward {
    fn name(&self) -> &'static str {
        "scale_channels"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let (x, s) = (&inputs[0], &inputs[1]);
        let (n, c, hw) = plane_dims(x)?;
        let gpu = x.gpu();
        grads.accumulate_with(x, |into| {
            let (out, fresh) = crate::ops::grad_out(gpu, into, x.shape().clone())?;
            let (spec, groups) = self.kernel.spec((n, c, hw), [g, &out], false);
            launch(spec, [g, s, &out], (n, c, hw), into.is_some(), groups)?;
            Ok(fresh)
        })?;
        grads.accumulate_with(s, |into| {
            let (out, fresh) = crate::ops::grad_out(gpu, into, s.shape().clone())?;
            launch_scale_gradient(g, x, &out, into.is_some(), ScaleGradKernel::for_planes(n * c))?;
            Ok(fresh)
        })
    }
}

/// Records one of this file's kernels on bindings (a, b, out) for x of `dims` (N, C, H·W),
/// specialised to the plane size.
fn launch(
    spec: &KernelSpec,
    [a, b, out]: [&Tensor; 3],
    (n, c, hw): (usize, usize, usize),
    accumulate: bool,
    groups: u32,
) -> Result<()> {
    let p = Params { planes: (n * c) as u32, hw: hw as u32, accumulate: accumulate as u32, _pad: 0 };
    let overrides = [ov::WG.set(WG), ov::HW.set(hw)];
    a.gpu().dispatch(spec, &overrides, &p, &[a.binding(), b.binding(), out.binding()], grid(groups))
}

#[doc(hidden)]
/// Kernel of the scale gradient ds[n, c] = Σ_hw dy·x (benchmarks compare them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScaleGradKernel {
    /// One workgroup per plane and a tree in workgroup memory (few planes).
    WorkgroupPerPlane,
    /// One thread per plane summing in order (many planes).
    ThreadPerPlane,
}

impl ScaleGradKernel {
    /// The kernel autograd uses for `planes` = N·C planes.
    pub fn for_planes(planes: usize) -> ScaleGradKernel {
        if planes >= THREAD_PER_PLANE_FROM {
            ScaleGradKernel::ThreadPerPlane
        } else {
            ScaleGradKernel::WorkgroupPerPlane
        }
    }
}

fn launch_scale_gradient(
    g: &Tensor,
    x: &Tensor,
    out: &Tensor,
    accumulate: bool,
    kernel: ScaleGradKernel,
) -> Result<()> {
    let (n, c, hw) = plane_dims(x)?;
    let (spec, groups) = match kernel {
        ScaleGradKernel::WorkgroupPerPlane => (&SCALE_BACKWARD_SCALE, (n * c) as u32),
        ScaleGradKernel::ThreadPerPlane => (&SCALE_BACKWARD_SCALE_ROWS, groups_for(n * c, WG)),
    };
    launch(spec, [g, x, out], (n, c, hw), accumulate, groups)
}

#[doc(hidden)]
/// ds [N, C] of `scale_channels` from dy and x [N, C, H, W] with a chosen kernel (no autograd).
pub fn scale_gradient_with(g: &Tensor, x: &Tensor, kernel: ScaleGradKernel) -> Result<Tensor> {
    let (n, c, _) = plane_dims(x)?;
    if g.numel() != x.numel() {
        return Err(Error::shape("scale_channels backward", format!("dy {} for input {}", g.shape(), x.shape())));
    }
    let out = Tensor::uninit(x.gpu(), [n, c])?;
    launch_scale_gradient(g, x, &out, false, kernel)?;
    Ok(out)
}

/// y[n, c, h, w] = x[n, c, h, w] · s[n, c].
pub fn scale_channels(x: &Tensor, s: &Tensor) -> Result<Tensor> {
    scale_channels_with(x, s, ScaleKernel::Auto)
}

/// [`scale_channels`] with a chosen kernel for the multiply and its input gradient (tests and
/// benchmarks).
#[doc(hidden)]
pub fn scale_channels_with(x: &Tensor, s: &Tensor, kernel: ScaleKernel) -> Result<Tensor> {
    x.check_same_gpu(s, "scale_channels")?;
    let (n, c, hw) = plane_dims(x)?;
    if s.numel() != n * c || s.dims()[0] != n {
        return Err(Error::shape(
            "scale_channels",
            format!("scale {} for input {} (expected [{n}, {c}])", s.shape(), x.shape()),
        ));
    }
    let y = Tensor::uninit(x.gpu(), x.shape().clone())?;
    let (spec, groups) = kernel.spec((n, c, hw), [x, &y], true);
    launch(spec, [x, s, &y], (n, c, hw), false, groups)?;
    Ok(record(y, &[x, s], || Box::new(ScaleBackward { kernel })))
}

/// The whole block: fc1 weight [S, C] (or torchvision's [S, C, 1, 1]), bias \[S\]; fc2 weight
/// [C, S] (or [C, S, 1, 1]), bias \[C\].
pub fn squeeze_excite(x: &Tensor, fc1_w: &Tensor, fc1_b: &Tensor, fc2_w: &Tensor, fc2_b: &Tensor) -> Result<Tensor> {
    let (n, c, _) = plane_dims(x)?;
    let squeeze = fc1_w.dims()[0];
    let w1 = fc1_w.reshape([squeeze, fc1_w.numel() / squeeze.max(1)])?;
    let w2 = fc2_w.reshape([fc2_w.dims()[0], fc2_w.numel() / fc2_w.dims()[0].max(1)])?;
    let pooled = pool::adaptive_avg_pool2d(x, 1, 1)?.reshape([n, c])?;
    let hidden = elementwise::relu(&linear::linear(&pooled, &w1, Some(fc1_b))?)?;
    let scale = elementwise::hardsigmoid(&linear::linear(&hidden, &w2, Some(fc2_b))?)?;
    scale_channels(x, &scale)
}
