//! The other layers of a training step: squeeze-excite, pooling, Adam, the heads and the loss,
//! the linear layers (and the head fit's products).

use std::time::Duration;

use criterion::{Criterion, Throughput};
use relmobnet::ops::elementwise::{self};
use relmobnet::ops::matmul::linear;
use relmobnet::ops::matmul::nchw::NtDot;
use relmobnet::ops::matmul::{Bias, Gemm, GemmKernel};
use relmobnet::ops::{layout, loss, pool, squeeze_excite};
use relmobnet::Tensor;

use crate::common::*;

pub fn bench_squeeze_excite(c: &mut Criterion) {
    // features.6 (120 channels at 34×60, squeeze 32) and features.15 (960 at 9×15, squeeze 240).
    for (name, ch, h, w, sq) in [("c120_34x60", 120, 34, 60, 32), ("c960_9x15", 960, 9, 15, 240)] {
        squeeze_excite_group(c, name, ch, h, w, sq);
    }
}

fn squeeze_excite_group(c: &mut Criterion, name: &str, ch: usize, h: usize, w: usize, sq: usize) {
    let n = 8;
    let x = random(n * ch * h * w, 31).reshape([n, ch, h, w]).unwrap().requires_grad_leaf();
    let w1 = random(sq * ch, 32).reshape([sq, ch, 1, 1]).unwrap().requires_grad_leaf();
    let b1 = random(sq, 33).requires_grad_leaf();
    let w2 = random(ch * sq, 34).reshape([ch, sq, 1, 1]).unwrap().requires_grad_leaf();
    let b2 = random(ch, 35).requires_grad_leaf();
    let dy = random(x.numel(), 36).reshape(x.dims().to_vec()).unwrap();
    let mut group = c.benchmark_group(format!("squeeze_excite/{name}"));
    group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
    group.throughput(Throughput::Bytes((x.numel() * 4 * 3) as u64));
    group.bench_function("forward", |bench| {
        bench
            .iter_custom(|iters| timed(iters, || drop(squeeze_excite::squeeze_excite(&x, &w1, &b1, &w2, &b2).unwrap())))
    });
    // The channel-wise multiply, one value or four per access (its input gradient is the same
    // kernel with an optional accumulate).
    let s = random(n * ch, 37).reshape([n, ch]).unwrap();
    for kernel in [squeeze_excite::ScaleKernel::Scalar, squeeze_excite::ScaleKernel::Auto] {
        let label = if kernel == squeeze_excite::ScaleKernel::Scalar { "scalar" } else { "vec4" };
        group.bench_function(format!("scale_forward/{label}"), |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || drop(squeeze_excite::scale_channels_with(&x, &s, kernel).unwrap()))
            })
        });
    }
    for kernel in [squeeze_excite::ScaleGradKernel::WorkgroupPerPlane, squeeze_excite::ScaleGradKernel::ThreadPerPlane]
    {
        let label = format!("{kernel:?}").to_lowercase();
        group.bench_function(format!("scale_gradient/{label}"), |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || drop(squeeze_excite::scale_gradient_with(&dy, &x, kernel).unwrap()))
            })
        });
    }
    group.bench_function("forward_backward", |bench| {
        bench.iter_custom(|iters| {
            timed(iters, || {
                let y = squeeze_excite::squeeze_excite(&x, &w1, &b1, &w2, &b2).unwrap();
                drop(relmobnet::ops::reduce::sum(&elementwise::mul(&y, &dy).unwrap()).unwrap().backward().unwrap());
            })
        })
    });
    group.finish();
}

