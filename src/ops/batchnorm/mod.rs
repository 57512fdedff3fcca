//! BatchNorm2d with PyTorch's semantics: training mode normalises with the biased batch
//! variance (two passes, no E\[x²\] − E\[x\]² cancellation) and updates the running mean and the
//! unbiased running variance; evaluation mode uses the running statistics. Backward in both.

pub mod fold;

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::elementwise::Activation;
pub use crate::ops::matmul::stats::ChannelPartials;
use crate::ops::{groups_for, R, RW};
use crate::tensor::{expect_shape, Tensor};

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "batchnorm",
    concat!(
        include_str!("../../../shaders/batchnorm/per_value.wgsl"),
        include_str!("../../../shaders/batchnorm/per_vec4.wgsl"),
        include_str!("../../../shaders/lib/index.wgsl")
    ),
    Params,
    [ov::WG, ov::PER_THREAD, ov::HW, ov::CHANNELS, ov::FOLD_KMAJOR, ov::PARTS]
);

/// The family's override constants.
pub mod ov {
    use crate::gpu::Override;
    pub use crate::gpu::WG;
    pub const PER_THREAD: Override<u32> = Override::<u32>::new("PER_THREAD");
    pub const HW: Override<u32> = Override::<u32>::new("HW");
    pub const CHANNELS: Override<u32> = Override::<u32>::new("CHANNELS");
    pub const FOLD_KMAJOR: Override<bool> = Override::<bool>::new("FOLD_KMAJOR");
    pub const PARTS: Override<u32> = Override::<u32>::new("PARTS");
}

crate::kernel_params! {
    /// Mirrors `Params` in shaders/batchnorm/per_value.wgsl.
    pub struct Params {
        pub n: u32,
        pub c: u32,
        pub hw: u32,
        pub update_running: u32,
        pub eps: f32,
        pub factor: f32,
        pub training: u32,
        pub accumulate_params: u32,
        pub accumulate_input: u32,
        pub activation: u32,
        pub _pad: [u32; 2],
    }
}

pub const STATS: KernelSpec = KernelSpec::new(&FAMILY, "stats", &[R, RW, RW, RW]);
pub const FOLD: KernelSpec = KernelSpec::new(&FAMILY, "fold", &[R, R, R, R, R, RW, RW]);
pub const EVAL_STATS: KernelSpec = KernelSpec::new(&FAMILY, "eval_stats", &[R, R, RW]);
pub const NORMALIZE: KernelSpec = KernelSpec::new(&FAMILY, "normalize", &[R, R, R, R, RW]);
pub const BACKWARD_REDUCE: KernelSpec = KernelSpec::new(&FAMILY, "backward_reduce", &[R, R, R, RW, RW, RW, R, R]);
pub const BACKWARD_INPUT: KernelSpec = KernelSpec::new(&FAMILY, "backward_input", &[R, R, R, R, R, RW, R]);
pub const STATS_MERGE: KernelSpec = KernelSpec::new(&FAMILY, "stats_merge", &[R, RW, RW, RW]);
pub const STATS4: KernelSpec = KernelSpec::new(&FAMILY, "stats4", &[R, RW, RW, RW]);
pub const NORMALIZE4: KernelSpec = KernelSpec::new(&FAMILY, "normalize4", &[R, R, R, R, RW]);
pub const BACKWARD_REDUCE4: KernelSpec = KernelSpec::new(&FAMILY, "backward_reduce4", &[R, R, R, RW, RW, RW, R, R]);
pub const BACKWARD_INPUT4: KernelSpec = KernelSpec::new(&FAMILY, "backward_input4", &[R, R, R, R, R, RW, R]);

pub(crate) const WG: usize = 64;
/// Elements per thread of the per-element passes (PER_THREAD in the shader).
const PER_THREAD: usize = 8;
/// Below this many values a channel, a per-channel reduction (statistics, the backward's sums,
/// the merge of partial statistics) runs on NARROW_WG threads instead of WG: at the late
/// stages' 6×11 and 3×6 planes a 64-thread workgroup holds one or two values a thread and
/// pays six barrier rounds for them, where lavapipe runs the 8 threads as one SIMD group.
const NARROW_BELOW: usize = 8192;
const NARROW_WG: usize = 8;

/// Which kernels make the passes over the activations.
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BatchNormPassKernel {
    /// Four values per storage-buffer access where the tensor allows it (`BatchNormPassKernel::width`),
    /// else one; per-channel reductions on NARROW_WG threads below NARROW_BELOW values a channel.
    #[default]
    Auto,
    /// [`BatchNormPassKernel::Auto`]'s passes with every reduction on WG threads (the
    /// benchmarks' twin of the narrow reductions).
    WideReductions,
    /// One value per access, reductions on WG threads: the twin the vec4 kernels are tested against.
    Scalar,
}

