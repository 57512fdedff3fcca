//! The peak-memory estimate that guards runs against the buffer pool's measured high-water
//! mark, and the refusal of a run that will not fit.

use relmobnet::data::dataset::Batch;
use relmobnet::memory::{check_training_fits, training_step_bytes};
use relmobnet::nn::RelMobNet;
use relmobnet::train::Trainer;
use relmobnet::Gpu;

#[test]
fn the_peak_memory_estimate_is_within_35_percent_of_the_measured_high_water_mark() {
    // A device of its own, so other tests' buffers do not count.
    let gpu = Gpu::new().unwrap_or_else(|e| panic!("cannot open a GPU adapter: {e}\n{}", relmobnet::gpu::INSTALL_HINT));
    let (b, h, w) = (4, 96, 170);
    let mut trainer = Trainer::new(RelMobNet::new(&gpu, 1).unwrap(), 1e-3).unwrap();
    let param_floats: usize = trainer.parameters().iter().map(|(_, t)| t.numel()).sum();
    let batch = [Batch {
        images: relmobnet::rng::Rng::new(5).uniform_vec(2 * b * 3 * h * w, -1.0, 1.0),
        t: vec![0.3f32; 3 * b],
        q: vec![0.5f32; 4 * b],
        dims: [2 * b, 3, h, w],
    }];
    for _ in 0..2 {
        trainer.step(&gpu, &batch).unwrap();
    }
    let measured = gpu.pool_stats().high_water_bytes as f64;
    let estimate = training_step_bytes(h, w, b, param_floats) as f64;
    // The estimate models the allocator (saved tensors, transient gradients, size classes)
    // rather than counting buffers: 35 % still refuses a run that is far too big and catches
    // a change that doubles the memory a step needs.
    let ratio = estimate / measured;
    eprintln!("peak memory at {w}×{h} micro-batch {b}: measured {measured:.3e} B, estimated {estimate:.3e} B");
    assert!((0.65..=1.35).contains(&ratio), "estimate {estimate:.3e} vs measured {measured:.3e} (ratio {ratio:.2})");
}

#[test]
fn a_run_that_will_not_fit_is_refused_before_its_directory_appears() {
    let scene = crate::train::tiny_scene();
    let run = std::env::temp_dir().join(format!("relmobnet-memory-refusal-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_relmobnet"))
        .args(["train", "--data"])
        .arg(scene)
        .args(["--height", "32", "--batch", "4", "--stage1-epochs", "1", "--stage2-epochs", "1", "--runs"])
        .arg(&run)
        .args(["--name", "big", "--schedules", "two-stage", "--head-fit", "none"])
        .env("RELMOBNET_MEMORY_LIMIT", "64M")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a 64 MiB cap must refuse the run: {err}");
    assert!(err.contains("GiB") && err.contains("RELMOBNET_MEMORY_LIMIT"), "{err}");
    assert!(!run.join("big-two-stage").exists(), "a refused run leaves no directory");
    assert!(check_training_fits(Some(u64::MAX), 270, 480, 64, 5_500_000).is_ok());
}

/// The command line's tuning variables reach the device's options (`GpuOptions::from_env`),
/// and a value that is neither 0 nor 1, or not a size, is refused with the variable's name.
#[test]
fn the_tuning_variables_are_the_command_lines_and_bad_values_are_named() {
    let bench = |var: &str, value: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_relmobnet"))
            .args(["bench", "--height", "32", "--width", "48", "--batch", "1", "--steps", "1"])
            .env(var, value)
            .output()
            .unwrap()
    };
    for (var, value) in [("RELMOBNET_TEXELS", "yes"), ("RELMOBNET_MEMORY_LIMIT", "lots")] {
        let out = bench(var, value);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(&format!("{var}={value:?}")), "{var}: {err}");
    }
    let opts = relmobnet::GpuOptions::default();
    assert_eq!((opts.texels, opts.memory_limit), (None, None), "an embedding application's defaults read nothing");
}
