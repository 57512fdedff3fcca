//! Frozen early blocks (`--freeze-blocks K`, `MobileNetV3Large::fixed_prefix`): features.0..K
//! take no gradient and normalise by the statistics they held at the first step, which the
//! recalibrations after it keep; the layers after them train and recalibrate as before.

use relmobnet::autograd::Grads;
use relmobnet::data::dataset::{open_scenes, PairSet, Split};
use relmobnet::nn::{Mode, Module, RelMobNet};
use relmobnet::tensor::Tensor;
use relmobnet::train::head_fit::HeadFitConfig;
use relmobnet::train::wise::starting_model;
use relmobnet::train::{self, recalibrate_batch_norm, Departures, HeadFitPlan, Progress, Schedule};
use relmobnet::weights::{self, LoadScope};

use crate::common::gpu;
use crate::train::{checkpoint_values, interrupted, run_dir, steps_of, tiny_config};
use crate::wise::tensors;

/// The `features.*` index of a tensor name ("features.7.block.0.0.weight" → 7); None for the heads.
fn feature_index(name: &str) -> Option<usize> {
    name.strip_prefix("features.")?.split('.').next()?.parse().ok()
}

/// Splits `tensors` into those of features.0..k and the rest.
fn split_at_block(tensors: Vec<(String, Vec<f32>)>, k: usize) -> (Vec<(String, Vec<f32>)>, Vec<(String, Vec<f32>)>) {
    tensors.into_iter().partition(|(n, _)| feature_index(n).is_some_and(|i| i < k))
}

/// One training-mode forward and backward with features.0..8 fixed: no gradient reaches a
/// parameter of the prefix and its statistics do not move; every later layer gets gradients
/// and its batch norms count the batch.
#[test]
fn a_fixed_prefix_takes_no_gradient_and_keeps_its_statistics() {
    let mut model = RelMobNet::new(gpu(), 3).unwrap();
    model.features.fixed_prefix = 8;
    let buffers = tensors(&mut model, false);
    let mut rng = relmobnet::rng::Rng::new(11);
    let x: Vec<f32> = (0..4 * 3 * 64 * 96).map(|_| rng.normal() as f32).collect();
    let x = Tensor::from_slice(gpu(), &x, [4, 3, 64, 96]).unwrap();
    let out = model.forward_stacked(&x, Mode::Train).unwrap();
    let tt = Tensor::from_slice(gpu(), &[0.3f32, -0.2, 0.9, 0.1, 0.5, -0.7], [2, 3]).unwrap();
    let tq = Tensor::from_slice(gpu(), &[1.0f32, 0.0, 0.0, 0.0, 0.9, 0.1, -0.2, 0.3], [2, 4]).unwrap();
    let d = relmobnet::ops::loss::pose_distances(&out.translation, &out.rotation, &tt, &tq).unwrap();
    let mut grads = Grads::new();
    relmobnet::ops::reduce::sum(&d).unwrap().backward_into(&mut grads).unwrap();
    let params = model.parameters();
    let (fixed, trained): (Vec<_>, Vec<_>) = params.iter().partition(|(n, _)| feature_index(n).is_some_and(|i| i < 8));
    assert!(!fixed.is_empty() && !trained.is_empty());
    for (name, p) in &fixed {
        assert!(grads.get(p).is_none(), "{name} is in the fixed prefix and got a gradient");
    }
    for (name, p) in &trained {
        let g = grads.get(p).unwrap_or_else(|| panic!("{name} trains and got no gradient"));
        assert!(g.to_vec().unwrap().iter().any(|v| *v != 0.0), "{name}: an all-zero gradient");
    }
    let (fixed_before, trained_before) = split_at_block(buffers, 8);
    let (fixed_after, trained_after) = split_at_block(tensors(&mut model, false), 8);
    assert_eq!(fixed_after, fixed_before, "a training-mode forward moved the fixed prefix's statistics");
    for ((name, now), (_, was)) in trained_after.iter().zip(&trained_before) {
        assert_ne!(now, was, "{name}: a trained batch norm's statistics did not move");
    }
}