/// How a pass reads the activations: one value or four per access.
#[derive(Clone, Copy, PartialEq)]
enum Width {
    One,
    Four,
}

impl BatchNormPassKernel {
    /// The passes read vec4s when the tensor is whole vec4s of at most two planes each
    /// (N·C·HW a multiple of 4, HW ≥ 4) and every operand is 16-byte aligned.
    fn width(self, d: &Dims, operands: &[&Tensor]) -> Width {
        let fits = self != BatchNormPassKernel::Scalar
            && d.hw >= 4
            && (d.n * d.c * d.hw).is_multiple_of(4)
            && operands.iter().all(|t| t.buffer().1.is_multiple_of(16));
        if fits {
            Width::Four
        } else {
            Width::One
        }
    }

    /// Threads a workgroup for a per-channel reduction over `values` values a channel.
    fn reduction_wg(self, values: usize) -> usize {
        if self == BatchNormPassKernel::Auto && values < NARROW_BELOW {
            NARROW_WG
        } else {
            WG
        }
    }
}

/// The per-element passes' grid: PER_THREAD consecutive elements (or vec4s) per thread, flat.
fn element_grid(d: &Dims, width: Width) -> (u32, u32, u32) {
    let per_thread = if width == Width::Four { 4 * PER_THREAD } else { PER_THREAD };
    grid(groups_for((d.n * d.c * d.hw).div_ceil(per_thread), WG))
}

/// Training or evaluation behaviour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BatchNormMode {
    /// Batch statistics; the running statistics move by `factor` (PyTorch's momentum, or
    /// 1 / num_batches_tracked for the cumulative average) when `update_running`.
    Train { factor: f32, update_running: bool },
    /// Running statistics.
    Eval,
}

struct Dims {
    n: usize,
    c: usize,
    hw: usize,
}

fn dims(x: &Tensor) -> Result<Dims> {
    match x.dims() {
        [n, c, h, w] => Ok(Dims { n: *n, c: *c, hw: h * w }),
        [n, c] => Ok(Dims { n: *n, c: *c, hw: 1 }),
        _ => Err(Error::shape("batch_norm", format!("input must be [N, C, H, W] or [N, C], got {}", x.shape()))),
    }
}

fn base_params(d: &Dims, eps: f32) -> Params {
    Params {
        n: d.n as u32,
        c: d.c as u32,
        hw: d.hw as u32,
        update_running: 0,
        eps,
        factor: 0.0,
        training: 0,
        accumulate_params: 0,
        accumulate_input: 0,
        activation: 0,
        _pad: [0; 2],
    }
}

fn overrides() -> [crate::gpu::OverrideValue; 1] {
    [ov::WG.set(WG)]
}

pub use crate::ops::elementwise::FusedActivation;

/// The passes over the activations, specialised to the layer's plane size and channels.
fn shape_overrides(d: &Dims) -> [crate::gpu::OverrideValue; 3] {
    reduction_overrides(d, WG)
}

/// A per-channel reduction's overrides: `wg` threads a workgroup (one workgroup a channel).
fn reduction_overrides(d: &Dims, wg: usize) -> [crate::gpu::OverrideValue; 3] {
    [ov::WG.set(wg), ov::HW.set(d.hw), ov::CHANNELS.set(d.c)]
}

struct BatchNormBackward {
    /// (mean, invstd) per channel as used by the forward.
    saved: Tensor,
    training: bool,
    eps: f32,
    /// The fused activation's code (0 none).
    activation: u32,
    passes: BatchNormPassKernel,
}

