//! The FMA-peak kernel used by the benchmarks as the adapter's arithmetic ceiling.

use crate::error::Result;
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::{groups_for, RW};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily =
    crate::shader_family!("fma_peak", include_str!("../../shaders/fma_peak.wgsl"), Params, []);

crate::kernel_params! {
    /// Mirrors `Params` in fma_peak.wgsl.
    pub struct Params {
        pub threads: u32,
        pub iterations: u32,
        pub _pad: [u32; 2],
    }
}

pub const PEAK: KernelSpec = KernelSpec::new(&FAMILY, "peak", &[RW]);

/// FLOPs one `fma_peak` launch performs.
pub fn flops(threads: usize, iterations: usize) -> f64 {
    threads as f64 * iterations as f64 * 64.0
}

/// Records one launch of `threads` threads × `iterations` rounds into `out` (≥ threads elements).
pub fn fma_peak(out: &Tensor, threads: usize, iterations: usize) -> Result<()> {
    let params = Params { threads: threads as u32, iterations: iterations as u32, _pad: [0; 2] };
    out.gpu().dispatch(&PEAK, &[], &params, &[out.binding()], grid(groups_for(threads, 64)))
}