/// A two-stage run with `freeze_blocks: 8`, heads fitted first and WiSE-FT: its final model's
/// features.0..8 are the starting weights bit for bit, on the statistics of the run's first
/// recalibration (the same sample, recomputed here on the starting model), though the run
/// recalibrates four times more; features.8 onwards moved in weights and statistics.
#[test]
fn a_run_with_frozen_blocks_ends_with_them_as_its_first_recalibration_left_them() {
    let mut cfg = tiny_config("freeze8", Schedule::TwoStage, 1, 1);
    cfg.departures = Departures {
        head_fit: HeadFitPlan::Both,
        head_fit_config: HeadFitConfig { pairs: Some(12), steps: 5, batch: 4, lr: 1e-3 },
        wise: Some(0.5),
        freeze_blocks: 8,
        ..Departures::default()
    };
    let dir = run_dir("freeze8");
    train::train(gpu(), &cfg, &dir, false, &mut Progress::new(true)).unwrap();
    let mut end = RelMobNet::new(gpu(), 0).unwrap();
    weights::load(gpu(), &mut end, &dir.join("checkpoints/stage2.safetensors"), LoadScope::Full).unwrap();
    let _ = std::fs::remove_dir_all(&dir);

    let mut start = starting_model(gpu(), &cfg).unwrap();
    let scenes = open_scenes(&cfg.scenes).unwrap();
    let train_set = PairSet::load(&scenes, Split::Train, cfg.height, cfg.max_train_pairs, cfg.seed).unwrap();
    recalibrate_batch_norm(gpu(), &mut start, &train_set, cfg.recalibrate_pairs, cfg.micro_batch, cfg.seed).unwrap();

    let (fixed_end, trained_end) = split_at_block(tensors(&mut end, true), 8);
    let (fixed_start, trained_start) = split_at_block(tensors(&mut start, true), 8);
    assert_eq!(fixed_end, fixed_start, "a frozen block's weights moved");
    let moved = |a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)]| {
        a.iter().zip(b).filter(|((n, x), (_, y))| n.starts_with("features.") && x != y).count()
    };
    assert!(moved(&trained_end, &trained_start) > 0, "no later backbone weight moved: the run did not train");

    let (fixed_end, trained_end) = split_at_block(tensors(&mut end, false), 8);
    let (fixed_start, trained_start) = split_at_block(tensors(&mut start, false), 8);
    assert!(!fixed_start.is_empty());
    assert_eq!(fixed_end, fixed_start, "the frozen blocks' statistics are not the first recalibration's");
    assert_eq!(
        moved(&trained_end, &trained_start),
        trained_start.len(),
        "a later batch norm kept the first recalibration's statistics"
    );
}

/// The departure is named in reports, makes the run not the paper's, and more blocks than the
/// backbone has are refused by name.
#[test]
fn frozen_blocks_are_a_named_departure_within_the_backbone() {
    let d = Departures { freeze_blocks: 8, ..Departures::default() };
    assert!(!d.is_paper());
    assert!(d.describe().contains("the stem and blocks 1–7 (features.0–7) frozen"), "{}", d.describe());
    assert!(d.validate().is_ok());
    let all = Departures { freeze_blocks: relmobnet::nn::FIXABLE, ..Departures::default() };
    assert!(all.validate().is_ok());
    let e = Departures { freeze_blocks: relmobnet::nn::FIXABLE + 1, ..Departures::default() }.validate().unwrap_err();
    assert!(e.to_string().contains("--freeze-blocks 17"), "{e}");
}

/// A frozen run stopped in stage 1's second epoch and resumed from its checkpoint ends on the
/// uninterrupted run's weights and statistics: the resumed model freezes the same blocks
/// (had it trained them, or recalibrated their statistics, the two would differ).
#[test]
fn a_frozen_run_resumed_mid_stage_ends_with_the_same_weights() {
    let mut cfg = tiny_config("freeze-resume", Schedule::TwoStage, 2, 1);
    cfg.departures = Departures {
        head_fit: HeadFitPlan::Before,
        head_fit_config: HeadFitConfig { pairs: Some(12), steps: 5, batch: 4, lr: 1e-3 },
        freeze_blocks: 5,
        ..Departures::default()
    };
    let (a, b) = (run_dir("freeze-whole"), run_dir("freeze-stopped"));
    assert_eq!(steps_of(&cfg, &a, false), 9, "2 + 1 epochs of 3 steps");
    let e = interrupted(&cfg, &b, false, 5);
    assert!(matches!(e, relmobnet::Error::Interrupted(_)), "{e}");
    assert_eq!(steps_of(&cfg, &b, true), 6, "the resumed run did not start after its saved epoch");
    let (wa, wb) = (
        checkpoint_values(&a.join("checkpoints/stage2.safetensors")),
        checkpoint_values(&b.join("checkpoints/stage2.safetensors")),
    );
    assert_eq!(wa.len(), wb.len());
    for ((name, va), (_, vb)) in wa.iter().zip(&wb) {
        assert!(va == vb, "{name} differs after resuming");
    }
    std::fs::remove_dir_all(&a).unwrap();
    std::fs::remove_dir_all(&b).unwrap();
}

