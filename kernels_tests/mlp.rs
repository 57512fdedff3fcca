//! End to end: a small MLP trained with Adam on a fixed random regression problem lowers
//! its loss at least tenfold on the GPU and tracks the same training done in f64 on the CPU
//! step for step.
//!
//! Tolerance: the GPU runs in f32, the reference in f64. Both start from the same weights,
//! and Adam's per-step update is bounded by lr, so the trajectories separate slowly; the
//! loss is compared at every step within 1 % relative (the observed gap is far smaller) and
//! the final weights within rel L2 1e-2.

use relmobnet::ops::matmul::{self, linear};
use relmobnet::ops::{elementwise, reduce};
use relmobnet::optim::{reference as adam_ref, Adam, AdamConfig};
use relmobnet::rng::Rng;
use relmobnet::Tensor;

use crate::common::*;

const BATCH: usize = 64;
const FIN: usize = 5;
const HIDDEN: usize = 24;
const FOUT: usize = 3;

struct CpuMlp {
    w1: Vec<f64>,
    b1: Vec<f64>,
    w2: Vec<f64>,
    b2: Vec<f64>,
}

impl CpuMlp {
    /// Loss and gradients (w1, b1, w2, b2) of mean((relu(x·W1ᵀ + b1)·W2ᵀ + b2 − y)²).
    fn loss_and_grads(&self, x: &[f64], y: &[f64]) -> (f64, [Vec<f64>; 4]) {
        let lin = matmul::reference::linear;
        let pre = lin(x, &self.w1, Some(&self.b1), BATCH, FIN, HIDDEN);
        let h: Vec<f64> = pre.iter().map(|v| v.max(0.0)).collect();
        let out = lin(&h, &self.w2, Some(&self.b2), BATCH, HIDDEN, FOUT);
        let n = (BATCH * FOUT) as f64;
        let diff: Vec<f64> = out.iter().zip(y).map(|(o, t)| o - t).collect();
        let loss = diff.iter().map(|d| d * d).sum::<f64>() / n;
        let g_out: Vec<f64> = diff.iter().map(|d| 2.0 * d / n).collect();
        let gemm = matmul::reference::gemm;
        let g_w2 = gemm(&g_out, &h, FOUT, HIDDEN, BATCH, true, false);
        let g_b2 = reduce::reference::sum_axis(&g_out, 1, BATCH, FOUT);
        let g_h = gemm(&g_out, &self.w2, BATCH, HIDDEN, FOUT, false, false);
        let g_pre: Vec<f64> = g_h.iter().zip(&pre).map(|(g, p)| if *p > 0.0 { *g } else { 0.0 }).collect();
        let g_w1 = gemm(&g_pre, x, HIDDEN, FIN, BATCH, true, false);
        let g_b1 = reduce::reference::sum_axis(&g_pre, 1, BATCH, HIDDEN);
        (loss, [g_w1, g_b1, g_w2, g_b2])
    }
}

#[test]
fn mlp_training_lowers_the_loss_tenfold_and_tracks_the_cpu_reference() {
    let mut rng: Rng = rng("mlp");
    let g = gpu();
    // A fixed random teacher network defines the targets.
    let x = rng.uniform_vec(BATCH * FIN, -1.0, 1.0);
    let teacher = rng.uniform_vec(FOUT * FIN, -1.0, 1.0);
    let mut y = matmul::reference::linear(&f64s(&x), &f64s(&teacher), None, BATCH, FIN, FOUT);
    for v in y.iter_mut() {
        *v = v.sin() * 2.0;
    }
    let y32: Vec<f32> = y.iter().map(|&v| v as f32).collect();

    let init = [
        rng.uniform_vec(HIDDEN * FIN, -0.45, 0.45),
        rng.uniform_vec(HIDDEN, -0.1, 0.1),
        rng.uniform_vec(FOUT * HIDDEN, -0.2, 0.2),
        rng.uniform_vec(FOUT, -0.1, 0.1),
    ];
    let shapes: [&[usize]; 4] = [&[HIDDEN, FIN], &[HIDDEN], &[FOUT, HIDDEN], &[FOUT]];
    let params: Vec<Tensor> = init.iter().zip(shapes).map(|(v, s)| upload(v, s).requires_grad_leaf()).collect();
    let mut cpu = CpuMlp { w1: f64s(&init[0]), b1: f64s(&init[1]), w2: f64s(&init[2]), b2: f64s(&init[3]) };
    let config = AdamConfig { lr: 1e-2, ..AdamConfig::default() };
    let mut adam = Adam::new(config).unwrap();
    let mut moments: Vec<(Vec<f64>, Vec<f64>)> =
        init.iter().map(|v| (vec![0.0; v.len()], vec![0.0; v.len()])).collect();

    let xt = upload(&x, &[BATCH, FIN]);
    let yt = upload(&y32, &[BATCH, FOUT]);
    let x64 = f64s(&x);
    let mut losses = Vec::new();
    for step in 1..=300u64 {
        let h = elementwise::relu(&linear::linear(&xt, &params[0], Some(&params[1])).unwrap()).unwrap();
        let out = linear::linear(&h, &params[2], Some(&params[3])).unwrap();
        let diff = elementwise::add(&out, &elementwise::scale(&yt, -1.0).unwrap()).unwrap();
        let loss = reduce::mean(&elementwise::mul(&diff, &diff).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let refs: Vec<&Tensor> = params.iter().collect();
        adam.step(&refs, &grads).unwrap();
        let gpu_loss = loss.item().unwrap() as f64;

        let (cpu_loss, cpu_grads) = cpu.loss_and_grads(&x64, &y);
        let cpu_params = [&mut cpu.w1, &mut cpu.b1, &mut cpu.w2, &mut cpu.b2];
        for ((p, gr), (m, v)) in cpu_params.into_iter().zip(cpu_grads.iter()).zip(moments.iter_mut()) {
            adam_ref::adam_step(&config, step, p, gr, m, v);
        }
        assert!(
            (gpu_loss - cpu_loss).abs() <= 1e-2 * cpu_loss,
            "step {step}: GPU loss {gpu_loss} vs CPU reference {cpu_loss}"
        );
        losses.push(gpu_loss);
    }
    let (first, last) = (losses[0], *losses.last().unwrap());
    eprintln!("MLP loss: step 1 {first:.5}, step 100 {:.5}, step 300 {last:.6} on {}", losses[99], g.describe());
    assert!(last * 10.0 <= first, "loss fell from {first} to {last}: less than tenfold");
    // The weights track the reference as a whole (relative L2 1e-2). Element by element the
    // bound is 5·lr: Adam moves every parameter by up to lr a step whatever its gradient's
    // size, so near the minimum, where a gradient is mostly rounding, f32 and f64 can step
    // one element in opposite directions for a while (seen: 1.6·lr after 300 steps).
    let per_element = 5.0 * config.lr as f64;
    assert_close("final W1", &params[0].to_vec().unwrap(), &cpu.w1, 1e-2, per_element);
    assert_close("final W2", &params[2].to_vec().unwrap(), &cpu.w2, 1e-2, per_element);
}
