//! `relmobnet bench`: a training step (both branches, loss, backward, Adam) and a batched
//! inference (its batch norms folded once, as for fixed weights; and folding per batch, named
//! apart) timed after warm-up with the device synchronised, with the model's FLOP count,
//! submits, passes and dispatches per step, allocations after warm-up and the pool's
//! high-water mark.

use std::time::Instant;

use clap::Args;

use crate::data::dataset::Batch;
use crate::error::Result;
use crate::nn::{backbone_shapes, Mode, RelMobNet};
use crate::tensor::Tensor;
use crate::train::Trainer;

#[derive(Args, Clone, Debug)]
pub struct BenchArgs {
    #[arg(long, default_value_t = 270)]
    pub height: usize,
    #[arg(long, default_value_t = 480)]
    pub width: usize,
    /// Pairs per step.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Timed steps (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Also run one training step and one inference with every dispatch synchronised on its
    /// own, and print the time per kernel (slowest first) and per kernel family.
    #[arg(long)]
    pub profile: bool,
    /// With --profile, one row per kernel and workgroup grid (one per layer shape).
    #[arg(long, requires = "profile")]
    pub profile_grids: bool,
    #[arg(long)]
    pub adapter: Option<String>,
    /// Time the training step with features.0..K frozen, as the default recipe trains
    /// (`--freeze-blocks` of `train`); train_gflops still counts the whole model's arithmetic.
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub freeze_blocks: usize,
}

/// Multiply-accumulates of one MobileNetV3-Large features forward on one image (convolutions
/// only: they are > 99 % of the arithmetic).
pub fn backbone_macs(height: usize, width: usize) -> f64 {
    let shapes = backbone_shapes(height, width);
    let (h, w) = shapes.stem;
    let mut macs = (h * w * 16 * 3 * 9) as f64;
    for s in &shapes.blocks {
        let b = &s.config;
        if b.expanded != b.input {
            macs += (s.h * s.w * b.input * b.expanded) as f64;
        }
        macs += (s.oh * s.ow * b.expanded * b.kernel * b.kernel) as f64;
        if b.squeeze_excite {
            let sq = crate::nn::make_divisible(b.expanded as f64 / 4.0, 8);
            macs += (2 * b.expanded * sq) as f64;
        }
        macs += (s.oh * s.ow * b.expanded * b.output) as f64;
    }
    let (h, w) = shapes.last;
    macs + (h * w * 160 * 960) as f64
}

