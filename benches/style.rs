//! The style network's layers at 170×96 (the main job's input size), the simple and the fast
//! kernel side by side, and the whole network on one image. `cargo bench --bench style`.

mod common;
use common::*;

use std::time::Duration;

use criterion::{Criterion, Throughput};
use relmobnet::nn::{ChannelOrder, TransformerNet, Upsampling};
use relmobnet::ops::conv::transpose::{self as conv_transpose, ConvTranspose2dConfig, TransposedConvKernel};
use relmobnet::ops::conv::{Conv2dConfig, ConvShape};
use relmobnet::ops::elementwise::FusedActivation;
use relmobnet::ops::variants::{dense_forward_with, DenseConvKernel};

fn group<'a>(
    c: &'a mut Criterion,
    name: &str,
    flops: usize,
) -> criterion::BenchmarkGroup<'a, criterion::measurement::WallTime> {
    let mut g = c.benchmark_group(name);
    g.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(3));
    g.throughput(Throughput::Elements(flops as u64));
    g
}

/// The reflection-padded convolutions: a residual block's 128 → 128 3×3 at 24×43 (input 26×45)
/// and the first layer's 3 → 32 9×9 at 96×170 (input 104×178).
fn bench_dense(c: &mut Criterion) {
    for (name, cin, cout, k, h, w) in
        [("res_128to128_k3_24x43", 128, 128, 3, 26, 45), ("in_3to32_k9_96x170", 3, 32, 9, 104, 178)]
    {
        let x = random(cin * h * w, 1).reshape([1, cin, h, w]).unwrap();
        let wt = random(cout * cin * k * k, 2).reshape([cout, cin, k, k]).unwrap();
        let s = ConvShape::new(&x, &wt, None, Conv2dConfig { stride: 1, padding: 0, groups: 1 }).unwrap();
        let mut g = group(c, &format!("style_conv/{name}"), 2 * cout * s.oh * s.ow * cin * k * k);
        for v in [DenseConvKernel::Direct, DenseConvKernel::Tiled, DenseConvKernel::Rows, DenseConvKernel::Im2colGemm] {
            g.bench_function(format!("forward/{v:?}").to_lowercase(), |b| {
                b.iter_custom(|iters| {
                    timed(iters, || drop(dense_forward_with(&x, &wt, None, &s, v, FusedActivation::None).unwrap()))
                })
            });
        }
        g.finish();
    }
}

/// The upsampling layers: 128 → 64 to 48×86 and 64 → 32 to 96×172 (FLOP: the useful products).
fn bench_transposed(c: &mut Criterion) {
    for (name, cin, cout, h, w) in [("up_128to64_48x86", 128, 64, 24, 43), ("up_64to32_96x172", 64, 32, 48, 86)] {
        let x = random(cin * h * w, 3).reshape([1, cin, h, w]).unwrap();
        let wt = random(cin * cout * 9, 4).reshape([cin, cout, 3, 3]).unwrap();
        let cfg = ConvTranspose2dConfig { stride: 2, padding: 1, output_padding: 1 };
        let mut g = group(c, &format!("style_conv_transpose/{name}"), 2 * cin * cout * 9 * h * w);
        for v in [TransposedConvKernel::Gather, TransposedConvKernel::Im2colGemm] {
            g.bench_function(format!("forward/{v:?}").to_lowercase(), |b| {
                b.iter_custom(|iters| {
                    timed(iters, || drop(conv_transpose::conv_transpose2d_with(&x, &wt, None, cfg, v).unwrap()))
                })
            });
        }
        g.finish();
    }
}

/// The whole network on one 170×96 image (random weights: the cost does not depend on them).
fn bench_network(c: &mut Criterion) {
    let mut g = c.benchmark_group("style_net/170x96");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    let x = random(3 * 96 * 170, 5).reshape([1, 3, 96, 170]).unwrap();
    for (label, layout) in [("transposed", Upsampling::Transposed), ("nearest", Upsampling::NearestConv)] {
        let net = TransformerNet::new(gpu(), layout, ChannelOrder::Rgb).unwrap();
        g.bench_function(format!("forward/{label}"), |b| {
            b.iter_custom(|iters| timed(iters, || drop(net.forward(&x).unwrap())))
        });
    }
    g.finish();
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    bench_dense(&mut c);
    bench_transposed(&mut c);
    bench_network(&mut c);
    c.final_summary();
}
