//! Times one RelMobNet training step at 170×96, batch 8 (16 images) — the trainer's own
//! step (`train::Trainer::step`) — beside an inference forward, and prints the backward time
//! per op family: `cargo run --release --example profile_step`.

use relmobnet::data::dataset::Batch;
use relmobnet::nn::{Mode, RelMobNet};
use relmobnet::train::Trainer;
use relmobnet::{Gpu, Tensor};

fn main() {
    let gpu = Gpu::new().unwrap();
    let mut trainer = Trainer::new(RelMobNet::new(&gpu, 1).unwrap(), 1e-3).unwrap();
    let (b, h, w) = (8, 96, 170);
    let batch = [Batch {
        images: relmobnet::rng::Rng::new(1).uniform_vec(2 * b * 3 * h * w, -1.0, 1.0),
        t: vec![0.1; b * 3],
        q: vec![0.5; b * 4],
        dims: [2 * b, 3, h, w],
    }];
    let x = Tensor::from_slice(&gpu, &batch[0].images, batch[0].dims).unwrap();
    for _ in 0..2 {
        let s = std::time::Instant::now();
        {
            let _g = relmobnet::autograd::no_grad();
            let out = trainer.model.forward_stacked(&x, Mode::Eval).unwrap();
            gpu.synchronize().unwrap();
            drop(out);
        }
        let eval_forward = s.elapsed().as_secs_f64();
        let d0 = gpu.recorder_stats().dispatches;
        let s = std::time::Instant::now();
        relmobnet::autograd::profile_backward(true);
        trainer.step(&gpu, &batch).unwrap();
        let prof = relmobnet::autograd::profile_backward(false);
        let step = s.elapsed().as_secs_f64();
        let dispatches = gpu.recorder_stats().dispatches - d0;
        println!("{:?}", prof.iter().map(|(n, t, c)| format!("{n}:{:.0}ms/{c}", t * 1e3)).collect::<Vec<_>>());
        println!("eval forward {eval_forward:.3}s, training step {step:.3}s ({dispatches} dispatches)");
    }
}