/// Runs the benchmark and prints the figures.
pub fn run(args: &BenchArgs) -> Result<()> {
    let gpu = super::open_gpu(&args.adapter)?;
    let mut trainer = Trainer::new(RelMobNet::new(&gpu, 1)?, 1e-3)?;
    if args.freeze_blocks > crate::nn::FIXABLE {
        return Err(crate::error::Error::InvalidArgument(format!(
            "--freeze-blocks {} is more than the stem and the {} blocks",
            args.freeze_blocks,
            crate::nn::FIXABLE - 1
        )));
    }
    trainer.model.features.fixed_prefix = args.freeze_blocks;
    let (b, h, w) = (args.batch, args.height, args.width);
    let batch = [Batch {
        images: crate::rng::Rng::new(3).uniform_vec(2 * b * 3 * h * w, -1.0, 1.0),
        t: vec![0.1f32; 3 * b],
        q: vec![0.5f32; 4 * b],
        dims: [2 * b, 3, h, w],
    }];
    let step = |trainer: &mut Trainer| -> Result<()> { trainer.step(&gpu, &batch).map(|_| ()) };
    step(&mut trainer)?;
    let (pool0, rec0) = (gpu.pool_stats(), gpu.recorder_stats());
    let start = Instant::now();
    for _ in 0..args.steps {
        step(&mut trainer)?;
    }
    gpu.synchronize()?;
    let train_s = start.elapsed().as_secs_f64() / args.steps as f64;
    let (pool1, rec1) = (gpu.pool_stats(), gpu.recorder_stats());
    let n = args.steps as u64;
    let infer = |trainer: &Trainer| -> Result<()> {
        let _g = crate::autograd::no_grad();
        let x = Tensor::from_slice(&gpu, &batch[0].images, batch[0].dims)?;
        let out = trainer.model.forward_stacked(&x, Mode::Eval)?;
        out.translation.to_vec()?;
        Ok(())
    };
    // Inference with the weights fixed, as the evaluation passes and a deployed model run it:
    // each batch norm folded into its convolution once (`nn::keep_folds`); and, named apart,
    // folding again for every batch (what a caller outside such a scope pays).
    let time_inference = |keep_folds: bool| -> Result<f64> {
        let _folds = keep_folds.then(crate::nn::keep_folds);
        infer(&trainer)?;
        let start = Instant::now();
        for _ in 0..args.steps {
            infer(&trainer)?;
        }
        Ok(start.elapsed().as_secs_f64() / args.steps as f64)
    };
    let infer_s = time_inference(true)?;
    let refold_s = time_inference(false)?;
    // Training ≈ 3× the forward arithmetic (forward, input and weight gradients).
    let fwd_flops = 2.0 * backbone_macs(h, w) * (2 * b) as f64;
    let figures = [
        ("train_pairs_per_s", b as f64 / train_s),
        ("train_step_s", train_s),
        ("train_gflops", 3.0 * fwd_flops / train_s / 1e9),
        ("inference_pairs_per_s", b as f64 / infer_s),
        ("inference_gflops", fwd_flops / infer_s / 1e9),
        ("inference_refolding_pairs_per_s", b as f64 / refold_s),
        ("submits_per_step", (rec1.submits - rec0.submits) as f64 / n as f64),
        ("passes_per_step", (rec1.compute_passes - rec0.compute_passes) as f64 / n as f64),
        ("dispatches_per_step", (rec1.dispatches - rec0.dispatches) as f64 / n as f64),
        ("bind_groups_per_step", (rec1.bind_groups_created - rec0.bind_groups_created) as f64 / n as f64),
        ("buffers_allocated_after_warmup", (pool1.total_allocations() - pool0.total_allocations()) as f64),
        ("pool_high_water_mib", pool1.high_water_bytes as f64 / (1 << 20) as f64),
        // The process's peak resident memory (Linux): on a CPU adapter it includes the
        // device memory, so it compares with PyTorch's peak RSS.
        ("process_peak_rss_mib", peak_rss_mib().unwrap_or(f64::NAN)),
    ];
    let profiles = if args.profile {
        if args.profile_grids {
            gpu.set_profile_keys(crate::gpu::ProfileKeys::KernelAndGrid);
        }
        gpu.profile_kernels(true)?;
        step(&mut trainer)?;
        let train = gpu.profile_kernels(true)?;
        let _folds = crate::nn::keep_folds();
        infer(&trainer)?; // folds, outside the profile
        gpu.profile_kernels(true)?;
        infer(&trainer)?;
        let inference = gpu.profile_kernels(false)?;
        vec![("training step", train), ("inference", inference)]
    } else {
        Vec::new()
    };
    if args.json {
        let body: Vec<String> = figures.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
        let profile: Vec<String> = profiles
            .iter()
            .map(|(what, p)| {
                let rows: Vec<String> =
                    p.iter().map(|(k, t, n)| format!("{{\"kernel\":{k:?},\"s\":{t},\"dispatches\":{n}}}")).collect();
                format!("{what:?}:[{}]", rows.join(","))
            })
            .collect();
        println!(
            "{{\"adapter\":{:?},\"height\":{h},\"width\":{w},\"batch\":{b},{},\"profile\":{{{}}}}}",
            gpu.describe(),
            body.join(","),
            profile.join(",")
        );
    } else {
        println!("RelMobNet {h}×{w}, batch {b} pairs ({} images) on {}", 2 * b, gpu.describe());
        for (k, v) in figures {
            println!("  {k:<32} {v:.3}");
        }
        for (what, p) in &profiles {
            print_profile(what, p);
        }
    }
    Ok(())
}

/// VmHWM of /proc/self/status in MiB, where the OS reports it.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kib: f64 = status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Prints a kernel profile: per family, then the slowest kernels.
fn print_profile(what: &str, profile: &[(String, f64, usize)]) {
    let total: f64 = profile.iter().map(|p| p.1).sum();
    let mut families: Vec<(String, f64, usize)> = Vec::new();
    for (k, t, n) in profile {
        let family = k.split("::").next().unwrap_or(k).to_string();
        match families.iter_mut().find(|f| f.0 == family) {
            Some(f) => {
                f.1 += t;
                f.2 += n
            }
            None => families.push((family, *t, *n)),
        }
    }
    families.sort_by(|a, b| b.1.total_cmp(&a.1));
    println!("\n{what}, each dispatch synchronised on its own: {:.3} s in all", total);
    println!("  {:<44} {:>9} {:>7} {:>10}", "family", "s", "share", "dispatches");
    for (f, t, n) in &families {
        println!("  {f:<44} {t:>9.4} {:>6.1}% {n:>10}", 100.0 * t / total);
    }
    println!("  {:<44} {:>9} {:>7} {:>10}", "kernel (slowest 15)", "s", "share", "dispatches");
    for (k, t, n) in profile.iter().take(15) {
        println!("  {k:<44} {t:>9.4} {:>6.1}% {n:>10}", 100.0 * t / total);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn mac_count_matches_the_published_figure() {
        // MobileNetV3-Large is published at 219 M multiply-adds at 224×224 (with its 1.2 M
        // classifier, which RelMobNet does not have).
        let m = super::backbone_macs(224, 224) / 1e6;
        assert!((205.0..225.0).contains(&m), "{m} M MACs");
    }
}
