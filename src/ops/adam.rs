//! Adam's fused update kernel (adam.wgsl): one dispatch per parameter tensor updates the
//! parameter and both moments, and flags a non-finite gradient. The optimizer's state
//! machine (steps, bias corrections, moments per parameter) is the optimizer module.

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
}

/// Records one update of `param` from `grad`; `status[slot]` is set when `grad` has a
/// non-finite element.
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
    param.gpu().dispatch(
        &STEP,
        &[ov::WG.set(WG)],
        &params,
        &[grad.binding(), param.binding(), exp_avg.binding(), exp_avg_sq.binding(), status.binding()],
        grid(groups_for(param.numel(), WG)),
    )
}
