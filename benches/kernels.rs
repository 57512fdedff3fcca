//! Kernel benchmarks on the real MobileNetV3-Large shapes (270×480 input, batch 8), with the
//! simple and the fast variant of each family side by side, and the FMA-peak kernel as the
//! ceiling. Throughput is FLOP (as "elements") for the convolutions and GEMMs, bytes read
//! and written for the memory-bound families. Every timed iteration records its launches, submits and waits for the device.
//!
//! `cargo bench --bench kernels` (add a filter such as `gemm` to run one family). After
//! criterion's report a summary prints each kernel's GFLOP/s and its share of the peak,
//! measured in the same run.

use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput};
use relmobnet::ops::elementwise::{self, Activation, FusedActivation, Launch};
use relmobnet::ops::matmul::nchw::NtDot;
use relmobnet::ops::matmul::{Bias, Gemm, GemmKernel};
use relmobnet::ops::peak;
use relmobnet::Tensor;

mod common;
use common::*;

/// Pointwise-convolution GEMMs of MobileNetV3-Large at 270×480, batch 8: (M, K, N) with
/// M = output channels, K = input channels, N = batch × H × W; plus the classic 1024³.
const GEMM_SHAPES: &[(&str, usize, usize, usize)] = &[
    ("pw_40to120_34x60", 120, 40, 16320),
    ("pw_160to960_9x15", 960, 160, 1080),
    ("pw_80to200_17x30", 200, 80, 4080),
    ("square_1024", 1024, 1024, 1024),
];

struct Gemms {
    a: Tensor,
    b: Tensor,
    c: Tensor,
    g: Gemm,
}

fn gemm_operands(m: usize, k: usize, n: usize) -> Gemms {
    // A K-major ([K, M], the layout the fast kernel wants; pointwise convolutions pre-transpose
    // their small weight), B [K, N].
    Gemms { a: random(m * k, 1), b: random(k * n, 2), c: random(m * n, 3), g: Gemm::new(m, n, k, true, false) }
}

fn run_gemm(o: &Gemms, which: GemmKernel) {
    o.g.run(&o.a, &o.b, Bias::None, &o.c, false, which).unwrap();
}

fn bench_gemm(c: &mut Criterion) {
    for &(name, m, k, n) in GEMM_SHAPES {
        let mut group = c.benchmark_group(format!("gemm/{name}"));
        group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
        group.throughput(Throughput::Elements((2 * m * n * k) as u64));
        let o = gemm_operands(m, k, n);
        for which in [GemmKernel::Naive, GemmKernel::TiledScalar, GemmKernel::TiledBuffers, GemmKernel::TiledTexels] {
            group.bench_function(BenchmarkId::from_parameter(format!("{which:?}").to_lowercase()), |bench| {
                bench.iter_custom(|iters| timed(iters, || run_gemm(&o, which)))
            });
        }
        group.finish();
    }
}

/// 8 × 240 × 34 × 60: the expanded activations of features.7 at 270×480, batch 8.
const ELEMENTWISE_N: usize = 8 * 240 * 34 * 60;

fn bench_elementwise(c: &mut Criterion) {
    let x = random(ELEMENTWISE_N, 4);
    let gy = random(ELEMENTWISE_N, 5);
    let mut group = c.benchmark_group("elementwise/8x240x34x60");
    group.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2));
    group.throughput(Throughput::Bytes((ELEMENTWISE_N * 8) as u64));
    for per_thread in [1u32, 4] {
        for act in [Activation::Relu, Activation::Hardswish] {
            group.bench_function(format!("{}_forward/per_thread_{per_thread}", act.name()), |bench| {
                bench.iter_custom(|iters| {
                    timed(iters, || drop(elementwise::activation_with(&x, act, Launch { per_thread }).unwrap()))
                })
            });
        }
        group.bench_function(format!("hardswish_backward/per_thread_{per_thread}"), |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    drop(
                        elementwise::activation_backward(&x, &gy, Activation::Hardswish, None, Launch { per_thread })
                            .unwrap(),
                    )
                })
            })
        });
    }
    group.finish();
    // NCHW → NHWC per image before a small-plane pointwise weight gradient: dy of a
    // projection to 112 channels at 17×30, 16 images.
    let (b, rows, cols) = (16, 112, 510);
    let t = random(b * rows * cols, 6);
    let mut group = c.benchmark_group("layout/transpose_batched_16x112x510");
    group.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2));
    group.throughput(Throughput::Bytes((b * rows * cols * 8) as u64));
    for kernel in [relmobnet::ops::layout::TransposeKernel::Scalar, relmobnet::ops::layout::TransposeKernel::Auto] {
        let label = if kernel == relmobnet::ops::layout::TransposeKernel::Scalar { "scalar" } else { "vec4" };
        group.bench_function(label, |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    drop(relmobnet::ops::layout::transpose_batched_with(&t, b, rows, cols, kernel).unwrap())
                })
            })
        });
    }
    group.finish();
}

