//! Batch norm at MobileNetV3-Large's shapes: its passes alone, and fused into the convolution
//! before it (statistics from the GEMM's epilogue in training, folded weights in evaluation).

use std::time::Duration;

use criterion::{Criterion, Throughput};
use relmobnet::ops::batchnorm::{self, BatchNormMode, BatchNormParams};
use relmobnet::ops::conv::{self};
use relmobnet::ops::elementwise::{self, Activation};
use relmobnet::Tensor;

use crate::common::*;

pub fn bench_batchnorm(c: &mut Criterion) {
    use relmobnet::ops::batchnorm::BatchNormPassKernel;
    // 17×30: planes that are not whole vec4s (the reductions stay scalar there). The last two:
    // the main job's late stages at 170×96 (16 images), where the reductions run narrow.
    for (name, n, ch, h, w) in [
        ("c64_135x240", 8, 64, 135, 240),
        ("c120_34x60", 8, 120, 34, 60),
        ("c672_17x30", 8, 672, 17, 30),
        ("c480_6x11_16img", 16, 480, 6, 11),
        ("c960_3x6_16img", 16, 960, 3, 6),
    ] {
        let x = random(n * ch * h * w, 21).reshape([n, ch, h, w]).unwrap();
        let gamma = random(ch, 22).requires_grad_leaf();
        let beta = random(ch, 23).requires_grad_leaf();
        let (rm, rv) = (Tensor::zeros(gpu(), [ch]).unwrap(), Tensor::full(gpu(), [ch], 1.0).unwrap());
        let dy = random(x.numel(), 24).reshape(x.dims().to_vec()).unwrap();
        let mut group = c.benchmark_group(format!("batchnorm/{name}"));
        group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
        group.throughput(Throughput::Bytes((x.numel() * 4 * 2) as u64));
        let mode = BatchNormMode::Train { factor: 0.01, update_running: true };
        let xg = x.requires_grad_leaf();
        // The scalar passes (one value per access) beside the vec4 ones, with the reductions on
        // 64 threads a channel (wide) and as the default chooses (narrow below 8 192 values).
        for passes in [BatchNormPassKernel::Scalar, BatchNormPassKernel::WideReductions, BatchNormPassKernel::Auto] {
            let label = match passes {
                BatchNormPassKernel::Scalar => "scalar",
                BatchNormPassKernel::WideReductions => "vec4_wide",
                BatchNormPassKernel::Auto => "vec4",
            };
            let bn = |x: &Tensor, mode| {
                batchnorm::batch_norm_with(
                    x,
                    BatchNormParams { gamma: &gamma, beta: &beta, running_mean: &rm, running_var: &rv, eps: 1e-3 },
                    mode,
                    None,
                    passes,
                )
            };
            group.bench_function(format!("train_forward/{label}"), |bench| {
                bench.iter_custom(|iters| timed(iters, || drop(bn(&x, mode).unwrap())))
            });
            group.bench_function(format!("eval_forward/{label}"), |bench| {
                bench.iter_custom(|iters| timed(iters, || drop(bn(&x, BatchNormMode::Eval).unwrap())))
            });
            group.bench_function(format!("train_forward_backward/{label}"), |bench| {
                bench.iter_custom(|iters| {
                    timed(iters, || {
                        let y = bn(&xg, mode).unwrap();
                        let loss = relmobnet::ops::reduce::sum(&elementwise::mul(&y, &dy).unwrap()).unwrap();
                        drop(loss.backward().unwrap());
                    })
                })
            });
        }
        // Batch norm then hard-swish in training: two ops, or one fused op.
        let params = BatchNormParams { gamma: &gamma, beta: &beta, running_mean: &rm, running_var: &rv, eps: 1e-3 };
        for fused in [false, true] {
            let label = if fused { "fused" } else { "separate" };
            group.bench_function(format!("train_hardswish_forward_backward/{label}"), |bench| {
                bench.iter_custom(|iters| {
                    timed(iters, || {
                        let y = if fused {
                            let act = Some(Activation::Hardswish);
                            batchnorm::batch_norm_activation(&xg, params, mode, act).unwrap()
                        } else {
                            let z = batchnorm::batch_norm(&xg, params, mode).unwrap();
                            elementwise::activation(&z, Activation::Hardswish).unwrap()
                        };
                        let loss = relmobnet::ops::reduce::sum(&elementwise::mul(&y, &dy).unwrap()).unwrap();
                        drop(loss.backward().unwrap());
                    })
                })
            });
        }
        group.finish();
    }
}

