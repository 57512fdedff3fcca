//! Times one RelMobNet training step at 170×96, batch 8 (16 images), phase by phase with the
//! device synchronised, and prints the backward time per op family:
//! `cargo run --release --example profile_step`.

use relmobnet::nn::{Mode, Module, RelMobNet};
use relmobnet::{Gpu, Tensor};
fn main() {
    let gpu = Gpu::new().unwrap();
    let mut model = RelMobNet::new(&gpu, 1).unwrap();
    let params = model.parameters();
    let prefs: Vec<&Tensor> = params.iter().map(|(_, t)| t).collect();
    let mut adam = relmobnet::optim::Adam::new(Default::default()).unwrap();
    let (b, h, w) = (8, 96, 170);
    let x = Tensor::from_slice(
        &gpu,
        &relmobnet::rng::Rng::new(1).uniform_vec(2 * b * 3 * h * w, -1.0, 1.0),
        [2 * b, 3, h, w],
    )
    .unwrap();
    let t = Tensor::from_slice(&gpu, &vec![0.1; b * 3], [b, 3]).unwrap();
    let q = Tensor::from_slice(&gpu, &vec![0.5; b * 4], [b, 4]).unwrap();
    for _ in 0..2 {
        let s = std::time::Instant::now();
        let out = {
            let _g = relmobnet::autograd::no_grad();
            model.forward_stacked(&x, Mode::Eval).unwrap()
        };
        gpu.synchronize().unwrap();
        drop(out);
        let fe = s.elapsed().as_secs_f64();
        let s = std::time::Instant::now();
        let out = model.forward_stacked(&x, Mode::Train).unwrap();
        let l = relmobnet::ops::loss::pose_loss(&out.translation, &out.rotation, &t, &q).unwrap();
        gpu.synchronize().unwrap();
        let f = s.elapsed().as_secs_f64();
        let d0 = gpu.recorder_stats().dispatches;
        let s = std::time::Instant::now();
        relmobnet::autograd::profile_backward(true);
        let g = l.backward().unwrap();
        let prof = relmobnet::autograd::profile_backward(false);
        println!("{:?}", prof.iter().map(|(n, t, c)| format!("{n}:{:.0}ms/{c}", t * 1e3)).collect::<Vec<_>>());
        gpu.synchronize().unwrap();
        let bw = s.elapsed().as_secs_f64();
        let d1 = gpu.recorder_stats().dispatches;
        let s = std::time::Instant::now();
        adam.step(&prefs, &g).unwrap();
        gpu.synchronize().unwrap();
        let ad = s.elapsed().as_secs_f64();
        println!("eval fwd {fe:.3}s train fwd {f:.3}s backward {bw:.3}s ({} dispatches) adam {ad:.3}s", d1 - d0);
    }
}