/// The residual add (a projection's output plus the block's input), scalar and four values
/// per access: 16 images × 40 channels at 34×60.
fn bench_add(c: &mut Criterion) {
    let n = 16 * 40 * 34 * 60;
    let (a, b, out) = (random(n, 7), random(n, 8), random(n, 9));
    let mut group = c.benchmark_group("elementwise/add_16x40x34x60");
    group.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2));
    group.throughput(Throughput::Bytes((n * 12) as u64));
    for (label, vec4) in [("scalar", false), ("vec4", true)] {
        group.bench_function(label, |bench| {
            bench.iter_custom(|iters| timed(iters, || elementwise::add_into(&a, &b, &out, vec4).unwrap()))
        });
    }
    group.finish();
}

const PEAK_THREADS: usize = 65_536;
const PEAK_ITERS: usize = 2_000;

fn bench_peak(c: &mut Criterion) {
    let out = random(PEAK_THREADS, 6);
    let mut group = c.benchmark_group("fma_peak");
    group.sample_size(10).measurement_time(Duration::from_secs(3));
    group.throughput(Throughput::Elements(peak::flops(PEAK_THREADS, PEAK_ITERS) as u64));
    group.bench_function("8_vec4_chains", |bench| {
        bench.iter_custom(|iters| timed(iters, || peak::fma_peak(&out, PEAK_THREADS, PEAK_ITERS).unwrap()))
    });
    group.finish();
}

/// GFLOP/s of every GEMM variant and its share of the FMA peak, measured back to back.
fn summary() {
    let out = random(PEAK_THREADS, 6);
    let peak_s = best_seconds(3, || peak::fma_peak(&out, PEAK_THREADS, PEAK_ITERS).unwrap());
    let peak_gflops = peak::flops(PEAK_THREADS, PEAK_ITERS) / peak_s / 1e9;
    println!("\nsummary on {}", gpu().describe());
    println!("fma_peak: {peak_gflops:.1} GFLOP/s");
    println!(
        "{:<22} {:>10} {:>10} {:>10} {:>9} {:>12}",
        "gemm shape", "naive", "scalar", "tiled", "speed-up", "tiled/peak"
    );
    println!("(tiled: the vec4 kernel with storage-buffer loads; texels: through texel mirrors)");
    for &(name, m, k, n) in GEMM_SHAPES {
        let o = gemm_operands(m, k, n);
        let flops = (2 * m * n * k) as f64;
        let naive = flops / best_seconds(2, || run_gemm(&o, GemmKernel::Naive)) / 1e9;
        let scalar = flops / best_seconds(3, || run_gemm(&o, GemmKernel::TiledScalar)) / 1e9;
        let tiled = flops / best_seconds(3, || run_gemm(&o, GemmKernel::TiledBuffers)) / 1e9;
        let texels = flops / best_seconds(3, || run_gemm(&o, GemmKernel::TiledTexels)) / 1e9;
        println!(
            "{name:<22} {naive:>8.2} G {scalar:>8.2} G {tiled:>8.2} G {:>8.1}x {:>11.0}%   texels {texels:>6.2} G {:>4.0}%",
            tiled / naive,
            100.0 * tiled / peak_gflops,
            100.0 * texels / peak_gflops
        );
    }
}

// ---- MobileNetV3-Large layers at 270×480, batch 8 ----

use relmobnet::ops::batchnorm::{self, BatchNormMode, BatchNormParams};
use relmobnet::ops::conv::{self, Conv2dConfig, ConvShape};
use relmobnet::ops::conv::{dense as conv_dense, depthwise as conv_depthwise};
use relmobnet::ops::matmul::linear;
use relmobnet::ops::variants;
use relmobnet::ops::{layout, loss, pool, squeeze_excite};

