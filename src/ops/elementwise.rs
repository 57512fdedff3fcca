//! Elementwise ops on same-shape tensors: add, mul, scale, fill, in-place accumulate, and
//! the activations ReLU, hard-swish and hard-sigmoid with PyTorch's gradients.

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec};
use crate::ops::{groups_for, kernel, R, RW};
use crate::tensor::Tensor;

pub const SHADER: &str = include_str!("../../shaders/elementwise.wgsl");

/// Mirrors `Params` in elementwise.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub n: u32,
    pub accumulate: u32,
    pub alpha: f32,
    pub _pad: u32,
}

const fn spec(entry: &'static str, storage: &'static [crate::gpu::Access]) -> KernelSpec {
    kernel("elementwise", SHADER, entry, storage)
}

pub const FILL: KernelSpec = spec("fill", &[RW]);
pub const SCALE: KernelSpec = spec("scale", &[R, RW]);
pub const ADD_ASSIGN: KernelSpec = spec("add_assign", &[R, RW]);
pub const ADD: KernelSpec = spec("add", &[R, R, RW]);
pub const MUL: KernelSpec = spec("mul", &[R, R, RW]);

const WG: u32 = 64;

/// Elements per invocation: 1 is the simple kernel, 4 the default (fewer invocations,
/// better SIMD use on lavapipe). Benchmarks compare them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Launch {
    pub per_thread: u32,
}

impl Default for Launch {
    fn default() -> Self {
        Launch { per_thread: 4 }
    }
}

/// Records one elementwise kernel over `n` elements.
pub fn launch(
    spec: &KernelSpec,
    tensors: &[&Tensor],
    n: usize,
    accumulate: bool,
    alpha: f32,
    how: Launch,
) -> Result<()> {
    let gpu = tensors[0].gpu();
    let params = Params { n: n as u32, accumulate: accumulate as u32, alpha, _pad: 0 };
    let bindings: Vec<_> = tensors.iter().map(|t| t.binding()).collect();
    let groups = groups_for(n, (WG * how.per_thread) as usize);
    gpu.dispatch(spec, &[("WG", WG as f64), ("PER_THREAD", how.per_thread as f64)], &params, &bindings, grid(groups))
}

fn same_shape(op: &'static str, a: &Tensor, b: &Tensor) -> Result<()> {
    a.check_same_gpu(b, op)?;
    if a.dims() != b.dims() {
        return Err(Error::shape(op, format!("left operand {} and right operand {} differ", a.shape(), b.shape())));
    }
    Ok(())
}

/// Fills `t` with `value` (no autograd).
pub fn fill(t: &Tensor, value: f32) -> Result<()> {
    launch(&FILL, &[t], t.numel(), false, value, Launch::default())
}

/// `dst += alpha * src` in place (no autograd; used for gradient accumulation).
pub fn axpy_assign(dst: &Tensor, src: &Tensor, alpha: f32) -> Result<()> {
    same_shape("add_assign", dst, src)?;
    launch(&ADD_ASSIGN, &[src, dst], dst.numel(), false, alpha, Launch::default())
}

/// `dst += src` in place.
pub fn add_assign(dst: &Tensor, src: &Tensor) -> Result<()> {
    axpy_assign(dst, src, 1.0)
}

struct AddBackward;
impl Backward for AddBackward {
    fn name(&self) -> &'static str {
        "add"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        grads.accumulate(&inputs[0], g.clone())?;
        grads.accumulate(&inputs[1], g.clone())
    }
}

/// `a + b` (same shapes); also the residual add.
pub fn add(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    same_shape("add", a, b)?;
    let out = Tensor::uninit(a.gpu(), a.shape().clone())?;
    launch(&ADD, &[a, b, &out], a.numel(), false, 0.0, Launch::default())?;
    Ok(record(out, &[a, b], || Box::new(AddBackward)))
}

/// `out (+)= a * b`, the raw kernel.
fn mul_kernel(a: &Tensor, b: &Tensor, out: &Tensor, accumulate: bool) -> Result<()> {
    launch(&MUL, &[a, b, out], a.numel(), accumulate, 0.0, Launch::default())
}

struct MulBackward;
impl Backward for MulBackward {
    fn name(&self) -> &'static str {
        "mul"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let (a, b) = (&inputs[0], &inputs[1]);
        grads.accumulate_with(a, |existing| match existing {
            Some(e) => mul_kernel(g, b, e, true).map(|_| None),
            None => {
                let ga = Tensor::uninit(g.gpu(), g.shape().clone())?;
                mul_kernel(g, b, &ga, false)?;
                Ok(Some(ga))
            }
        })?;
        grads.accumulate_with(b, |existing| match existing {
            Some(e) => mul_kernel(g, a, e, true).map(|_| None),
            None => {
                let gb = Tensor::uninit(g.gpu(), g.shape().clone())?;
                mul_kernel(g, a, &gb, false)?;
                Ok(Some(gb))
            }
        })
    }
}

