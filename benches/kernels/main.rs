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
use relmobnet::ops::elementwise::{self, Activation, Launch};
use relmobnet::ops::matmul::{Bias, Gemm, GemmKernel};
use relmobnet::ops::peak;
use relmobnet::Tensor;

#[path = "../common/mod.rs"]
mod common;
use common::*;

mod batchnorm;
mod conv;
mod layers;

use batchnorm::{bench_batchnorm, bench_conv_bn_eval, bench_conv_bn_train};
use conv::{bench_depthwise, bench_pointwise, bench_stem};
use layers::{bench_adam, bench_head_fit_linear, bench_heads_and_loss, bench_linear, bench_pool, bench_squeeze_excite};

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