pub fn bench_pool(c: &mut Criterion) {
    // Global average pooling: the last stage (960 channels at 9×15) and a squeeze-excite
    // block's squeeze (120 channels at 34×60); backward by the general bin gather and by the
    // global broadcast.
    for (name, ch, h, w) in [("c960_9x15", 960, 9, 15), ("c120_34x60", 120, 34, 60)] {
        let n = 8;
        let x = random(n * ch * h * w, 41).reshape([n, ch, h, w]).unwrap();
        let dy = random(n * ch, 42).reshape([n, ch, 1, 1]).unwrap();
        let mut group = c.benchmark_group(format!("pool_global/{name}"));
        group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
        group.throughput(Throughput::Bytes((x.numel() * 4) as u64));
        group.bench_function("forward", |bench| {
            bench.iter_custom(|iters| timed(iters, || drop(pool::adaptive_avg_pool2d(&x, 1, 1).unwrap())))
        });
        for kernel in
            [pool::PoolBackwardKernel::General, pool::PoolBackwardKernel::Global, pool::PoolBackwardKernel::Global4]
        {
            let label = format!("{kernel:?}").to_lowercase();
            group.bench_function(format!("backward/{label}"), |bench| {
                bench.iter_custom(|iters| {
                    timed(iters, || drop(pool::global_pool_backward_with(&dy, [n, ch, h, w], kernel).unwrap()))
                })
            });
        }
        group.finish();
    }
}

pub fn bench_adam(c: &mut Criterion) {
    // One Adam step over all of RelMobNet's parameters (5.5 M values in 178 tensors): one fused
    // dispatch per tensor reading the gradient and updating the value and both moments.
    let mut model = relmobnet::nn::RelMobNet::new(gpu(), 0).unwrap();
    let params: Vec<Tensor> = relmobnet::nn::Module::parameters(&mut model).into_iter().map(|(_, t)| t).collect();
    let refs: Vec<&Tensor> = params.iter().collect();
    let mut loss = relmobnet::ops::reduce::sum(refs[0]).unwrap();
    for p in &refs[1..] {
        loss = elementwise::add(&loss, &relmobnet::ops::reduce::sum(p).unwrap()).unwrap();
    }
    let grads = loss.backward().unwrap();
    let values: usize = params.iter().map(|t| t.numel()).sum();
    let mut adam = relmobnet::optim::Adam::new(relmobnet::optim::AdamConfig::default()).unwrap();
    let mut group = c.benchmark_group("adam/relmobnet_parameters");
    group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
    group.throughput(Throughput::Bytes((values * 4 * 7) as u64));
    group.bench_function("step", |bench| bench.iter_custom(|iters| timed(iters, || adam.step(&refs, &grads).unwrap())));
    // The update kernel alone over the same tensors: one element a thread against four.
    use relmobnet::ops::adam::{update, AdamKernel, Update};
    let hyper = |kernel| Update {
        beta2: 0.999,
        one_minus_beta1: 0.1,
        one_minus_beta2: 0.001,
        eps: 1e-8,
        weight_decay: 0.0,
        step_size: 1e-3,
        bias_correction2_sqrt: 0.5,
        kernel,
    };
    let zeros = |t: &Tensor| Tensor::from_slice(gpu(), &vec![0.0f32; t.numel()], t.shape().clone()).unwrap();
    let moments: Vec<(Tensor, Tensor)> = params.iter().map(|t| (zeros(t), zeros(t))).collect();
    let status = Tensor::from_slice(gpu(), &vec![0.0f32; params.len()], [params.len()]).unwrap();
    for (name, kernel) in [("update_scalar", AdamKernel::Scalar), ("update_vec4", AdamKernel::Auto)] {
        group.bench_function(name, |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    for (slot, (p, (m, v))) in params.iter().zip(&moments).enumerate() {
                        update(&hyper(kernel), slot, grads.get(p).unwrap(), p, m, v, &status).unwrap();
                    }
                })
            })
        });
    }
    group.finish();
}

