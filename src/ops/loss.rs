//! The RelMobNet loss (paper eq. 3): Σᵢ (‖t̂ᵢ − tᵢ‖₂ + ‖q̂ᵢ − qᵢ‖₂), no weighting
//! hyperparameter. Its gradient is 0 where a distance is 0, so it stays finite.

use crate::autograd::{record, Backward, GradSink};
use crate::error::Result;
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::{groups_for, reduce, R, RW};
use crate::tensor::{expect_shape, Tensor};

pub static FAMILY: ShaderFamily =
    crate::shader_family!("loss", include_str!("../../shaders/loss.wgsl"), Params, [ov::WG]);

/// The family's override constants.
pub mod ov {
    pub use crate::gpu::WG;
}

crate::kernel_params! {
    /// Mirrors `Params` in loss.wgsl.
    pub struct Params {
        pub batch: u32,
        pub accumulate: u32,
        pub _pad: [u32; 2],
    }
}

pub const FORWARD: KernelSpec = KernelSpec::new(&FAMILY, "forward", &[R, R, R, R, RW]);
pub const BACKWARD: KernelSpec = KernelSpec::new(&FAMILY, "backward", &[R, R, R, R, R, RW, RW]);

const WG: usize = 64;

struct DistancesBackward;
impl Backward for DistancesBackward {
    fn name(&self) -> &'static str {
        "pose_distances"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let (t_hat, q_hat, t, q) = (&inputs[0], &inputs[1], &inputs[2], &inputs[3]);
        let batch = t_hat.dims()[0];
        let gt = Tensor::uninit(g.gpu(), [batch, 3])?;
        let gq = Tensor::uninit(g.gpu(), [batch, 4])?;
        let params = Params { batch: batch as u32, accumulate: 0, _pad: [0; 2] };
        g.gpu().dispatch(
            &BACKWARD,
            &[ov::WG.set(WG)],
            &params,
            &[t_hat.binding(), q_hat.binding(), t.binding(), q.binding(), g.binding(), gt.binding(), gq.binding()],
            grid(groups_for(batch, WG)),
        )?;
        grads.accumulate(t_hat, gt)?;
        grads.accumulate(q_hat, gq)
    }
}

/// Per pair, (‖t̂ − t‖₂, ‖q̂ − q‖₂) as a [B, 2] tensor. t̂, t: [B, 3]; q̂, q: [B, 4].
pub fn pose_distances(t_hat: &Tensor, q_hat: &Tensor, t: &Tensor, q: &Tensor) -> Result<Tensor> {
    let batch = t_hat.dims().first().copied().unwrap_or(0);
    expect_shape("pose_loss", "predicted translation", t_hat, &[batch, 3])?;
    expect_shape("pose_loss", "predicted rotation", q_hat, &[batch, 4])?;
    expect_shape("pose_loss", "target translation", t, &[batch, 3])?;
    expect_shape("pose_loss", "target rotation", q, &[batch, 4])?;
    for other in [q_hat, t, q] {
        t_hat.check_same_gpu(other, "pose_loss")?;
    }
    let out = Tensor::uninit(t_hat.gpu(), [batch, 2])?;
    let params = Params { batch: batch as u32, accumulate: 0, _pad: [0; 2] };
    t_hat.gpu().dispatch(
        &FORWARD,
        &[ov::WG.set(WG)],
        &params,
        &[t_hat.binding(), q_hat.binding(), t.binding(), q.binding(), out.binding()],
        grid(groups_for(batch, WG)),
    )?;
    Ok(record(out, &[t_hat, q_hat, t, q], || Box::new(DistancesBackward)))
}

/// The loss: Σᵢ (‖t̂ᵢ − tᵢ‖₂ + ‖q̂ᵢ − qᵢ‖₂), shape \[1\].
pub fn pose_loss(t_hat: &Tensor, q_hat: &Tensor, t: &Tensor, q: &Tensor) -> Result<Tensor> {
    reduce::sum(&pose_distances(t_hat, q_hat, t, q)?)
}

pub mod reference {
    /// Per-pair (d_t, d_q).
    pub fn pose_distances(t_hat: &[f64], q_hat: &[f64], t: &[f64], q: &[f64], batch: usize) -> Vec<[f64; 2]> {
        (0..batch)
            .map(|i| {
                let dt = (0..3).map(|c| (t_hat[3 * i + c] - t[3 * i + c]).powi(2)).sum::<f64>().sqrt();
                let dq = (0..4).map(|c| (q_hat[4 * i + c] - q[4 * i + c]).powi(2)).sum::<f64>().sqrt();
                [dt, dq]
            })
            .collect()
    }

    pub fn pose_loss(t_hat: &[f64], q_hat: &[f64], t: &[f64], q: &[f64], batch: usize) -> f64 {
        pose_distances(t_hat, q_hat, t, q, batch).iter().map(|d| d[0] + d[1]).sum()
    }
}
