//! Peak-memory estimate of a training step, checked before a run starts. On a software
//! adapter (lavapipe) GPU memory is host memory, and running out kills the process instead of
//! returning an error, so a run that will not fit is refused up front with the micro-batch
//! that would fit.

use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::backbone_shapes;

pub use crate::gpu::{parse_bytes, MEMORY_LIMIT_ENV};

/// Floats of the tensors one image's forward pass keeps for the backward pass: every
/// convolution output, every batch-norm output (fused with its activation where one
/// follows), the squeeze-excite gates and scaled maps, and the residual sums.
pub fn saved_floats_per_image(height: usize, width: usize) -> f64 {
    let shapes = backbone_shapes(height, width);
    let (h, w) = shapes.stem;
    // Input, then the stem's convolution and batch-norm + hard-swish outputs.
    let mut floats = (3 * height * width) as f64 + 2.0 * (h * w * 16) as f64;
    for s in &shapes.blocks {
        let b = &s.config;
        if b.expanded != b.input {
            floats += 2.0 * (s.h * s.w * b.expanded) as f64;
        }
        floats += 2.0 * (s.oh * s.ow * b.expanded) as f64;
        if b.squeeze_excite {
            floats += (s.oh * s.ow * b.expanded) as f64 + 4.0 * b.expanded as f64;
        }
        floats += 2.0 * (s.oh * s.ow * b.output) as f64;
        if b.stride == 1 && b.input == b.output {
            floats += (s.oh * s.ow * b.output) as f64;
        }
    }
    let (h, w) = shapes.last;
    floats + 2.0 * (h * w * 960) as f64 + 2.0 * 960.0
}

/// Estimated peak bytes of a training step on `2 × micro_batch` images of `height × width`
/// with `param_floats` trainable and buffer floats: the saved activations, the backward
/// pass's transient gradients (about half as much again), the size classes of the buffer
/// pool (up to 12.5 % rounding) and per parameter its value, gradient and Adam's two moments.
/// Calibrated against the pool's measured high-water mark (a test keeps the two within 35 %).
pub fn training_step_bytes(height: usize, width: usize, micro_batch: usize, param_floats: usize) -> u64 {
    let activations = saved_floats_per_image(height, width) * (2 * micro_batch) as f64 * 4.0;
    (activations * 1.5 * 1.06 + param_floats as f64 * 4.0 * 4.0) as u64
}

/// The host's available memory (`MemAvailable` in /proc/meminfo), where the OS reports it.
pub fn host_available_bytes() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The memory a run on `gpu` may use: the device's `GpuOptions::memory_limit`, else on a CPU
/// adapter the host's available memory; `None` where it is unknown (a discrete GPU reports
/// running out of memory as an error, so no guess is made).
pub fn memory_budget(gpu: &Gpu) -> Result<Option<u64>> {
    if let Some(limit) = gpu.memory_limit() {
        return Ok(Some(limit));
    }
    let cpu = gpu.adapter_info().map(|i| i.device_type == wgpu::DeviceType::Cpu).unwrap_or(false);
    Ok(if cpu { host_available_bytes() } else { None })
}

/// Refuses a training step that will not fit `budget`, naming the estimate, the budget and
/// the largest micro-batch that fits.
pub fn check_training_fits(
    budget: Option<u64>,
    height: usize,
    width: usize,
    micro_batch: usize,
    param_floats: usize,
) -> Result<()> {
    let Some(budget) = budget else { return Ok(()) };
    let need = training_step_bytes(height, width, micro_batch, param_floats);
    if need <= budget {
        return Ok(());
    }
    let fits = (1..micro_batch).rev().find(|&m| training_step_bytes(height, width, m, param_floats) <= budget);
    let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
    let advice = match fits {
        Some(m) => format!("use --micro-batch {m} (or a smaller --height)"),
        None => "even a micro-batch of 1 does not fit: use a smaller --height".to_string(),
    };
    Err(Error::InvalidArgument(format!(
        "a training step on {width}×{height} images with micro-batch {micro_batch} needs about {:.2} GiB, \
         but {:.2} GiB are available (on a CPU adapter GPU memory is host memory and running out kills the \
         process; {MEMORY_LIMIT_ENV} sets the cap): {advice}",
        gib(need),
        gib(budget)
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_sizes_parse_with_binary_units() {
        assert_eq!(parse_bytes("123"), Some(123));
        assert_eq!(parse_bytes("2K"), Some(2048));
        assert_eq!(parse_bytes("3 GiB"), Some(3 << 30));
        assert_eq!(parse_bytes("1.5G"), None);
        assert_eq!(parse_bytes("x"), None);
    }

    #[test]
    fn the_estimate_grows_with_the_batch_and_the_refusal_names_a_micro_batch_that_fits() {
        let fixed = training_step_bytes(96, 170, 0, 5_000_000);
        let one = training_step_bytes(96, 170, 1, 5_000_000);
        let eight = training_step_bytes(96, 170, 8, 5_000_000);
        // The parameters' share is fixed; the activations' grows linearly with the batch.
        assert!(fixed == 5_000_000 * 16 && one > fixed, "{fixed} {one}");
        assert!(((eight - fixed) as f64 / (one - fixed) as f64 - 8.0).abs() < 1e-6, "{one} {eight}");
        assert!(check_training_fits(Some(eight), 96, 170, 8, 5_000_000).is_ok());
        let e = check_training_fits(Some(eight / 2), 96, 170, 8, 5_000_000).unwrap_err().to_string();
        assert!(e.contains("--micro-batch 3") || e.contains("--micro-batch 4"), "{e}");
        assert!(check_training_fits(None, 96, 170, 10_000, 5_000_000).is_ok());
    }
}