fn layer_group<'a>(
    c: &'a mut Criterion,
    name: &str,
    flops: usize,
) -> criterion::BenchmarkGroup<'a, criterion::measurement::WallTime> {
    let mut group = c.benchmark_group(name);
    group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
    group.throughput(Throughput::Elements(flops as u64));
    group
}

struct ConvBench {
    x: Tensor,
    w: Tensor,
    dy: Tensor,
    s: ConvShape,
}

fn conv_bench(
    n: usize,
    cin: usize,
    cout: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    groups: usize,
) -> ConvBench {
    let x = random(n * cin * h * w, 11).reshape([n, cin, h, w]).unwrap();
    let wt = random(cout * cin / groups * k * k, 12).reshape([cout, cin / groups, k, k]).unwrap();
    let s = ConvShape::new(&x, &wt, None, Conv2dConfig { stride, padding: k / 2, groups }).unwrap();
    let dy = random(s.n * s.cout * s.oh * s.ow, 13).reshape(s.output_dims()).unwrap();
    ConvBench { x, w: wt, dy, s }
}

impl ConvBench {
    /// MACs × 2 of the forward.
    fn flops(&self) -> usize {
        2 * self.s.n * self.s.cout * self.s.oh * self.s.ow * (self.s.cin / self.s.cfg.groups) * self.s.k * self.s.k
    }
}

fn bench_depthwise(c: &mut Criterion) {
    // (name, N, C, H, W, k, stride): features.1, .2, .3, .4 and the 5×5 of features.13-15.
    let shapes = [
        ("k3_s1_c16_135x240", 8, 16, 135, 240, 3, 1),
        ("k3_s2_c64_135x240", 8, 64, 135, 240, 3, 2),
        ("k3_s1_c72_68x120", 8, 72, 68, 120, 3, 1),
        ("k5_s2_c72_68x120", 8, 72, 68, 120, 5, 2),
        ("k5_s1_c960_9x15", 8, 960, 9, 15, 5, 1),
    ];
    for (name, n, ch, h, w, k, stride) in shapes {
        let b = conv_bench(n, ch, ch, h, w, k, stride, ch);
        let mut group = layer_group(c, &format!("conv_depthwise/{name}"), b.flops());
        use conv_depthwise::DepthwiseForwardKernel;
        for v in DepthwiseForwardKernel::ALL {
            let label = format!("{v:?}").to_lowercase();
            group.bench_function(format!("forward/{label}"), |bench| {
                bench.iter_custom(|iters| {
                    timed(iters, || drop(conv_depthwise::forward(&b.x, &b.w, None, &b.s, v).unwrap()))
                })
            });
        }
        // The weight gradient and the input gradient reading storage buffers or texel mirrors.
        for texels in [false, true] {
            let label = if texels { "texels" } else { "buffers" };
            // Items of at most 8 outputs beside the default (16 where they fit).
            for wide in [false, true] {
                let items = if wide { "" } else { "_items8" };
                group.bench_function(format!("backward_weight/{label}{items}"), |bench| {
                    with_texels(texels, || {
                        bench.iter_custom(|iters| {
                            timed(iters, || {
                                drop(conv_depthwise::backward_weight_with(&b.dy, &b.x, &b.s, None, wide).unwrap())
                            })
                        })
                    })
                });
            }
            group.bench_function(format!("backward_input/{label}"), |bench| {
                with_texels(texels, || {
                    bench.iter_custom(|iters| {
                        timed(iters, || drop(conv_depthwise::backward_input(&b.dy, &b.w, &b.s, None).unwrap()))
                    })
                })
            });
        }
        group.bench_function("forward_backward/tiled", |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    drop(
                        conv_depthwise::forward(&b.x, &b.w, None, &b.s, conv_depthwise::DepthwiseForwardKernel::Tiled)
                            .unwrap(),
                    );
                    drop(conv_depthwise::backward_input(&b.dy, &b.w, &b.s, None).unwrap());
                    drop(conv_depthwise::backward_weight(&b.dy, &b.x, &b.s, None).unwrap());
                })
            })
        });
        group.finish();
    }
}

