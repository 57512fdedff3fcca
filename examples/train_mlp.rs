//! Trains a small MLP with Adam on the GPU on a fixed random regression problem and prints
//! its loss curve: the smallest end-to-end run of the engine (tensors, autograd, kernels,
//! optimizer). `cargo run --release --example train_mlp`

use std::time::Instant;

use relmobnet::ops::matmul::{self, linear};
use relmobnet::ops::{elementwise, reduce};
use relmobnet::optim::{Adam, AdamConfig};
use relmobnet::rng::Rng;
use relmobnet::{Gpu, Tensor};

fn main() -> relmobnet::Result<()> {
    let gpu = Gpu::new()?;
    println!("adapter: {}", gpu.describe());
    let (batch, fin, hidden, fout) = (256, 16, 64, 7);
    let mut rng = Rng::new(42);
    let x = rng.uniform_vec(batch * fin, -1.0, 1.0);
    // Targets from a fixed random teacher with a nonlinearity.
    let teacher = rng.uniform_vec(fout * fin, -0.5, 0.5);
    let y: Vec<f32> = matmul::reference::linear(
        &x.iter().map(|&v| v as f64).collect::<Vec<_>>(),
        &teacher.iter().map(|&v| v as f64).collect::<Vec<_>>(),
        None,
        batch,
        fin,
        fout,
    )
    .iter()
    .map(|v| (2.0 * v.sin()) as f32)
    .collect();
    let leaf = |v: Vec<f32>, s: &[usize]| Tensor::from_slice(&gpu, &v, s.to_vec()).map(|t| t.requires_grad_leaf());
    let params = [
        leaf(rng.uniform_vec(hidden * fin, -0.25, 0.25), &[hidden, fin])?,
        leaf(vec![0.0; hidden], &[hidden])?,
        leaf(rng.uniform_vec(fout * hidden, -0.12, 0.12), &[fout, hidden])?,
        leaf(vec![0.0; fout], &[fout])?,
    ];
    let xt = Tensor::from_slice(&gpu, &x, [batch, fin])?;
    let neg_y = Tensor::from_slice(&gpu, &y.iter().map(|v| -v).collect::<Vec<_>>(), [batch, fout])?;
    let mut adam = Adam::new(AdamConfig { lr: 1e-2, ..AdamConfig::default() })?;
    let start = Instant::now();
    let steps = 500;
    for step in 1..=steps {
        let h = elementwise::relu(&linear::linear(&xt, &params[0], Some(&params[1]))?)?;
        let out = linear::linear(&h, &params[2], Some(&params[3]))?;
        let diff = elementwise::add(&out, &neg_y)?;
        let loss = reduce::mean(&elementwise::mul(&diff, &diff)?)?;
        let grads = loss.backward()?;
        adam.step(&params.iter().collect::<Vec<_>>(), &grads)?;
        if step == 1 || step % 50 == 0 {
            // Reading the loss is the only readback; the other steps only submit.
            println!("step {step:>4}  loss {:.6}", loss.item()?);
        } else {
            gpu.submit()?;
        }
    }
    gpu.synchronize()?;
    let elapsed = start.elapsed().as_secs_f64();
    let stats = gpu.recorder_stats();
    println!(
        "{steps} steps in {elapsed:.2} s ({:.2} ms/step), {} dispatches, {} submits, {} buffers allocated",
        1e3 * elapsed / steps as f64,
        stats.dispatches,
        stats.submits,
        gpu.pool_stats().total_allocations()
    );
    Ok(())
}
