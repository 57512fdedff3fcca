//! Times one step of the head fit (train::head_fit): both heads on a batch of the recipe's
//! size (256) of cached 1 920-feature pairs, the pose loss, backward and Adam on the heads alone, and prints
//! where it goes per kernel: `cargo run --release --example profile_head_fit [BATCH]`.

use relmobnet::nn::{Module, RelMobNet, FEATURES};
use relmobnet::optim::{Adam, AdamConfig};
use relmobnet::{Gpu, Tensor};

fn main() {
    let gpu = Gpu::new().unwrap();
    let mut model = RelMobNet::new(&gpu, 1).unwrap();
    let recipe = relmobnet::train::config::Departures::default().head_fit_config.batch;
    let n = match std::env::args().nth(1) {
        Some(arg) => arg.parse().unwrap_or_else(|_| panic!("BATCH must be a number of pairs, got {arg:?}")),
        None => recipe,
    };
    let mut rng = relmobnet::rng::Rng::new(1);
    let x = rng.uniform_vec(n * 2 * FEATURES, 0.0, 1.0);
    let (t, q) = (rng.uniform_vec(n * 3, -1.0, 1.0), rng.uniform_vec(n * 4, -1.0, 1.0));
    let params: Vec<Tensor> =
        model.parameters().into_iter().filter(|(k, _)| !k.starts_with("features.")).map(|(_, t)| t).collect();
    let refs: Vec<&Tensor> = params.iter().collect();
    let mut adam = Adam::new(AdamConfig::default()).unwrap();
    let step = |adam: &mut Adam| {
        let xs = Tensor::from_slice(&gpu, &x, [n, 2 * FEATURES]).unwrap();
        let (tt, tq) = (Tensor::from_slice(&gpu, &t, [n, 3]).unwrap(), Tensor::from_slice(&gpu, &q, [n, 4]).unwrap());
        let (th, qh) = model.heads_forward(&xs).unwrap();
        let loss = relmobnet::ops::loss::pose_loss(&th, &qh, &tt, &tq).unwrap();
        let grads = loss.backward().unwrap();
        adam.step(&refs, &grads).unwrap();
        gpu.submit().unwrap();
    };
    for _ in 0..20 {
        step(&mut adam);
    }
    gpu.synchronize().unwrap();
    let s = std::time::Instant::now();
    for _ in 0..100 {
        step(&mut adam);
    }
    gpu.synchronize().unwrap();
    println!(
        "head-fit step at {n} pairs: {:.2} ms (100 steps, submitted back to back)",
        s.elapsed().as_secs_f64() * 10.0
    );
    gpu.profile_kernels(true).unwrap();
    for _ in 0..20 {
        step(&mut adam);
    }
    for (k, secs, count) in gpu.profile_kernels(false).unwrap() {
        println!("{k:60} {:8.2} ms a step ({count} dispatches)", secs * 1e3 / 20.0);
    }
}