/// Training forward of a pointwise conv-BN-activation layer: the batch statistics from a
/// pass over the convolution's output, or from its GEMM's epilogue (`ops::matmul::stats`), on the
/// per-image GEMM (34×60) and the planes kernel (17×30).
pub fn bench_conv_bn_train(c: &mut Criterion) {
    use relmobnet::nn::{ConvBnAct, Mode};
    let mut rng = relmobnet::rng::Rng::new(33);
    for (name, cin, cout, h, w) in
        [("pointwise_40to120_34x60", 40, 120, 34, 60), ("pointwise_80to200_17x30", 80, 200, 17, 30)]
    {
        let layer = ConvBnAct::new(gpu(), &mut rng, (cin, cout), 1, 1, 1, Some(Activation::Hardswish)).unwrap();
        let x = random(16 * cin * h * w, 34).reshape([16, cin, h, w]).unwrap();
        let mut group = c.benchmark_group(format!("conv_bn_train/{name}"));
        group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
        for gemm_statistics in [false, true] {
            let label = if gemm_statistics { "gemm_statistics" } else { "statistics_pass" };
            group.bench_function(format!("forward/{label}"), |bench| {
                gpu().set_gemm_statistics(gemm_statistics);
                bench.iter_custom(|iters| timed(iters, || drop(layer.forward(&x, Mode::Train).unwrap())));
                gpu().set_gemm_statistics(true);
            });
        }
        group.finish();
    }
}

/// Inference of a conv-BN-activation layer: batch norm as its own pass over the activations
/// (grad mode) against folded into the convolution's weights (no_grad, the inference path).
pub fn bench_conv_bn_eval(c: &mut Criterion) {
    use relmobnet::nn::{ConvBnAct, Mode};
    let mut rng = relmobnet::rng::Rng::new(31);
    for (name, cin, cout, h, w, k, groups) in
        [("pointwise_40to120_34x60", 40, 120, 34, 60, 1, 1), ("depthwise_72_68x120", 72, 72, 68, 120, 3, 72)]
    {
        let layer = ConvBnAct::new(gpu(), &mut rng, (cin, cout), k, 1, groups, Some(Activation::Hardswish)).unwrap();
        let x = random(8 * cin * h * w, 32).reshape([8, cin, h, w]).unwrap();
        let mut group = c.benchmark_group(format!("conv_bn_eval/{name}"));
        group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
        group.bench_function("separate_batch_norm", |bench| {
            bench.iter_custom(|iters| timed(iters, || drop(layer.forward(&x, Mode::Eval).unwrap())))
        });
        // The batch norm folded into the weights, the activation as its own pass.
        group.bench_function("folded_then_activation", |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    let _g = relmobnet::autograd::no_grad();
                    let bn = &layer.bn;
                    let (w, b) = relmobnet::ops::batchnorm::fold::fold_into_conv(
                        &layer.conv.weight,
                        &bn.weight,
                        &bn.bias,
                        &bn.running_mean,
                        &bn.running_var,
                        bn.eps,
                    )
                    .unwrap();
                    let y = conv::conv2d(&x, &w, Some(&b), layer.conv.config).unwrap();
                    drop(elementwise::activation(&y, Activation::Hardswish).unwrap())
                })
            })
        });
        // What inference runs: folded, the activation in the convolution's stores.
        group.bench_function("folded_fused_activation", |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    let _g = relmobnet::autograd::no_grad();
                    drop(layer.forward(&x, Mode::Eval).unwrap())
                })
            })
        });
        group.finish();
    }
}
