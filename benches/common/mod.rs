//! What every benchmark binary shares: one GPU, seeded random tensors, timing between two
//! device synchronisations.

#![allow(dead_code)]

use std::sync::OnceLock;
use std::time::{Duration, Instant};

use relmobnet::rng::Rng;
use relmobnet::{Gpu, Tensor};

pub fn gpu() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(|| {
        let gpu = Gpu::new().unwrap_or_else(|e| panic!("{e}"));
        eprintln!("benchmarks run on: {}", gpu.describe());
        gpu
    })
}

pub fn random(n: usize, seed: u64) -> Tensor {
    Tensor::from_slice(gpu(), &Rng::new(seed).uniform_vec(n, -1.0, 1.0), [n]).unwrap()
}

/// Runs `launch` `iters` times between two device synchronisations.
pub fn timed(iters: u64, mut launch: impl FnMut()) -> Duration {
    gpu().synchronize().unwrap();
    let start = Instant::now();
    for _ in 0..iters {
        launch();
    }
    gpu().synchronize().unwrap();
    start.elapsed()
}

/// Best of `reps` timings of one launch, in seconds.
pub fn best_seconds(reps: usize, mut launch: impl FnMut()) -> f64 {
    launch();
    (0..reps).map(|_| timed(1, &mut launch).as_secs_f64()).fold(f64::INFINITY, f64::min)
}

/// Runs `f` with the benchmark GPU's texel mirrors on or off (restored afterwards), so a
/// group can time a kernel's storage-buffer and texel variants side by side.
pub fn with_texels<R>(on: bool, f: impl FnOnce() -> R) -> R {
    let before = gpu().texels();
    gpu().set_texels(on).unwrap();
    let out = f();
    gpu().set_texels(before).unwrap();
    out
}
