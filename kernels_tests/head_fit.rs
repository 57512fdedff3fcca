//! Heads fitted on frozen features (train::head_fit): the cached features are the model's own,
//! a fit moves only the heads it names and lowers their loss, and a run's final fit changes its
//! heads and nothing else.

use relmobnet::data::dataset::{open_scenes, PairSet, Split};
use relmobnet::nn::{Mode, Module, RelMobNet, FEATURES};
use relmobnet::pose::LabelSet;
use relmobnet::train::head_fit::{fit_heads, image_features, FitHeads, HeadFitConfig};
use relmobnet::train::{self, Departures, HeadFitPlan, Progress, Schedule};
use relmobnet::weights::{self, LoadScope};
use relmobnet::Tensor;

use crate::common::gpu;
use crate::train::{run_dir, tiny_config, tiny_scene};

pub fn tiny_pairs(n: usize) -> PairSet {
    let scenes = open_scenes(&[tiny_scene()]).unwrap();
    PairSet::load(&scenes, Split::Train, 32, Some(n), 3).unwrap()
}

/// Every parameter's values, by name, optionally only those whose name starts with `prefix`.
fn values(model: &mut RelMobNet, prefix: &str) -> Vec<(String, Vec<f32>)> {
    model
        .parameters()
        .into_iter()
        .filter(|(n, _)| n.starts_with(prefix))
        .map(|(n, t)| (n, t.to_vec().unwrap()))
        .collect()
}

/// The cached per-image features are the pooled features the model's own evaluation-mode
/// forward gives each image of a pair (1e-5 of their scale: the batch differs, so the GEMMs
/// may choose other tiles and sum in another order).
#[test]
fn cached_features_are_the_models_pooled_features() {
    let set = tiny_pairs(6);
    let model = RelMobNet::new(gpu(), 11).unwrap();
    let cached = image_features(gpu(), &model, &set, 4).unwrap();
    assert_eq!(cached.len(), set.images.len() * FEATURES);
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    let b = set.batch(&idx, LabelSet::MetricTranslation);
    let x = Tensor::from_slice(gpu(), &b.images, b.dims).unwrap();
    let _g = relmobnet::autograd::no_grad();
    let out = model.forward_stacked(&x, Mode::Eval).unwrap().features.to_vec().unwrap();
    let scale = out.iter().fold(0f32, |a, v| a.max(v.abs()));
    assert!(scale > 0.0);
    for (k, s) in set.samples.iter().enumerate() {
        for (half, image) in [s.image1, s.image2].into_iter().enumerate() {
            let want = &out[k * 2 * FEATURES + half * FEATURES..][..FEATURES];
            let got = &cached[image * FEATURES..][..FEATURES];
            let err = want.iter().zip(got).fold(0f32, |a, (w, g)| a.max((w - g).abs()));
            assert!(err <= 1e-5 * scale, "pair {k} image {half}: error {err} (scale {scale})");
        }
    }
}

