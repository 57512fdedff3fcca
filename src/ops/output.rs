//! Where a backward kernel writes: into an existing gradient (accumulating, the second
//! siamese branch adds in place) or into a fresh tensor that becomes the gradient.

use crate::error::Result;
use crate::gpu::Gpu;
use crate::tensor::{Shape, Tensor};

/// How a fresh output starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fresh {
    /// Every element is written by the kernel.
    Uninit,
    /// The kernel writes only part of it (the rest must read as zero).
    Zeroed,
}

/// Runs `write(out, accumulate)` on `into` with `accumulate = true`, or on a fresh tensor of
/// `shape` with `accumulate = false` and returns that tensor (`None` when it accumulated).
pub fn write_or_accumulate(
    into: Option<&Tensor>,
    gpu: &Gpu,
    shape: impl Into<Shape>,
    fresh: Fresh,
    write: impl FnOnce(&Tensor, bool) -> Result<()>,
) -> Result<Option<Tensor>> {
    match into {
        Some(d) => write(d, true).map(|_| None),
        None => {
            let d = match fresh {
                Fresh::Uninit => Tensor::uninit(gpu, shape)?,
                Fresh::Zeroed => Tensor::zeros(gpu, shape)?,
            };
            write(&d, false)?;
            Ok(Some(d))
        }
    }
}

/// Adds an already computed gradient into `into`, or hands it back as the new gradient.
pub fn add_or_return(into: Option<&Tensor>, computed: Tensor) -> Result<Option<Tensor>> {
    match into {
        Some(acc) => crate::tensor::add_assign(acc, &computed).map(|_| None),
        None => Ok(Some(computed)),
    }
}

/// The output of a backward kernel: `into` when accumulating into an existing gradient
/// (returned first, to bind), else a fresh tensor (returned first to bind, and second to
/// hand back as the new gradient).
pub fn grad_out(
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
