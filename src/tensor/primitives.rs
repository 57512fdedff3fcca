//! The elementwise family's launcher and the three kernels the tensor core itself needs:
//! fill (constants, NaN poisoning), in-place accumulation and a plain sum (autograd's
//! gradient accumulation). They live here, not in `ops`, so that `tensor` and `autograd`
//! depend on nothing above them; `ops::elementwise` builds the differentiable ops on them.

use crate::error::{Error, Result};
use crate::gpu::{grid, Access, KernelSpec, ShaderFamily};
use crate::tensor::Tensor;

const R: Access = Access::Read;
const RW: Access = Access::ReadWrite;

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "elementwise",
    include_str!("../../shaders/elementwise.wgsl"),
    Params,
    [ov::WG, ov::PER_THREAD]
);

/// The family's override constants.
pub mod ov {
    use crate::gpu::Override;
    pub use crate::gpu::WG;
    pub const PER_THREAD: Override<u32> = Override::<u32>::new("PER_THREAD");
}

crate::kernel_params! {
    /// Mirrors `Params` in elementwise.wgsl.
    pub struct Params {
        pub n: u32,
        pub accumulate: u32,
        pub alpha: f32,
        pub _pad: u32,
    }
}

pub const fn spec(entry: &'static str, storage: &'static [crate::gpu::Access]) -> KernelSpec {
    KernelSpec::new(&FAMILY, entry, storage)
}

pub const FILL: KernelSpec = spec("fill", &[RW]);
pub const ADD_ASSIGN: KernelSpec = spec("add_assign", &[R, RW]);
pub const ADD: KernelSpec = spec("add", &[R, R, RW]);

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
    let groups = (n.div_ceil((WG * how.per_thread) as usize)).max(1) as u32;
    gpu.dispatch(spec, &[ov::WG.set(WG), ov::PER_THREAD.set(how.per_thread)], &params, &bindings, grid(groups))
}

pub fn same_shape(op: &'static str, a: &Tensor, b: &Tensor) -> Result<()> {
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

/// `a + b` into a fresh tensor (no autograd).
pub fn add_new(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    same_shape("add", a, b)?;
    let out = Tensor::uninit(a.gpu(), a.shape().clone())?;
    launch(&ADD, &[a, b, &out], a.numel(), false, 0.0, Launch::default())?;
    Ok(out)
}
