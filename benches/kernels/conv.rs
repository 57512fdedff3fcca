//! The convolutions of MobileNetV3-Large at 270×480, batch 8 (and the main job's 170×96
//! late-stage shapes): the stem, depthwise and pointwise paths, simple and fast variants.

use std::time::Duration;

use criterion::{Criterion, Throughput};
use relmobnet::ops::conv::{self, Conv2dConfig, ConvShape};
use relmobnet::ops::conv::{dense as conv_dense, depthwise as conv_depthwise};
use relmobnet::ops::elementwise::FusedActivation;
use relmobnet::ops::matmul::nchw::{PlaneTile, PlanesGemm};
use relmobnet::ops::matmul::GemmKernel;
use relmobnet::ops::{layout, variants};
use relmobnet::Tensor;

use crate::common::*;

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

/// Random input [n, cin, h, w], weights to `cout` channels and an output gradient.
fn conv_bench([n, cin, h, w]: [usize; 4], cout: usize, k: usize, stride: usize, groups: usize) -> ConvBench {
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

pub fn bench_depthwise(c: &mut Criterion) {
    // (name, N, C, H, W, k, stride): features.1, .2, .3, .4 and the 5×5 of features.13-15.
    let shapes = [
        ("k3_s1_c16_135x240", 8, 16, 135, 240, 3, 1),
        ("k3_s2_c64_135x240", 8, 64, 135, 240, 3, 2),
        ("k3_s1_c72_68x120", 8, 72, 68, 120, 3, 1),
        ("k5_s2_c72_68x120", 8, 72, 68, 120, 5, 2),
        ("k5_s1_c960_9x15", 8, 960, 9, 15, 5, 1),
        // The main job's late stages at 170×96 (16 images): narrow weight-gradient workgroups.
        ("k3_s1_c480_6x11_16img", 16, 480, 6, 11, 3, 1),
        ("k5_s1_c960_3x6_16img", 16, 960, 3, 6, 5, 1),
    ];
    for (name, n, ch, h, w, k, stride) in shapes {
        let b = conv_bench([n, ch, h, w], ch, k, stride, ch);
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
            // Items of at most 8 outputs, and 64 threads for every channel, beside the default
            // (16 where they fit, 8 threads a channel below NARROW_ITEMS items).
            for (wide, narrow) in [(false, true), (true, false), (true, true)] {
                let items = if wide { "" } else { "_items8" };
                let threads = if narrow { "" } else { "_wg64" };
                group.bench_function(format!("backward_weight/{label}{items}{threads}"), |bench| {
                    with_texels(texels, || {
                        bench.iter_custom(|iters| {
                            timed(iters, || {
                                let dw = conv_depthwise::backward_weight_with(&b.dy, &b.x, &b.s, None, (wide, narrow));
                                drop(dw.unwrap())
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

pub fn bench_stem(c: &mut Criterion) {
    let b = conv_bench([8, 3, 270, 480], 16, 3, 2, 1);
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

/// The texel planes GEMM (a forward in place, no bias) with its two thread tiles side by side.
fn bench_plane_tiles(group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>, b: &ConvBench) {
    let s = &b.s;
    let wk = layout::transpose2d(&b.w.reshape([s.cout, s.cin]).unwrap()).unwrap();
    let y = Tensor::zeros(gpu(), s.output_dims()).unwrap();
    for tile in [PlaneTile::Wide, PlaneTile::Tall] {
        let gemm = PlanesGemm { m: s.cout, k: s.cin, plane: s.h * s.w, images: s.n, act: FusedActivation::None, tile };
        group.bench_function(format!("planes_texels_tile/{tile:?}").to_lowercase(), |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || gemm.run(&wk, &b.x, None, &y, false, GemmKernel::TiledTexels).unwrap())
            })
        });
    }
}

pub fn bench_pointwise(c: &mut Criterion) {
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
        let b = conv_bench([n, cin, h, w], cout, 1, 1, 1);
        let mut group = layer_group(c, &format!("conv_pointwise/{name}"), b.flops());
        if h * w < conv::FOLD_BELOW_PIXELS && !(h * w).is_multiple_of(4) {
            bench_plane_tiles(&mut group, &b);
        }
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