/// The evaluation runs the backbone once per image and the heads on cached pair features: its
/// predictions and loss are the pair-by-pair stacked forward's (1e-5 of their scale, as the
/// features above), pair for pair, over a set whose pairs share frames.
#[test]
fn evaluation_by_frames_is_the_pairwise_forward() {
    let set = tiny_pairs(10);
    assert!(set.images.len() < 2 * set.samples.len(), "the pairs share no frame: nothing is reused");
    // The shipped backbone: a random one's pooled features barely differ between images.
    let mut model = RelMobNet::new(gpu(), 14).unwrap();
    weights::load(
        gpu(),
        &mut model,
        std::path::Path::new(relmobnet::commands::train::SHIPPED_BACKBONE),
        LoadScope::Backbone,
    )
    .unwrap();
    let (results, loss) = train::evaluate(gpu(), &model, &set, LabelSet::MetricTranslation).unwrap();
    assert_eq!(results.len(), set.samples.len());
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    let b = set.batch(&idx, LabelSet::MetricTranslation);
    let _g = relmobnet::autograd::no_grad();
    let x = Tensor::from_slice(gpu(), &b.images, b.dims).unwrap();
    let out = model.forward_stacked(&x, Mode::Eval).unwrap();
    let (t, q) = (out.translation.to_vec().unwrap(), out.rotation.to_vec().unwrap());
    let n = set.samples.len();
    let tt = Tensor::from_slice(gpu(), &b.t, [n, 3]).unwrap();
    let tq = Tensor::from_slice(gpu(), &b.q, [n, 4]).unwrap();
    let want_loss =
        relmobnet::ops::loss::pose_loss(&out.translation, &out.rotation, &tt, &tq).unwrap().to_vec().unwrap()[0] as f64
            / n as f64;
    let scale = t.iter().chain(&q).fold(0f32, |a, v| a.max(v.abs())) as f64;
    // Pairs must differ far beyond the tolerance, or a mix-up of pairs would pass.
    let spread = (1..n).map(|k| (0..3).map(|i| (t[3 * k + i] - t[i]).abs()).fold(0f32, f32::max)).fold(0f32, f32::max);
    assert!(spread as f64 > 1e3 * 1e-5 * scale, "predictions differ by {spread} across pairs (scale {scale})");
    for (k, r) in results.iter().enumerate() {
        let s = &set.samples[k];
        assert_eq!((r.name1.as_str(), r.name2.as_str()), (s.name1.as_str(), s.name2.as_str()), "pair {k} out of order");
        for i in 0..3 {
            assert!((r.t_pred[i] - t[3 * k + i] as f64).abs() <= 1e-5 * scale, "pair {k} t[{i}]: {:?}", r.t_pred);
        }
        // q_pred is normalised (w ≥ 0): a raw error e moves it by at most 2e/‖q‖.
        let raw = &q[4 * k..4 * k + 4];
        let norm = raw.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
        let sign = if raw[0] < 0.0 { -1.0 } else { 1.0 };
        for i in 0..4 {
            let want = sign * raw[i] as f64 / norm;
            assert!((r.q_pred[i] - want).abs() <= 2e-5 * scale / norm, "pair {k} q[{i}]: {} vs {want}", r.q_pred[i]);
        }
    }
    assert!((loss - want_loss).abs() <= 1e-5 * want_loss.abs(), "loss {loss} vs {want_loss}");
}

/// A translation-only fit changes the translation head alone and lowers the loss on its pairs.
#[test]
fn a_translation_fit_moves_that_head_alone_and_lowers_the_loss() {
    let set = tiny_pairs(12);
    let mut model = RelMobNet::new(gpu(), 12).unwrap();
    let features = image_features(gpu(), &model, &set, 4).unwrap();
    let (_, before) = train::evaluate(gpu(), &model, &set, LabelSet::MetricTranslation).unwrap();
    let (q0, f0, t0) = (values(&mut model, "q_head."), values(&mut model, "features."), values(&mut model, "t_head."));
    let cfg = HeadFitConfig { pairs: Some(12), steps: 150, batch: 4, lr: 1e-2 };
    fit_heads(gpu(), &mut model, &set, (&features, LabelSet::MetricTranslation), FitHeads::Translation, &cfg, 1)
        .unwrap();
    let (_, after) = train::evaluate(gpu(), &model, &set, LabelSet::MetricTranslation).unwrap();
    assert_eq!(values(&mut model, "q_head."), q0, "the rotation head moved");
    assert_eq!(values(&mut model, "features."), f0, "the backbone moved");
    assert_ne!(values(&mut model, "t_head."), t0, "the translation head did not move");
    // The loss holds the rotation term too, which this fit leaves as it was: 10 % of the whole
    // (measured: 6.54 -> 5.30 a pair; an untouched head keeps it exactly).
    assert!(after < 0.9 * before, "loss per pair {before} -> {after}");
}

/// Cached features of the wrong length are refused, naming both sizes.
#[test]
fn features_of_another_set_are_refused() {
    let set = tiny_pairs(6);
    let mut model = RelMobNet::new(gpu(), 13).unwrap();
    let cfg = HeadFitConfig { pairs: Some(6), steps: 1, batch: 2, lr: 1e-3 };
    let err = fit_heads(gpu(), &mut model, &set, (&[0.0; 10], LabelSet::UnitTranslation), FitHeads::Both, &cfg, 1)
        .unwrap_err()
        .to_string();
    assert!(err.contains("10 cached features") && err.contains(&format!("{} images", set.images.len())), "{err}");
}