fn bench_stem(c: &mut Criterion) {
    let b = conv_bench(8, 3, 16, 270, 480, 3, 2, 1);
    let mut group = layer_group(c, "conv_dense/stem_3to16_270x480", b.flops());
    for v in [
        conv_dense::DenseForwardKernel::Direct,
        conv_dense::DenseForwardKernel::Tiled,
        conv_dense::DenseForwardKernel::Rows,
        conv_dense::DenseForwardKernel::RowsTexels,
    ] {
        let label = format!("{v:?}").to_lowercase();
        group.bench_function(format!("forward/{label}"), |bench| {
            bench.iter_custom(|iters| timed(iters, || drop(conv_dense::forward(&b.x, &b.w, None, &b.s, v).unwrap())))
        });
    }
    // The input image needs no gradient: the stem's backward is the weight gradient only.
    for dw in [
        variants::DenseWeightGradient::PerPair,
        variants::DenseWeightGradient::Tiled,
        variants::DenseWeightGradient::ChannelGroups,
    ] {
        let label = format!("{dw:?}").to_lowercase();
        group.bench_function(format!("backward_weight/{label}"), |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || drop(variants::dense_backward_weight_with(&b.dy, &b.x, &b.s, None, dw).unwrap()))
            })
        });
    }
    group.finish();
}

fn bench_pointwise(c: &mut Criterion) {
    // (name, images, cin, cout, h, w): the 480×270 model's layers at 8 images, then the main
    // job's late stages (170×96: 6×11 and 3×6 planes) at its training step's 16 images.
    for (name, n, cin, cout, h, w) in [
        ("16to64_135x240", 8, 16, 64, 135, 240),
        ("40to120_34x60", 8, 40, 120, 34, 60),
        ("80to200_17x30", 8, 80, 200, 17, 30),
        ("160to960_9x15", 8, 160, 960, 9, 15),
        ("112to672_6x11_16img", 16, 112, 672, 6, 11),
        ("672to112_6x11_16img", 16, 672, 112, 6, 11),
        ("160to960_3x6_16img", 16, 160, 960, 3, 6),
        ("960to160_3x6_16img", 16, 960, 160, 3, 6),
    ] {
        let b = conv_bench(n, cin, cout, h, w, 1, 1, 1);
        let mut group = layer_group(c, &format!("conv_pointwise/{name}"), b.flops());
        if h * w < conv::FOLD_BELOW_PIXELS {
            // Small planes: the images as columns of one product, by transposes or in place.
            for small in [conv::SmallPlanesKernel::Transposes, conv::SmallPlanesKernel::InPlace] {
                let label = format!("{small:?}").to_lowercase();
                group.bench_function(format!("forward_small_planes/{label}"), |bench| {
                    bench.iter_custom(|iters| {
                        timed(iters, || {
                            drop(
                                conv::pointwise_forward_with(
                                    &b.x,
                                    &b.w,
                                    None,
                                    &b.s,
                                    GemmKernel::Tiled,
                                    small,
                                    FusedActivation::None,
                                )
                                .unwrap(),
                            )
                        })
                    })
                });
                group.bench_function(format!("backward_input_small_planes/{label}"), |bench| {
                    bench.iter_custom(|iters| {
                        timed(iters, || {
                            drop(conv::pointwise_backward_input_with(&b.dy, &b.w, &b.s, None, small).unwrap())
                        })
                    })
                });
            }
        }
        for which in [GemmKernel::Naive, GemmKernel::TiledBuffers, GemmKernel::TiledTexels] {
            let label = format!("{which:?}").to_lowercase();
            group.bench_function(format!("forward/{label}"), |bench| {
                bench.iter_custom(|iters| {
                    timed(iters, || drop(conv::pointwise_forward(&b.x, &b.w, None, &b.s, which).unwrap()))
                })
            });
        }
        for kernel in [
            conv::PointwiseWeightGradKernel::Gemm,
            conv::PointwiseWeightGradKernel::NtDotBuffers,
            conv::PointwiseWeightGradKernel::NtDot,
        ] {
            let label = format!("{kernel:?}").to_lowercase();
            group.bench_function(format!("backward_weight/{label}"), |bench| {
                bench.iter_custom(|iters| {
                    timed(iters, || {
                        drop(conv::pointwise_backward_weight_with(&b.dy, &b.x, &b.s, None, kernel).unwrap())
                    })
                })
            });
        }
        group.bench_function("forward_backward/tiled", |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    drop(conv::pointwise_forward(&b.x, &b.w, None, &b.s, GemmKernel::Tiled).unwrap());
                    drop(conv::pointwise_backward_input(&b.dy, &b.w, &b.s, None).unwrap());
                    drop(conv::pointwise_backward_weight(&b.dy, &b.x, &b.s, None).unwrap());
                })
            })
        });
        group.finish();
    }
}