impl Backward for BatchNormBackward {
    fn name(&self) -> &'static str {
        "batch_norm"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let (x, gamma, beta) = (&inputs[0], &inputs[1], &inputs[2]);
        let d = dims(x)?;
        let gpu = x.gpu();
        let sums = Tensor::uninit(gpu, [d.c, 2])?;
        let dgamma = Tensor::uninit(gpu, [d.c])?;
        let dbeta = Tensor::uninit(gpu, [d.c])?;
        let mut p = base_params(&d, self.eps);
        p.training = self.training as u32;
        p.activation = self.activation;
        let width = self.passes.width(&d, &[g, x]);
        gpu.dispatch(
            if width == Width::Four { &BACKWARD_REDUCE4 } else { &BACKWARD_REDUCE },
            &reduction_overrides(&d, self.passes.reduction_wg(d.n * d.hw)),
            &p,
            &[
                g.binding(),
                x.binding(),
                self.saved.binding(),
                sums.binding(),
                dgamma.binding(),
                dbeta.binding(),
                gamma.binding(),
                beta.binding(),
            ],
            grid(d.c as u32),
        )?;
        grads.accumulate_with(x, |into| {
            let (dx, fresh) = crate::ops::grad_out(gpu, into, x.shape().clone())?;
            let mut p = p;
            p.accumulate_input = into.is_some() as u32;
            let width = self.passes.width(&d, &[g, x, &dx]);
            gpu.dispatch(
                if width == Width::Four { &BACKWARD_INPUT4 } else { &BACKWARD_INPUT },
                &shape_overrides(&d),
                &p,
                &[
                    g.binding(),
                    x.binding(),
                    self.saved.binding(),
                    sums.binding(),
                    gamma.binding(),
                    dx.binding(),
                    beta.binding(),
                ],
                element_grid(&d, width),
            )?;
            Ok(fresh)
        })?;
        grads.accumulate(gamma, dgamma)?;
        grads.accumulate(beta, dbeta)
    }
}

/// A batch norm layer's state as the functions below take it: affine γ, β \[C\], the running
/// statistics \[C\] (training mode updates them in place, when its mode asks) and ε.
#[derive(Clone, Copy, Debug)]
pub struct BatchNormParams<'a> {
    pub gamma: &'a Tensor,
    pub beta: &'a Tensor,
    pub running_mean: &'a Tensor,
    pub running_var: &'a Tensor,
    pub eps: f32,
}

/// `torch.nn.functional.batch_norm` on x [N, C, H, W] (or [N, C]).
pub fn batch_norm(x: &Tensor, p: BatchNormParams<'_>, mode: BatchNormMode) -> Result<Tensor> {
    batch_norm_activation(x, p, mode, None)
}

/// [`batch_norm`] followed by `activation` (ReLU or hard-swish) in the same passes, forward
/// and backward: the normalised values are recomputed from x in the backward, never stored.
pub fn batch_norm_activation(
    x: &Tensor,
    p: BatchNormParams<'_>,
    mode: BatchNormMode,
    activation: Option<Activation>,
) -> Result<Tensor> {
    batch_norm_with(x, p, mode, activation, BatchNormPassKernel::Auto)
}

/// [`batch_norm_activation`] with the choice of kernels for the passes over the activations
/// (tests and benchmarks).
#[doc(hidden)]
pub fn batch_norm_with(
    x: &Tensor,
    p: BatchNormParams<'_>,
    mode: BatchNormMode,
    activation: Option<Activation>,
    passes: BatchNormPassKernel,
) -> Result<Tensor> {
    batch_norm_from(x, p, mode, activation, passes, None)
}

/// [`batch_norm_activation`] in training mode with the batch statistics merged from the
/// partial statistics the convolution that produced x wrote beside it
/// ([`crate::ops::matmul::stats`]) instead of a pass over x.
pub fn batch_norm_activation_from_partials(
    x: &Tensor,
    partials: &ChannelPartials,
    p: BatchNormParams<'_>,
    mode: BatchNormMode,
    activation: Option<Activation>,
) -> Result<Tensor> {
    batch_norm_from(x, p, mode, activation, BatchNormPassKernel::Auto, Some(partials))
}

