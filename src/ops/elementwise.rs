//! Elementwise ops on same-shape tensors: add, mul, scale, fill, in-place accumulate, and
//! the activations ReLU, hard-swish and hard-sigmoid with PyTorch's gradients.

use crate::autograd::{record, Backward, GradSink};
use crate::error::Result;
use crate::gpu::KernelSpec;
use crate::ops::output::{write_or_accumulate, Fresh};
use crate::ops::{R, RW};
use crate::tensor::Tensor;

pub use crate::tensor::{
    add_assign, add_into, axpy_assign, elementwise_ov as ov, elementwise_spec as spec, fill,
    launch_elementwise as launch, same_shape, ElementwiseLaunch as Launch, ElementwiseParams as Params, ADD, ADD4,
    ADD_ASSIGN, ELEMENTWISE as FAMILY, FILL,
};

pub const SCALE: KernelSpec = spec("scale", &[R, RW]);
pub const MUL: KernelSpec = spec("mul", &[R, R, RW]);
pub const RELU_FORWARD: KernelSpec = spec("relu_forward", &[R, RW]);
pub const HARDSWISH_FORWARD: KernelSpec = spec("hardswish_forward", &[R, RW]);
pub const HARDSIGMOID_FORWARD: KernelSpec = spec("hardsigmoid_forward", &[R, RW]);
pub const RELU_BACKWARD: KernelSpec = spec("relu_backward", &[R, R, RW]);
pub const HARDSWISH_BACKWARD: KernelSpec = spec("hardswish_backward", &[R, R, RW]);
pub const HARDSIGMOID_BACKWARD: KernelSpec = spec("hardsigmoid_backward", &[R, R, RW]);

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
    let out = crate::tensor::add_new(a, b)?;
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
        grads.accumulate_with(a, |existing| {
            write_or_accumulate(existing, g.gpu(), g.shape().clone(), Fresh::Uninit, |e, accumulate| {
                mul_kernel(g, b, e, accumulate)
            })
        })?;
        grads.accumulate_with(b, |existing| {
            write_or_accumulate(existing, g.gpu(), g.shape().clone(), Fresh::Uninit, |e, accumulate| {
                mul_kernel(g, a, e, accumulate)
            })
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

/// An activation fused into the kernel that produces its input, as its code: batch norm's
/// `Params.activation` (`ACT_NONE`, `ACT_RELU`, `ACT_HARDSWISH` in shaders/batchnorm/per_value.wgsl) and the
/// `ACT` override of the convolution kernels (matmul, conv_depthwise, conv_dense).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum FusedActivation {
    None = 0,
    Relu = 1,
    Hardswish = 2,
}

impl FusedActivation {
    pub fn of(activation: Option<Activation>) -> Result<FusedActivation> {
        match activation {
            None => Ok(FusedActivation::None),
            Some(Activation::Relu) => Ok(FusedActivation::Relu),
            Some(Activation::Hardswish) => Ok(FusedActivation::Hardswish),
            Some(other) => Err(crate::error::Error::InvalidArgument(format!(
                "{other:?} cannot be fused into the kernel before it"
            ))),
        }
    }
}

impl Activation {
    fn forward_spec(self) -> KernelSpec {
        match self {
            Activation::Relu => RELU_FORWARD,
            Activation::Hardswish => HARDSWISH_FORWARD,
            Activation::Hardsigmoid => HARDSIGMOID_FORWARD,
        }
    }
    fn backward_spec(self) -> KernelSpec {
        match self {
            Activation::Relu => RELU_BACKWARD,
            Activation::Hardswish => HARDSWISH_BACKWARD,
            Activation::Hardsigmoid => HARDSIGMOID_BACKWARD,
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

#[doc(hidden)]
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