fn bench_batchnorm(c: &mut Criterion) {
    use relmobnet::ops::batchnorm::BatchNormPassKernel;
    // 17×30: planes that are not whole vec4s (the reductions stay scalar there).
    for (name, ch, h, w) in [("c64_135x240", 64, 135, 240), ("c120_34x60", 120, 34, 60), ("c672_17x30", 672, 17, 30)] {
        let x = random(8 * ch * h * w, 21).reshape([8, ch, h, w]).unwrap();
        let gamma = random(ch, 22).requires_grad_leaf();
        let beta = random(ch, 23).requires_grad_leaf();
        let (rm, rv) = (Tensor::zeros(gpu(), [ch]).unwrap(), Tensor::full(gpu(), [ch], 1.0).unwrap());
        let dy = random(x.numel(), 24).reshape(x.dims().to_vec()).unwrap();
        let mut group = c.benchmark_group(format!("batchnorm/{name}"));
        group.sample_size(10).warm_up_time(Duration::from_millis(200)).measurement_time(Duration::from_secs(2));
        group.throughput(Throughput::Bytes((x.numel() * 4 * 2) as u64));
        let mode = BatchNormMode::Train { factor: 0.01, update_running: true };
        let xg = x.requires_grad_leaf();
        // The scalar passes (one value per access) beside the vec4 ones.
        for passes in [BatchNormPassKernel::Scalar, BatchNormPassKernel::Auto] {
            let label = if passes == BatchNormPassKernel::Scalar { "scalar" } else { "vec4" };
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
fn bench_conv_bn_train(c: &mut Criterion) {
    use relmobnet::nn::{ConvBnAct, Mode};
    let mut rng = relmobnet::rng::Rng::new(33);
    for (name, cin, cout, h, w) in
        [("pointwise_40to120_34x60", 40, 120, 34, 60), ("pointwise_80to200_17x30", 80, 200, 17, 30)]
    {
        let layer = ConvBnAct::new(gpu(), &mut rng, cin, cout, 1, 1, 1, Some(Activation::Hardswish)).unwrap();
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
fn bench_conv_bn_eval(c: &mut Criterion) {
    use relmobnet::nn::{ConvBnAct, Mode};
    let mut rng = relmobnet::rng::Rng::new(31);
    for (name, cin, cout, h, w, k, groups) in
        [("pointwise_40to120_34x60", 40, 120, 34, 60, 1, 1), ("depthwise_72_68x120", 72, 72, 68, 120, 3, 72)]
    {
        let layer = ConvBnAct::new(gpu(), &mut rng, cin, cout, k, 1, groups, Some(Activation::Hardswish)).unwrap();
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

fn bench_squeeze_excite(c: &mut Criterion) {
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

fn bench_pool(c: &mut Criterion) {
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

fn bench_adam(c: &mut Criterion) {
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

fn bench_heads_and_loss(c: &mut Criterion) {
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
fn bench_linear(c: &mut Criterion) {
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
fn bench_head_fit_linear(c: &mut Criterion) {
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

fn main() {
    let mut c = Criterion::default().configure_from_args();
    bench_peak(&mut c);
    bench_gemm(&mut c);
    bench_elementwise(&mut c);
    bench_add(&mut c);
    bench_stem(&mut c);
    bench_depthwise(&mut c);
    bench_pointwise(&mut c);
    bench_batchnorm(&mut c);
    bench_conv_bn_train(&mut c);
    bench_conv_bn_eval(&mut c);
    bench_squeeze_excite(&mut c);
    bench_pool(&mut c);
    bench_adam(&mut c);
    bench_heads_and_loss(&mut c);
    bench_linear(&mut c);
    bench_head_fit_linear(&mut c);
    c.final_summary();
    if std::env::args().all(|a| a != "--list") {
        summary();
    }
}
