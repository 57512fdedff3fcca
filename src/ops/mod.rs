//! Ops: one module per kernel family. Each checks shapes, launches its WGSL kernels,
//! records the autograd node whose backward sits beside the forward, and carries a
//! `reference` CPU implementation in f64 for tests and benchmarks.

pub mod batchnorm;
pub mod conv;
pub mod conv_dense;
pub mod conv_depthwise;
pub mod elementwise;
pub mod frame;
pub mod layout;
pub mod loss;
pub mod matmul;
pub mod norm;
pub mod peak;
pub mod pool;
pub mod reduce;
pub mod squeeze_excite;

use crate::gpu::{Access, KernelSpec};

pub(crate) const R: Access = Access::Read;
pub(crate) const RW: Access = Access::ReadWrite;

/// The output of a backward kernel: `into` when accumulating into an existing gradient
/// (returned first, to bind), else a fresh tensor (returned first to bind, and second to
/// hand back as the new gradient).
pub(crate) fn grad_out(
    gpu: &crate::gpu::Gpu,
    into: Option<&crate::tensor::Tensor>,
    shape: impl Into<crate::tensor::Shape>,
) -> crate::error::Result<(crate::tensor::Tensor, Option<crate::tensor::Tensor>)> {
    Ok(match into {
        Some(t) => (t.clone(), None),
        None => {
            let t = crate::tensor::Tensor::uninit(gpu, shape)?;
            (t.clone(), Some(t))
        }
    })
}

/// Workgroups needed for `n` items at `per_group` items each.
pub(crate) fn groups_for(n: usize, per_group: usize) -> u32 {
    n.div_ceil(per_group).max(1) as u32
}

pub(crate) const fn kernel(
    family: &'static str,
    source: &'static str,
    entry: &'static str,
    storage: &'static [Access],
) -> KernelSpec {
    KernelSpec { family, source, entry, storage }
}

/// All shader families and their sources (the naga validation test walks this list and
/// checks that it covers every file in `shaders/`).
pub const SHADERS: &[(&str, &str)] = &[
    ("elementwise", elementwise::SHADER),
    ("matmul", matmul::SHADER),
    ("reduce", reduce::SHADER),
    ("norm", norm::SHADER),
    ("layout", layout::SHADER),
    ("loss", loss::SHADER),
    ("adam", crate::optim::SHADER),
    ("fma_peak", peak::SHADER),
    ("conv_dense", conv_dense::SHADER),
    ("conv_depthwise", conv_depthwise::SHADER),
    ("batchnorm", batchnorm::SHADER),
    ("pool", pool::SHADER),
    ("squeeze_excite", squeeze_excite::SHADER),
    ("frame_input", frame::SHADER),
];