/// The same run with and without a final head fit: identical backbones (the fit touches no
/// backbone weight and no statistic), other heads, and a lower loss on the training pairs;
/// and with a final fit of its own (every training pair, other steps): the same backbone
/// again, other heads than the first fit's.
#[test]
fn a_runs_final_head_fit_changes_its_heads_and_nothing_else() {
    let plain = tiny_config("fit-plain", Schedule::TwoStage, 1, 1);
    let mut fitted = tiny_config("fit-after", Schedule::TwoStage, 1, 1);
    fitted.departures = Departures {
        head_fit: HeadFitPlan::After,
        head_fit_config: HeadFitConfig { pairs: Some(12), steps: 150, batch: 4, lr: 1e-2 },
        ..Departures::default()
    };
    let mut own_final = fitted.clone();
    own_final.name = "fit-after-all".into();
    own_final.departures.final_fit = Some(HeadFitConfig { pairs: None, steps: 120, batch: 4, lr: 1e-2 });
    let mut models = Vec::new();
    for cfg in [&plain, &fitted, &own_final] {
        let dir = run_dir(&cfg.name);
        train::train(gpu(), cfg, &dir, false, &mut Progress::new(true)).unwrap();
        let mut m = RelMobNet::new(gpu(), 0).unwrap();
        weights::load(gpu(), &mut m, &dir.join("checkpoints/stage2.safetensors"), LoadScope::Full).unwrap();
        models.push(m);
        let _ = std::fs::remove_dir_all(&dir);
    }
    let set = tiny_pairs(12);
    let loss = |m: &RelMobNet| train::evaluate(gpu(), m, &set, LabelSet::MetricTranslation).unwrap().1;
    let (plain_loss, fitted_loss) = (loss(&models[0]), loss(&models[1]));
    let [a, b, c] = &mut models[..] else { unreachable!() };
    assert_eq!(values(b, "features."), values(c, "features."), "the final fit's options moved the backbone");
    assert_ne!(values(b, "t_head."), values(c, "t_head."), "the final fit's own options were not used");
    let stats = |m: &mut RelMobNet| {
        m.features.batch_norms_mut().iter().flat_map(|bn| bn.running_mean.to_vec().unwrap()).collect::<Vec<f32>>()
    };
    assert_eq!(values(a, "features."), values(b, "features."), "the backbones differ");
    assert_eq!(stats(a), stats(b), "the batch-norm statistics differ");
    assert_ne!(values(a, "q_head."), values(b, "q_head."), "the final fit did not move the rotation head");
    assert!(fitted_loss < plain_loss, "training-pair loss {plain_loss} without the fit, {fitted_loss} with it");
}

/// The feature cache reuses a pass only for the same backbone, bit for bit: a second call
/// reuses it, one changed running mean computes anew, and the first pass is still kept after
/// two others (as the one-stage run needs the two-stage run's first after its three).
#[test]
fn features_are_reused_only_for_the_same_backbone() {
    use relmobnet::train::head_fit::{cached_image_features, FeatureSource};
    let set = tiny_pairs(6);
    let mut model = RelMobNet::new(gpu(), 14).unwrap();
    let (first, s1) = cached_image_features(gpu(), &mut model, &set, 32).unwrap();
    let (again, s2) = cached_image_features(gpu(), &mut model, &set, 32).unwrap();
    assert_eq!((s1, s2), (FeatureSource::Computed, FeatureSource::Reused));
    assert!(std::sync::Arc::ptr_eq(&first, &again));
    let bn = &mut model.features.batch_norms_mut()[3];
    let mut mean = bn.running_mean.to_vec().unwrap();
    let original = mean.clone();
    mean[0] += 0.5;
    bn.running_mean = Tensor::from_slice(gpu(), &mean, [mean.len()]).unwrap();
    let (moved, s3) = cached_image_features(gpu(), &mut model, &set, 32).unwrap();
    assert_eq!(s3, FeatureSource::Computed);
    assert_ne!(*moved, *first, "a changed statistic must change the features");
    mean[0] += 0.5;
    model.features.batch_norms_mut()[3].running_mean = Tensor::from_slice(gpu(), &mean, [mean.len()]).unwrap();
    assert_eq!(cached_image_features(gpu(), &mut model, &set, 32).unwrap().1, FeatureSource::Computed);
    model.features.batch_norms_mut()[3].running_mean = Tensor::from_slice(gpu(), &original, [mean.len()]).unwrap();
    let (back, s4) = cached_image_features(gpu(), &mut model, &set, 32).unwrap();
    assert_eq!(s4, FeatureSource::Reused, "the first pass was dropped after two others");
    assert!(std::sync::Arc::ptr_eq(&back, &first));
}