/// `a * b` elementwise (same shapes).
pub fn mul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    same_shape("mul", a, b)?;
    let out = Tensor::uninit(a.gpu(), a.shape().clone())?;
    mul_kernel(a, b, &out, false)?;
    Ok(record(out, &[a, b], || Box::new(MulBackward)))
}

struct ScaleBackward(f32);
impl Backward for ScaleBackward {
    fn name(&self) -> &'static str {
        "scale"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        grads.accumulate(&inputs[0], scale(g, self.0)?)
    }
}

/// `alpha * x`.
pub fn scale(x: &Tensor, alpha: f32) -> Result<Tensor> {
    let out = Tensor::uninit(x.gpu(), x.shape().clone())?;
    launch(&SCALE, &[x, &out], x.numel(), false, alpha, Launch::default())?;
    Ok(record(out, &[x], || Box::new(ScaleBackward(alpha))))
}

/// The activations of MobileNetV3, with PyTorch's definitions and gradients.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Activation {
    Relu,
    Hardswish,
    Hardsigmoid,
}

impl Activation {
    fn forward_spec(self) -> KernelSpec {
        match self {
            Activation::Relu => spec("relu_forward", &[R, RW]),
            Activation::Hardswish => spec("hardswish_forward", &[R, RW]),
            Activation::Hardsigmoid => spec("hardsigmoid_forward", &[R, RW]),
        }
    }
    fn backward_spec(self) -> KernelSpec {
        match self {
            Activation::Relu => spec("relu_backward", &[R, R, RW]),
            Activation::Hardswish => spec("hardswish_backward", &[R, R, RW]),
            Activation::Hardsigmoid => spec("hardsigmoid_backward", &[R, R, RW]),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Activation::Relu => "relu",
            Activation::Hardswish => "hardswish",
            Activation::Hardsigmoid => "hardsigmoid",
        }
    }
}

struct ActivationBackward(Activation);
impl Backward for ActivationBackward {
    fn name(&self) -> &'static str {
        self.0.name()
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let x = &inputs[0];
        grads.accumulate_with(x, |existing| activation_backward(x, g, self.0, existing, Launch::default()))
    }
}

/// Applies an activation.
pub fn activation(x: &Tensor, act: Activation) -> Result<Tensor> {
    activation_with(x, act, Launch::default())
}

/// Applies an activation with an explicit kernel variant (benchmarks).
pub fn activation_with(x: &Tensor, act: Activation, how: Launch) -> Result<Tensor> {
    let out = Tensor::uninit(x.gpu(), x.shape().clone())?;
    launch(&act.forward_spec(), &[x, &out], x.numel(), false, 0.0, how)?;
    Ok(record(out, &[x], || Box::new(ActivationBackward(act))))
}

pub fn relu(x: &Tensor) -> Result<Tensor> {
    activation(x, Activation::Relu)
}
pub fn hardswish(x: &Tensor) -> Result<Tensor> {
    activation(x, Activation::Hardswish)
}
pub fn hardsigmoid(x: &Tensor) -> Result<Tensor> {
    activation(x, Activation::Hardsigmoid)
}

/// The activation's backward kernel: gx = gy · act'(x). With `accumulate_into` it adds into
/// that tensor in place and returns `None`; otherwise it returns a new gradient.
pub fn activation_backward(
    x: &Tensor,
    gy: &Tensor,
    act: Activation,
    accumulate_into: Option<&Tensor>,
    how: Launch,
) -> Result<Option<Tensor>> {
    same_shape(act.name(), x, gy)?;
    match accumulate_into {
        Some(gx) => {
            same_shape(act.name(), x, gx)?;
            launch(&act.backward_spec(), &[x, gy, gx], x.numel(), true, 0.0, how)?;
            Ok(None)
        }
        None => {
            let gx = Tensor::uninit(x.gpu(), x.shape().clone())?;
            launch(&act.backward_spec(), &[x, gy, &gx], x.numel(), false, 0.0, how)?;
            Ok(Some(gx))
        }
    }
}

/// f64 CPU references with PyTorch's semantics.
pub mod reference {
    use super::Activation;

    pub fn activation(x: f64, act: Activation) -> f64 {
        match act {
            Activation::Relu => x.max(0.0),
            Activation::Hardswish => x * (x + 3.0).clamp(0.0, 6.0) / 6.0,
            Activation::Hardsigmoid => (x + 3.0).clamp(0.0, 6.0) / 6.0,
        }
    }

    /// d act / dx as PyTorch defines it, including at the kinks.
    pub fn activation_grad(x: f64, act: Activation) -> f64 {
        match act {
            Activation::Relu => {
                if x > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Activation::Hardswish => {
                if x <= -3.0 {
                    0.0
                } else if x < 3.0 {
                    x / 3.0 + 0.5
                } else {
                    1.0
                }
            }
            Activation::Hardsigmoid => {
                if x > -3.0 && x < 3.0 {
                    1.0 / 6.0
                } else {
                    0.0
                }
            }
        }
    }
}
