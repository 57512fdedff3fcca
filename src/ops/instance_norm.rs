//! torch.nn.InstanceNorm2d (affine, no running statistics) with the ReLU or the residual
//! add that follows it in fast-neural-style's network fused into the same pass. Inference
//! only.

use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::{R, RW};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily =
    crate::shader_family!("instance_norm", include_str!("../../shaders/instance_norm.wgsl"), Params, []);

crate::kernel_params! {
    /// Mirrors `Params` in instance_norm.wgsl.
    pub struct Params {
        pub planes: u32,
        pub channels: u32,
        pub hw: u32,
        pub relu: u32,
        pub residual: u32,
        pub eps: f32,
        pub _pad: [u32; 2],
    }
}

pub const FORWARD: KernelSpec = KernelSpec::new(&FAMILY, "forward", &[R, R, R, R, RW]);

/// PyTorch's InstanceNorm2d default.
pub const EPS: f32 = 1e-5;

/// What follows the normalisation in the same pass.
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    /// max(·, 0) after the affine step.
    pub relu: bool,
    /// Added last (a residual block's identity), same shape as x.
    pub residual: Option<&'a Tensor>,
}

/// y = epilogue(γ · (x − μ_nc) / √(σ²_nc + eps) + β) for x [N, C, H, W], γ and β \[C\].
pub fn instance_norm(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32, epilogue: Epilogue) -> Result<Tensor> {
    crate::ops::inference_only("instance_norm", &[x, gamma, beta])?;
    let [n, c, h, w] = match x.dims() {
        [n, c, h, w] => [*n, *c, *h, *w],
        _ => return Err(Error::shape("instance_norm", format!("input must be [N, C, H, W], got {}", x.shape()))),
    };
    crate::tensor::expect_shape("instance_norm", "weight", gamma, &[c])?;
    crate::tensor::expect_shape("instance_norm", "bias", beta, &[c])?;
    if let Some(r) = epilogue.residual {
        crate::tensor::expect_shape("instance_norm", "residual", r, x.dims())?;
    }
    if h * w == 0 || !(eps > 0.0) {
        return Err(Error::InvalidArgument(format!("instance_norm: empty planes ({h}×{w}) or eps {eps} ≤ 0")));
    }
    let y = Tensor::uninit(x.gpu(), x.shape().clone())?;
    let params = Params {
        planes: (n * c) as u32,
        channels: c as u32,
        hw: (h * w) as u32,
        relu: epilogue.relu as u32,
        residual: epilogue.residual.is_some() as u32,
        eps,
        _pad: [0; 2],
    };
    let r = epilogue.residual.unwrap_or(x);
    x.gpu().dispatch(
        &FORWARD,
        &[],
        &params,
        &[x.binding(), gamma.binding(), beta.binding(), r.binding(), y.binding()],
        grid((n * c) as u32),
    )?;
    Ok(y)
}

pub mod reference {
    /// Two-pass f64 instance norm with the same epilogue; x [planes = n·c, hw].
    pub fn instance_norm(
        x: &[f64],
        gamma: &[f64],
        beta: &[f64],
        hw: usize,
        eps: f64,
        relu: bool,
        residual: Option<&[f64]>,
    ) -> Vec<f64> {
        let c = gamma.len();
        let mut y = vec![0.0; x.len()];
        for (plane, (xs, ys)) in x.chunks(hw).zip(y.chunks_mut(hw)).enumerate() {
            let mean = xs.iter().sum::<f64>() / hw as f64;
            let var = xs.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / hw as f64;
            let scale = gamma[plane % c] / (var + eps).sqrt();
            for (i, (xv, yv)) in xs.iter().zip(ys.iter_mut()).enumerate() {
                let mut v = (xv - mean) * scale + beta[plane % c];
                if relu {
                    v = v.max(0.0);
                }
                *yv = v + residual.map_or(0.0, |r| r[plane * hw + i]);
            }
        }
        y
    }
}