/// The fits' K-major layout (first-layer weights and features transposed, the tiled kernel)
/// is the model's row layout (`linear`, the NT-dot kernel) up to summation order: from the
/// same model over the same batches, both heads end within 1e-3 of the rows' movement, for a
/// both-heads fit and a translation-only one (whose rotation head keeps its bits in both), on
/// batches of 5 (not a multiple of 4: the scalar fallback) and 8 (the vec4 kernel). Why 1e-3:
/// a 1 920-term f32 sum rounds at ~1e-6 of its terms, which Adam's normalised steps let grow
/// from step to step (over 500 steps to a few per cent, no more than a one-ulp change of the
/// features gives: docs/TRAINING.md); 30 steps stay far below 1e-3, while a wrong or missing
/// gradient moves a parameter by whole steps.
#[test]
fn the_k_major_fit_is_the_row_fit() {
    use relmobnet::train::head_fit::fit_heads_in;
    use relmobnet::train::head_fitter::FitLayout;
    let set = tiny_pairs(12);
    let features = crate::common::rng("k_major_fit").uniform_vec(set.images.len() * FEATURES, 0.0, 1.0);
    for (which, batch) in [(FitHeads::Both, 5), (FitHeads::Both, 8), (FitHeads::Translation, 8)] {
        let cfg = HeadFitConfig { pairs: None, steps: 30, batch, lr: 1e-3 };
        let fitted = |layout| {
            let mut model = RelMobNet::new(gpu(), 21).unwrap();
            let start = values(&mut model, "");
            let loss = fit_heads_in(
                gpu(),
                &mut model,
                &set,
                (&features, LabelSet::MetricTranslation),
                (which, layout),
                &cfg,
                3,
            )
            .unwrap();
            (start, values(&mut model, ""), loss)
        };
        let (start, rows, rows_loss) = fitted(FitLayout::Rows);
        let (_, k_major, k_loss) = fitted(FitLayout::KMajor);
        for (((name, s), (_, r)), (_, k)) in start.iter().zip(&rows).zip(&k_major) {
            let moved: f64 = s.iter().zip(r).map(|(s, r)| ((r - s) as f64).powi(2)).sum::<f64>().sqrt();
            let apart: f64 = r.iter().zip(k).map(|(r, k)| ((r - k) as f64).powi(2)).sum::<f64>().sqrt();
            let trained = name.starts_with("t_head.") || (which == FitHeads::Both && name.starts_with("q_head."));
            if trained {
                assert!(moved > 0.0, "{which:?}, batch {batch}: {name} did not move");
                assert!(apart <= 1e-3 * moved, "{which:?}, batch {batch}: {name} {apart:.3e} apart, moved {moved:.3e}");
            } else {
                assert_eq!((r, k), (s, s), "{which:?}, batch {batch}: {name} moved");
            }
        }
        assert!((rows_loss - k_loss).abs() <= 1e-4 * rows_loss, "loss {rows_loss} vs {k_loss}");
    }
}