/// Feature passes of a model with a fixed prefix run from its kept outputs per frame
/// (`train::prefix_cache`): the pooled features are the whole evaluation-mode forward's (1e-5 of
/// their scale: the prefix ran in batches of another size, whose GEMMs may tile and sum in
/// another order), every frame is kept once, and a second pass computes no prefix output.
#[test]
fn feature_passes_after_a_fixed_prefix_are_the_whole_forwards() {
    use relmobnet::train::head_fit::{cached_image_features, image_features};
    use relmobnet::train::prefix_cache::kept_frames;
    let set = crate::head_fit::tiny_pairs(10);
    let mut model = RelMobNet::new(gpu(), 13).unwrap();
    let whole = image_features(gpu(), &model, &set, 32).unwrap();
    model.features.fixed_prefix = 6;
    let (after_prefix, _) = cached_image_features(gpu(), &mut model, &set, 32).unwrap();
    let scale = whole.iter().fold(0f32, |a, v| a.max(v.abs()));
    let err = whole.iter().zip(after_prefix.iter()).fold(0f32, |a, (w, g)| a.max((w - g).abs()));
    assert!(scale > 0.0 && err <= 1e-5 * scale, "error {err} (scale {scale})");
    assert_eq!(kept_frames(), set.images.len(), "not every frame's prefix output was kept");
    // Another backbone after the prefix (its last layer moved): the features change, the kept
    // prefix outputs serve them, and none is added.
    let w = &mut model.features.last.conv.weight;
    let moved: Vec<f32> = w.to_vec().unwrap().iter().map(|v| v * 1.5).collect();
    *w = Tensor::from_slice(gpu(), &moved, w.shape().clone()).unwrap();
    let (again, _) = cached_image_features(gpu(), &mut model, &set, 32).unwrap();
    assert_ne!(&again[..], &after_prefix[..], "the pass did not run the layers after the prefix");
    assert_eq!(kept_frames(), set.images.len());
}

/// A recalibration of a model with a fixed prefix runs the layers after it on the kept prefix
/// outputs: the statistics are those of training-mode forwards of the whole images through the
/// same model (1e-5 relative, as above), and the prefix's own statistics do not move.
#[test]
fn a_recalibration_after_a_fixed_prefix_is_the_whole_forwards() {
    let set = crate::head_fit::tiny_pairs(8);
    let build = || {
        let mut m = RelMobNet::new(gpu(), 17).unwrap();
        m.features.fixed_prefix = 5;
        m
    };
    let mut cached = build();
    recalibrate_batch_norm(gpu(), &mut cached, &set, None, 4, 3).unwrap();
    // The same sample and batches through whole-image forwards (the prefix then runs per batch).
    let mut whole = build();
    let sample = relmobnet::train::recalibration_sample(set.samples.len(), None, 3);
    for bn in whole.features.trained_batch_norms_mut() {
        let c = bn.running_mean.numel();
        bn.running_mean = Tensor::from_slice(gpu(), &vec![0.0; c], [c]).unwrap();
        bn.running_var = Tensor::from_slice(gpu(), &vec![1.0; c], [c]).unwrap();
        bn.num_batches_tracked.store(0, std::sync::atomic::Ordering::Relaxed);
        bn.momentum = None;
    }
    {
        let _g = relmobnet::autograd::no_grad();
        for chunk in sample.chunks(4) {
            let b = set.batch(chunk, relmobnet::pose::LabelSet::MetricTranslation);
            whole.features.forward(&Tensor::from_slice(gpu(), &b.images, b.dims).unwrap(), Mode::Train).unwrap();
        }
    }
    let start = build_stats(&mut build());
    let (a, b) = (build_stats(&mut cached), build_stats(&mut whole));
    for (((name, x), (_, y)), (_, s)) in a.iter().zip(&b).zip(&start) {
        let prefix = feature_index(name).is_some_and(|i| i < 5);
        if prefix {
            assert_eq!(x, s, "{name}: a fixed statistic moved");
            continue;
        }
        assert_ne!(x, s, "{name}: not recalibrated");
        let scale = y.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        let err = x.iter().zip(y).fold(0f32, |m, (p, q)| m.max((p - q).abs()));
        assert!(err <= 1e-5 * scale, "{name}: error {err} (scale {scale})");
    }
}

/// Every batch-norm statistic, by name.
fn build_stats(model: &mut RelMobNet) -> Vec<(String, Vec<f32>)> {
    tensors(model, false)
}
