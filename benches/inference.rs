//! Inference benchmarks at the main job's shape (170×96): a feature pass as the training
//! recipe runs it (`train::head_fit::image_features`: batches of 32 images through the
//! backbone, pooled, read back), with each layer's batch norm folded every batch (a plain
//! loop of evaluation-mode forwards) and once for the pass (`nn::keep_folds`); and, folds
//! kept, with the late stages in NCHW against channel-major (`nn::LateStages`); and from the
//! kept outputs of a frozen features.0..8 (`train::prefix_cache`: uploaded from the host, then
//! the backbone from features.8 on), as the default recipe's passes after its first step run.
//!
//! `cargo bench --bench inference`

use std::time::Duration;

use criterion::{Criterion, Throughput};
use relmobnet::nn::{keep_folds, LateStages, Mode, RelMobNet};
use relmobnet::Tensor;

mod common;
use common::*;

const IMAGES: usize = 96;
const BATCH: usize = 32;
const HEIGHT: usize = 96;
const WIDTH: usize = 170;

/// The pass over `batches`, each read back as the recipe's does.
fn feature_pass(model: &RelMobNet, batches: &[Tensor], late: LateStages) {
    let _g = relmobnet::autograd::no_grad();
    for x in batches {
        let f = model.features.forward_with(x, Mode::Eval, late).unwrap();
        drop(relmobnet::ops::pool::adaptive_avg_pool2d(&f, 1, 1).unwrap().to_vec().unwrap());
    }
}

fn bench_feature_pass(c: &mut Criterion) {
    let model = RelMobNet::new(gpu(), 0).unwrap();
    let batches: Vec<Tensor> = (0..IMAGES / BATCH)
        .map(|i| random(BATCH * 3 * HEIGHT * WIDTH, 40 + i as u64).reshape([BATCH, 3, HEIGHT, WIDTH]).unwrap())
        .collect();
    let mut group = c.benchmark_group(format!("inference/feature_pass_{IMAGES}x{WIDTH}x{HEIGHT}_b{BATCH}"));
    group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(6));
    group.throughput(Throughput::Elements(IMAGES as u64));
    group.bench_function("fold_every_batch", |bench| {
        bench.iter_custom(|iters| timed(iters, || feature_pass(&model, &batches, LateStages::Auto)))
    });
    for (label, late) in [("keep_folds/late_nchw", LateStages::Nchw), ("keep_folds", LateStages::Auto)] {
        group.bench_function(label, |bench| {
            bench.iter_custom(|iters| {
                timed(iters, || {
                    let _folds = keep_folds();
                    feature_pass(&model, &batches, late)
                })
            })
        });
    }
    // The default recipe's frozen prefix: its outputs made once, kept on the host.
    let mut frozen = RelMobNet::new(gpu(), 0).unwrap();
    frozen.features.fixed_prefix = FROZEN;
    let kept: Vec<(Vec<f32>, [usize; 4])> = batches
        .iter()
        .map(|x| {
            let y = frozen.features.prefix_forward(x).unwrap();
            let d = y.dims();
            (y.to_vec().unwrap(), [d[0], d[1], d[2], d[3]])
        })
        .collect();
    group.bench_function(format!("keep_folds/from_kept_features_{FROZEN}"), |bench| {
        bench.iter_custom(|iters| {
            timed(iters, || {
                let _g = relmobnet::autograd::no_grad();
                let _folds = keep_folds();
                for (values, dims) in &kept {
                    let x = Tensor::from_slice(gpu(), values, *dims).unwrap();
                    let f = frozen.features.forward_from(FROZEN, &x, Mode::Eval).unwrap();
                    drop(relmobnet::ops::pool::adaptive_avg_pool2d(&f, 1, 1).unwrap().to_vec().unwrap());
                }
            })
        })
    });
    group.finish();
}

/// The default recipe's frozen blocks (`--freeze-blocks 8`).
const FROZEN: usize = 8;

fn main() {
    let mut c = Criterion::default().configure_from_args();
    bench_feature_pass(&mut c);
    c.final_summary();
}
