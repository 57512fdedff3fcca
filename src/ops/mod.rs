//! Ops: one module per kernel family. Each checks shapes, launches its WGSL kernels,
//! records the autograd node whose backward sits beside the forward, and carries a
//! `reference` CPU implementation in f64 for tests and benchmarks.

pub mod adam;
pub mod batchnorm;
pub mod conv;
pub mod elementwise;
pub mod frame;
pub mod instance_norm;
pub mod layout;
pub mod loss;
pub mod matmul;
pub mod norm;
pub mod output;
pub mod peak;
pub mod pool;
pub mod reduce;
pub mod registry;
pub mod resample;
pub mod squeeze_excite;

use crate::gpu::Access;

pub(crate) const R: Access = Access::Read;
pub(crate) const RW: Access = Access::ReadWrite;
/// A buffer the dispatch mirrors into a read-only storage texture (`gpu::texels`).
pub(crate) const T: Access = Access::Texels;

pub(crate) use output::grad_out;

/// The simple and alternative kernels that benchmarks and tests set beside the default
/// choice of each op; not part of the engine's API.
#[doc(hidden)]
pub mod variants {
    pub use super::conv::dense::{
        backward_weight_with as dense_backward_weight_with, DenseForwardKernel,
        DenseWeightGradKernel as DenseWeightGradient,
    };
    pub use super::conv::depthwise::DepthwiseForwardKernel;
    pub use super::conv::{
        dense_forward_with, pointwise_backward_input_with, pointwise_backward_weight_with, pointwise_forward_with,
        DenseConvKernel, PointwiseWeightGradKernel, SmallPlanesKernel,
    };
    pub use super::elementwise::activation_with;
    pub use super::matmul::GemmKernel;
    pub use super::pool::{global_pool_backward_with, PoolBackwardKernel};
    pub use super::squeeze_excite::{scale_gradient_with, ScaleGradKernel};
}

/// Refuses an op without a backward (the style network's: inference only) when autograd
/// would record it, so a missing gradient is an error rather than a silent zero.
pub(crate) fn inference_only(op: &'static str, inputs: &[&crate::tensor::Tensor]) -> crate::error::Result<()> {
    if crate::autograd::grad_enabled() && inputs.iter().any(|t| t.requires_grad()) {
        return Err(crate::error::Error::InvalidArgument(format!(
            "{op} has no backward (inference only): run it under autograd::no_grad() or on tensors that do not require gradients"
        )));
    }
    Ok(())
}

/// Workgroups needed for `n` items at `per_group` items each.
pub(crate) fn groups_for(n: usize, per_group: usize) -> u32 {
    n.div_ceil(per_group).max(1) as u32
}