/// A recalibration is reused only for the same backbone parameters over the same sample: the
/// second call on an unchanged backbone runs no kernel (on a device of its own, whose dispatch
/// count nothing else moves) and restores the first call's statistics bit for bit over
/// statistics overwritten in between, still after four others (a two-stage run's); a changed
/// weight or another sample seed runs it again.
#[test]
fn a_recalibration_is_reused_only_for_the_same_backbone_and_sample() {
    use relmobnet::train::evaluate::recalibrate_batch_norm_reusing;
    use relmobnet::train::head_fit::FeatureSource as Source;
    let gpu = relmobnet::Gpu::new().unwrap();
    let set = tiny_pairs(6);
    let mut model = RelMobNet::new(&gpu, 15).unwrap();
    let stats = |model: &mut RelMobNet| values_of_buffers(model);
    let (used, first) = recalibrate_batch_norm_reusing(&gpu, &mut model, &set, Some(4), 2, 1).unwrap();
    assert_eq!((used, first), (4, Source::Computed));
    let recalibrated = stats(&mut model);
    for bn in model.features.batch_norms_mut() {
        bn.running_mean = Tensor::full(&gpu, bn.running_mean.shape().clone(), 5.0).unwrap();
    }
    let before = gpu.recorder_stats().dispatches;
    let (_, second) = recalibrate_batch_norm_reusing(&gpu, &mut model, &set, Some(4), 2, 1).unwrap();
    assert_eq!(second, Source::Reused);
    assert_eq!(gpu.recorder_stats().dispatches, before, "a reused recalibration ran kernels");
    assert_eq!(stats(&mut model), recalibrated, "the reused statistics are not the first call's");
    let (_, other_sample) = recalibrate_batch_norm_reusing(&gpu, &mut model, &set, Some(4), 2, 2).unwrap();
    assert_eq!(other_sample, Source::Computed, "another sample seed reused the statistics");
    // A two-stage run recalibrates four times more before the one-stage run's start repeats its first.
    for seed in 3..6 {
        recalibrate_batch_norm_reusing(&gpu, &mut model, &set, Some(4), 2, seed).unwrap();
    }
    let (_, after_a_run) = recalibrate_batch_norm_reusing(&gpu, &mut model, &set, Some(4), 2, 1).unwrap();
    assert_eq!(after_a_run, Source::Reused, "the first recalibration was dropped after four others");
    let w = &mut model.features.stem.conv.weight;
    let mut v = w.to_vec().unwrap();
    v[0] += 0.5;
    *w = Tensor::from_slice(&gpu, &v, w.shape().clone()).unwrap().requires_grad_leaf();
    let (_, moved) = recalibrate_batch_norm_reusing(&gpu, &mut model, &set, Some(4), 2, 1).unwrap();
    assert_eq!(moved, Source::Computed, "a changed weight reused the statistics");
    assert_ne!(stats(&mut model), recalibrated, "a changed stem weight must change the statistics");
}

/// Every batch norm's running mean and variance.
fn values_of_buffers(model: &mut RelMobNet) -> Vec<Vec<f32>> {
    let bns = model.features.batch_norms_mut();
    bns.into_iter().flat_map(|bn| [bn.running_mean.to_vec().unwrap(), bn.running_var.to_vec().unwrap()]).collect()
}

/// A feature pass folds each layer's batch norm once (`nn::keep_folds`) where a plain loop of
/// evaluation-mode forwards folds it every batch, gives the plain loop's bits, and keeps
/// nothing afterwards: a statistic changed after the pass changes the next pass's features.
#[test]
fn a_feature_pass_folds_each_batch_norm_once_with_the_same_bits() {
    let set = tiny_pairs(6);
    let mut model = RelMobNet::new(gpu(), 12).unwrap();
    let batch = 2;
    let batches = set.images.len().div_ceil(batch);
    assert!(batches >= 3, "{} images", set.images.len());
    let (w, h) = set.image_size();
    let plain = |model: &RelMobNet| -> (Vec<f32>, u64) {
        let _g = relmobnet::autograd::no_grad();
        let before = relmobnet::nn::fold_counts().1;
        let mut out = Vec::new();
        for chunk in set.images.chunks(batch) {
            let x: Vec<f32> = chunk.iter().flat_map(|im| im.data.iter().copied()).collect();
            let x = Tensor::from_slice(gpu(), &x, [chunk.len(), 3, h, w]).unwrap();
            let f = model.features.forward(&x, Mode::Eval).unwrap();
            out.extend(relmobnet::ops::pool::adaptive_avg_pool2d(&f, 1, 1).unwrap().to_vec().unwrap());
        }
        (out, relmobnet::nn::fold_counts().1 - before)
    };
    let (want, plain_folds) = plain(&model);
    let layers = plain_folds / batches as u64;
    assert_eq!(plain_folds, layers * batches as u64);
    assert!(layers >= 40, "{layers} folded layers a forward");

    let before = relmobnet::nn::fold_counts().1;
    let got = image_features(gpu(), &model, &set, batch).unwrap();
    assert_eq!(relmobnet::nn::fold_counts(), (0, before + layers), "one fold a layer, none kept after");
    assert!(want == got, "the kept folds change the features");

    let mut var = None;
    model.visit("", &mut |name, slot| {
        if let (true, relmobnet::nn::Slot::Buffer(t)) = (name == "features.16.1.running_var", slot) {
            var = Some(t.clone());
        }
    });
    relmobnet::tensor::fill(&var.expect("the last layer's running variance"), 4.0).unwrap();
    let changed = image_features(gpu(), &model, &set, batch).unwrap();
    assert!(changed != got, "a pass after the statistics changed reused the old folds");
}

