//! The FMA-peak kernel used by the benchmarks as the adapter's arithmetic ceiling.

use crate::error::Result;
use crate::gpu::{grid, KernelSpec};
use crate::ops::{groups_for, kernel, RW};
use crate::tensor::Tensor;

pub const SHADER: &str = include_str!("../../shaders/fma_peak.wgsl");

/// Mirrors `Params` in fma_peak.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub threads: u32,
    pub iterations: u32,
    pub _pad: [u32; 2],
}

pub const PEAK: KernelSpec = kernel("fma_peak", SHADER, "peak", &[RW]);

/// FLOPs one `fma_peak` launch performs.
pub fn flops(threads: usize, iterations: usize) -> f64 {
    threads as f64 * iterations as f64 * 64.0
}

/// Records one launch of `threads` threads × `iterations` rounds into `out` (≥ threads elements).
pub fn fma_peak(out: &Tensor, threads: usize, iterations: usize) -> Result<()> {
    let params = Params { threads: threads as u32, iterations: iterations as u32, _pad: [0; 2] };
    out.gpu().dispatch(&PEAK, &[], &params, &[out.binding()], grid(groups_for(threads, 64)))
}
