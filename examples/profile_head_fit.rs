//! Times one step of the head fit (train::head_fit): both heads on a batch of the recipe's
//! size (256) of cached 1 920-feature pairs, the pose loss, backward and Adam on the heads
//! alone, in both layouts of `train::head_fitter` (the model's rows through the NT-dot kernel,
//! and the fits' K-major one), and prints where the K-major step goes per kernel:
//! `cargo run --release --example profile_head_fit [BATCH]`.

use relmobnet::nn::{RelMobNet, FEATURES};
use relmobnet::train::head_fit::{FitHeads, PairFeatures};
use relmobnet::train::head_fitter::{FitLayout, HeadFitter};
use relmobnet::Gpu;

fn main() {
    let gpu = Gpu::new().unwrap();
    let model = RelMobNet::new(&gpu, 1).unwrap();
    let recipe = relmobnet::train::config::Departures::default().head_fit_config.batch;
    let n = match std::env::args().nth(1) {
        Some(arg) => arg.parse().unwrap_or_else(|_| panic!("BATCH must be a number of pairs, got {arg:?}")),
        None => recipe,
    };
    let mut rng = relmobnet::rng::Rng::new(1);
    let batch: PairFeatures = (
        rng.uniform_vec(n * 2 * FEATURES, 0.0, 1.0),
        rng.uniform_vec(n * 3, -1.0, 1.0),
        rng.uniform_vec(n * 4, -1.0, 1.0),
    );
    for layout in [FitLayout::Rows, FitLayout::KMajor] {
        let mut fitter = HeadFitter::new(&model, FitHeads::Both, 1e-3, layout).unwrap();
        let mut step = || {
            fitter.step(&gpu, &model, &batch).unwrap();
            gpu.submit().unwrap();
        };
        for _ in 0..20 {
            step();
        }
        gpu.synchronize().unwrap();
        let s = std::time::Instant::now();
        for _ in 0..100 {
            step();
        }
        gpu.synchronize().unwrap();
        println!(
            "head-fit step at {n} pairs, {layout:?}: {:.2} ms (100 steps, submitted back to back)",
            s.elapsed().as_secs_f64() * 10.0
        );
        if layout == FitLayout::KMajor {
            gpu.profile_kernels(true).unwrap();
            for _ in 0..20 {
                step();
            }
            for (k, secs, count) in gpu.profile_kernels(false).unwrap() {
                println!("{k:60} {:8.2} ms a step ({count} dispatches)", secs * 1e3 / 20.0);
            }
        }
    }
}