/// Tensor ids are per context: two fresh devices number their models' weights alike, and one
/// `keep_folds` scope spanning passes on both must keep their folds apart.
#[test]
fn kept_folds_of_two_devices_do_not_mix() {
    let set = tiny_pairs(2);
    let gpus = [relmobnet::Gpu::new().unwrap(), relmobnet::Gpu::new().unwrap()];
    let models = [RelMobNet::new(&gpus[0], 21).unwrap(), RelMobNet::new(&gpus[1], 22).unwrap()];
    let plain: Vec<Vec<f32>> = (0..2).map(|i| image_features(&gpus[i], &models[i], &set, 4).unwrap()).collect();
    assert!(plain[0] != plain[1], "the two models differ");
    let _outer = relmobnet::nn::keep_folds();
    for i in 0..2 {
        assert!(image_features(&gpus[i], &models[i], &set, 4).unwrap() == plain[i], "device {i} got another's folds");
    }
}

/// The frozen-backbone schedule takes no step: no step or epoch recorded, the checkpoint's
/// backbone parameters the starting model's bit for bit, its heads fitted: a lower loss on the
/// training pairs than the run's starting heads (at the label means) on the same backbone and
/// (recalibrated) statistics. Without a final fit the schedule is refused before any work.
#[test]
fn the_frozen_schedule_fits_heads_on_the_untouched_backbone() {
    let mut cfg = tiny_config("frozen", Schedule::FrozenBackbone, 1, 1);
    cfg.departures = Departures {
        head_fit: HeadFitPlan::After,
        head_fit_config: HeadFitConfig { pairs: Some(12), steps: 150, batch: 4, lr: 1e-2 },
        ..Departures::default()
    };
    let dir = run_dir(&cfg.name);
    let outcome = train::train(gpu(), &cfg, &dir, false, &mut Progress::new(true)).unwrap();
    assert!(outcome.steps.is_empty(), "{} steps taken", outcome.steps.len());
    assert!(outcome.history.is_empty(), "{} epochs recorded", outcome.history.len());
    let mut fitted = RelMobNet::new(gpu(), 0).unwrap();
    weights::load(gpu(), &mut fitted, &outcome.final_checkpoint, LoadScope::Full).unwrap();
    let mut start = RelMobNet::new(gpu(), cfg.seed).unwrap();
    assert_eq!(values(&mut start, "features."), values(&mut fitted, "features."), "the backbone moved");
    let set = PairSet::load(&open_scenes(&[tiny_scene()]).unwrap(), Split::Train, 32, Some(12), cfg.seed).unwrap();
    let (t, q, _) = set.label_means(LabelSet::MetricTranslation);
    start.start_heads_at(t, q).unwrap();
    train::recalibrate_batch_norm(gpu(), &mut start, &set, cfg.recalibrate_pairs, cfg.micro_batch, cfg.seed).unwrap();
    assert_eq!(values_of_buffers(&mut start), values_of_buffers(&mut fitted), "other batch-norm statistics");
    assert_ne!(values(&mut start, "q_head."), values(&mut fitted, "q_head."), "the heads were not fitted");
    let loss = |m: &RelMobNet| train::evaluate(gpu(), m, &set, LabelSet::MetricTranslation).unwrap().1;
    let (start_loss, fitted_loss) = (loss(&start), loss(&fitted));
    assert!(fitted_loss < start_loss, "training-pair loss {start_loss} at the start, {fitted_loss} fitted");
    let _ = std::fs::remove_dir_all(&dir);

    let mut paper = tiny_config("frozen-paper", Schedule::FrozenBackbone, 1, 1);
    paper.departures = Departures::default();
    let dir = run_dir(&paper.name);
    let err = train::train(gpu(), &paper, &dir, false, &mut Progress::new(true)).unwrap_err().to_string();
    assert!(err.contains("frozen-backbone schedule"), "{err}");
    assert!(!dir.exists(), "a refused run left {}", dir.display());
}