pub fn bench_heads_and_loss(c: &mut Criterion) {
    // The pose heads (1920 → 128 → 3 and → 4, ReLU between) and the loss on a batch of 8
    // pairs, forward and backward: small GEMMs whose cost is mostly the dispatches.
    let b = 8;
    let feat = random(b * 1920, 51).reshape([b, 1920]).unwrap().requires_grad_leaf();
    let layer = |fin: usize, fout: usize, seed: u64| {
        (
            random(fout * fin, seed).reshape([fout, fin]).unwrap().requires_grad_leaf(),
            random(fout, seed + 1).requires_grad_leaf(),
        )
    };
    let (t1, t2, q1, q2) = (layer(1920, 128, 52), layer(128, 3, 54), layer(1920, 128, 56), layer(128, 4, 58));
    let (t, q) = (random(b * 3, 60).reshape([b, 3]).unwrap(), random(b * 4, 61).reshape([b, 4]).unwrap());
    let head = |x: &Tensor, (w1, b1): &(Tensor, Tensor), (w2, b2): &(Tensor, Tensor)| {
        let h = elementwise::relu(&linear::linear(x, w1, Some(b1)).unwrap()).unwrap();
        linear::linear(&h, w2, Some(b2)).unwrap()
    };
    let mut group = c.benchmark_group("heads_and_loss/batch8");
    group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
    group.bench_function("forward_backward", |bench| {
        bench.iter_custom(|iters| {
            timed(iters, || {
                let loss = loss::pose_loss(&head(&feat, &t1, &t2), &head(&feat, &q1, &q2), &t, &q).unwrap();
                drop(loss.backward().unwrap());
            })
        })
    });
    group.finish();
}

/// A linear layer's operands: x [batch, fin], W [fout, fin], b [fout] and an output.
fn linear_operands(batch: usize, fin: usize, fout: usize, seed: u64) -> [Tensor; 4] {
    let (x, w, b) = (random(batch * fin, seed), random(fout * fin, seed + 1), random(fout, seed + 2));
    let (x, w) = (x.reshape([batch, fin]).unwrap(), w.reshape([fout, fin]).unwrap());
    [x, w, b, Tensor::zeros(gpu(), [batch, fout]).unwrap()]
}

/// The NT-dot kernel's one-step loop (`nt_dot`) beside the two-step one it became.
fn bench_nt_dot_loops(group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>, ops: &[Tensor; 4]) {
    let [x, w, b, out] = ops;
    let (batch, fin, fout) = (x.dims()[0], x.dims()[1], w.dims()[0]);
    for (name, two_steps) in [("nt_dot", false), ("nt_dot_two_steps", true)] {
        let product = NtDot { two_steps, ..NtDot::single(batch, fout, fin) };
        group.bench_function(name, |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    product.run(x, w, Some(b), out, GemmKernel::Tiled).unwrap();
                })
            })
        });
    }
}

/// The squeeze-excite's first FC at inference (16 images, 672 → 168): the NT-dot kernel that
/// `linear` takes on multiples of 4, beside the tiled GEMM with B transposed it replaced.
pub fn bench_linear(c: &mut Criterion) {
    let (batch, fin, fout) = (16, 672, 168);
    let ops = linear_operands(batch, fin, fout, 1);
    let [x, w, b, out] = &ops;
    let mut group = c.benchmark_group("linear/se_fc_16x672to168");
    group.bench_function("tiled_scalar", |bench| {
        bench.iter_custom(|iters| {
            timed(iters, || {
                let g = Gemm::new(batch, fout, fin, false, true);
                g.run(x, w, Bias::PerColumn(b), out, false, GemmKernel::Tiled).unwrap()
            })
        })
    });
    bench_nt_dot_loops(&mut group, &ops);
    group.finish();
}

/// A head fit's first layer (256 pairs of 1 920 features → 128, `train::head_fit`).
pub fn bench_head_fit_linear(c: &mut Criterion) {
    let mut group = c.benchmark_group("linear/head_fit_256x1920to128");
    group.sample_size(10);
    let ops = linear_operands(256, 1920, 128, 4);
    bench_nt_dot_loops(&mut group, &ops);
    // The same product on K-major operands (xᵀ [1 920, 256], Wᵀ [1 920, 128]): the tiled vec4
    // kernel, which needs A and B with K outermost.
    let [x, w, b, out] = &ops;
    let (x_t, w_t) = (layout::transpose2d(x).unwrap(), layout::transpose2d(w).unwrap());
    group.bench_function("tiled_k_major", |bench| {
        bench.iter_custom(|iters| {
            timed(iters, || {
                let g = Gemm::new(256, 128, 1920, true, false);
                g.run(&x_t, &w_t, Bias::PerColumn(b), out, false, GemmKernel::Tiled).unwrap()
            })
        })
    });
    group.finish();
}
