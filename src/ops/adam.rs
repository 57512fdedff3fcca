//! Adam's fused update kernel (adam.wgsl): one dispatch per parameter tensor updates the
//! parameter and both moments (four elements a thread where the tensors allow), and flags a
//! non-finite gradient. The optimizer's state machine (steps, bias corrections, moments per
//! parameter) is the optimizer module.

use crate::error::Result;
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::{groups_for, R, RW};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily =
    crate::shader_family!("adam", include_str!("../../shaders/adam.wgsl"), Params, [ov::WG]);

/// The family's override constants.
pub mod ov {
    pub use crate::gpu::WG;
}

crate::kernel_params! {
    /// Mirrors `Params` in adam.wgsl.
    pub struct Params {
        pub n: u32,
        pub slot: u32,
        pub _pad0: [u32; 2],
        pub beta2: f32,
        pub one_minus_beta1: f32,
        pub one_minus_beta2: f32,
        pub eps: f32,
        pub weight_decay: f32,
        pub step_size: f32,
        pub bias_correction2_sqrt: f32,
        pub _pad1: f32,
    }
}

pub const STEP: KernelSpec = KernelSpec::new(&FAMILY, "step", &[R, RW, RW, RW, RW]);
pub const STEP4: KernelSpec = KernelSpec::new(&FAMILY, "step4", &[R, RW, RW, RW, RW]);

/// Which entry point an update uses: `Auto` takes `step4` wherever it applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdamKernel {
    /// One element a thread (any size and alignment).
    Scalar,
    /// Four elements a thread through vec4 accesses, where the size is a multiple of 4 and
    /// every tensor starts on 16 bytes; otherwise `Scalar`.
    Auto,
}

const WG: usize = 64;

/// The per-step hyperparameters of one update (bias corrections folded in).
#[derive(Clone, Copy, Debug)]
pub struct Update {
    pub beta2: f32,
    pub one_minus_beta1: f32,
    pub one_minus_beta2: f32,
    pub eps: f32,
    pub weight_decay: f32,
    pub step_size: f32,
    pub bias_correction2_sqrt: f32,
    /// Which entry point (the optimizer's is `Auto`; the benches and tests compare both).
    pub kernel: AdamKernel,
}

/// Records one update of `param` from `grad` with `h.kernel`'s entry point; `status[slot]` is
/// set when `grad` has a non-finite element.
pub fn update(
    h: &Update,
    slot: usize,
    grad: &Tensor,
    param: &Tensor,
    exp_avg: &Tensor,
    exp_avg_sq: &Tensor,
    status: &Tensor,
) -> Result<()> {
    let params = Params {
        n: param.numel() as u32,
        slot: slot as u32,
        _pad0: [0; 2],
        beta2: h.beta2,
        one_minus_beta1: h.one_minus_beta1,
        one_minus_beta2: h.one_minus_beta2,
        eps: h.eps,
        weight_decay: h.weight_decay,
        step_size: h.step_size,
        bias_correction2_sqrt: h.bias_correction2_sqrt,
        _pad1: 0.0,
    };
    let aligned = [grad, param, exp_avg, exp_avg_sq].iter().all(|t| t.buffer().1.is_multiple_of(16));
    let vec4 = h.kernel == AdamKernel::Auto && param.numel().is_multiple_of(4) && aligned;
    let (spec, per_thread) = if vec4 { (&STEP4, 4) } else { (&STEP, 1) };
    param.gpu().dispatch(
        spec,
        &[ov::WG.set(WG)],
        &params,
        &[grad.binding(), param.binding(), exp_avg.binding(), exp_avg_sq.binding(), status.binding()],
        grid(groups_for(param.numel().div_ceil(per_thread), WG)),
    )
}