/// The forward of [`batch_norm_with`], the training statistics from a pass over x or from
/// `partials`.
fn batch_norm_from(
    x: &Tensor,
    p: BatchNormParams<'_>,
    mode: BatchNormMode,
    activation: Option<Activation>,
    passes: BatchNormPassKernel,
    partials: Option<&ChannelPartials>,
) -> Result<Tensor> {
    let BatchNormParams { gamma, beta, running_mean, running_var, eps } = p;
    let activation_code = FusedActivation::of(activation)? as u32;
    let d = dims(x)?;
    for (what, t) in [("weight", gamma), ("bias", beta), ("running_mean", running_mean), ("running_var", running_var)] {
        x.check_same_gpu(t, "batch_norm")?;
        expect_shape("batch_norm", what, t, &[d.c])?;
    }
    let gpu = x.gpu();
    let saved = Tensor::uninit(gpu, [d.c, 2])?;
    let mut p = base_params(&d, eps);
    p.activation = activation_code;
    let training = match mode {
        BatchNormMode::Train { factor, update_running } => {
            if d.n * d.hw < 2 {
                return Err(Error::InvalidArgument(format!(
                    "batch_norm: expected more than 1 value per channel when training, got input of shape {}",
                    x.shape()
                )));
            }
            p.factor = factor;
            p.update_running = update_running as u32;
            p.training = 1;
            let outputs = [saved.binding(), running_mean.binding(), running_var.binding()];
            match partials {
                Some(parts) => {
                    parts.check(x)?;
                    let overrides = [ov::WG.set(passes.reduction_wg(parts.parts)), ov::PARTS.set(parts.parts)];
                    let bindings = [parts.tensor.binding(), outputs[0], outputs[1], outputs[2]];
                    gpu.dispatch(&STATS_MERGE, &overrides, &p, &bindings, grid(d.c as u32))?;
                }
                None => {
                    let stats = if passes.width(&d, &[x]) == Width::Four { &STATS4 } else { &STATS };
                    let bindings = [x.binding(), outputs[0], outputs[1], outputs[2]];
                    let overrides = reduction_overrides(&d, passes.reduction_wg(d.n * d.hw));
                    gpu.dispatch(stats, &overrides, &p, &bindings, grid(d.c as u32))?;
                }
            }
            true
        }
        BatchNormMode::Eval if partials.is_some() => {
            return Err(Error::InvalidArgument("batch_norm: partial statistics serve training mode only".into()));
        }
        BatchNormMode::Eval => {
            gpu.dispatch(
                &EVAL_STATS,
                &overrides(),
                &p,
                &[running_mean.binding(), running_var.binding(), saved.binding()],
                grid(groups_for(d.c, WG)),
            )?;
            false
        }
    };
    let y = Tensor::uninit(gpu, x.shape().clone())?;
    let width = passes.width(&d, &[x, &y]);
    gpu.dispatch(
        if width == Width::Four { &NORMALIZE4 } else { &NORMALIZE },
        &shape_overrides(&d),
        &p,
        &[x.binding(), saved.binding(), gamma.binding(), beta.binding(), y.binding()],
        element_grid(&d, width),
    )?;
    Ok(record(y, &[x, gamma, beta], || {
        Box::new(BatchNormBackward { saved, training, eps, activation: activation_code, passes })
    }))
}

/// f64 references.
pub mod reference {
    /// Per-channel (mean, biased var) of x [N, C, HW].
    pub fn stats(x: &[f64], n: usize, c: usize, hw: usize) -> Vec<(f64, f64)> {
        (0..c)
            .map(|ch| {
                let vals: Vec<f64> =
                    (0..n).flat_map(|i| x[(i * c + ch) * hw..(i * c + ch + 1) * hw].iter().copied()).collect();
                let m = vals.iter().sum::<f64>() / vals.len() as f64;
                let v = vals.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / vals.len() as f64;
                (m, v)
            })
            .collect()
    }

    /// y = (x − mean)/sqrt(var + eps)·γ + β with the given per-channel (mean, var).
    pub fn normalize(
        x: &[f64],
        stats: &[(f64, f64)],
        gamma: &[f64],
        beta: &[f64],
        c: usize,
        hw: usize,
        eps: f64,
    ) -> Vec<f64> {
        x.iter()
            .enumerate()
            .map(|(e, v)| {
                let ch = (e / hw) % c;
                (v - stats[ch].0) / (stats[ch].1 + eps).sqrt() * gamma[ch] + beta[ch]
            })
            .collect()
    }

    /// Training-mode gradients (dx, dγ, dβ) of Σ dy ∘ batch_norm(x).
    pub fn backward_train(
        x: &[f64],
        dy: &[f64],
        gamma: &[f64],
        n: usize,
        c: usize,
        hw: usize,
        eps: f64,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let st = stats(x, n, c, hw);
        let m = (n * hw) as f64;
        let mut dgamma = vec![0.0; c];
        let mut dbeta = vec![0.0; c];
        for (e, (&xv, &g)) in x.iter().zip(dy).enumerate() {
            let ch = (e / hw) % c;
            let xhat = (xv - st[ch].0) / (st[ch].1 + eps).sqrt();
            dbeta[ch] += g;
            dgamma[ch] += g * xhat;
        }
        let dx = x
            .iter()
            .zip(dy)
            .enumerate()
            .map(|(e, (&xv, &g))| {
                let ch = (e / hw) % c;
                let invstd = 1.0 / (st[ch].1 + eps).sqrt();
                let xhat = (xv - st[ch].0) * invstd;
                gamma[ch] * invstd * (g - dbeta[ch] / m - xhat * dgamma[ch] / m)
            })
            .collect();
        (dx, dgamma, dbeta)
    }
}
