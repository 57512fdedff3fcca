//! WiSE-FT (train::wise): the backbone moved to w0 + α·(w − w0) toward the run's start before
//! the final head fit, the heads and statistics left to the fit and the recalibration.

use relmobnet::nn::{Module, RelMobNet, Slot};
use relmobnet::train::head_fit::HeadFitConfig;
use relmobnet::train::wise::{interpolate_backbone, starting_model};
use relmobnet::train::{self, Departures, HeadFitPlan, Progress, Schedule};
use relmobnet::weights::{self, LoadScope};

use crate::common::gpu;
use crate::train::{run_dir, tiny_config};

/// Every parameter (`params`) or buffer of a model, by name.
pub fn tensors(model: &mut RelMobNet, params: bool) -> Vec<(String, Vec<f32>)> {
    let mut out = Vec::new();
    model.visit("", &mut |name, slot| match slot {
        Slot::Param(t) if params => out.push((name, t.to_vec().unwrap())),
        Slot::Buffer(t) if !params => out.push((name, t.to_vec().unwrap())),
        _ => {}
    });
    out
}

/// α = 0.3 gives each backbone parameter w0 + 0.3·(w − w0) (computed in f64, rounded once: half
/// an f32 ulp), α = 0 the start and α = 1 the model bit for bit; heads and buffers are untouched.
#[test]
fn the_backbone_moves_to_the_interpolation_and_nothing_else_does() {
    let mut start = RelMobNet::new(gpu(), 1).unwrap();
    let w0 = tensors(&mut start, true);
    for alpha in [0.3, 0.0, 1.0] {
        let mut model = RelMobNet::new(gpu(), 2).unwrap();
        let (w, buffers) = (tensors(&mut model, true), tensors(&mut model, false));
        let moved = interpolate_backbone(&mut model, &mut start, alpha).unwrap();
        let after = tensors(&mut model, true);
        // Tensors equal at both ends (batch-norm weights and biases at their initial 1 and 0)
        // stay as they are: only the others count as moved.
        let differ = w.iter().zip(&w0).filter(|((n, a), (_, b))| n.starts_with("features.") && a != b).count();
        assert!(differ > 0);
        assert_eq!(moved, differ);
        assert_eq!(tensors(&mut model, false), buffers, "alpha {alpha}: a buffer moved");
        for (((name, now), (_, was)), (_, from)) in after.iter().zip(&w).zip(&w0) {
            if !name.starts_with("features.") {
                assert_eq!(now, was, "alpha {alpha}: {name} is not the backbone's and moved");
                continue;
            }
            for ((&v, &w), &w0) in now.iter().zip(was).zip(from) {
                let want = w0 as f64 + alpha * (w as f64 - w0 as f64);
                match alpha {
                    0.0 => assert_eq!(v.to_bits(), w0.to_bits(), "{name}: alpha 0 is not the start"),
                    1.0 => assert_eq!(v.to_bits(), w.to_bits(), "{name}: alpha 1 is not the model"),
                    _ => assert!(
                        (v as f64 - want).abs() <= 0.5 * f32::EPSILON as f64 * want.abs(),
                        "{name}: {v} vs {want}"
                    ),
                }
            }
        }
    }
}

/// A run with `wise: Some(0.0)` ends with the backbone it started from, bit for bit (the start
/// found again from the seed and `--weights`), where the same run without it ends fine-tuned.
#[test]
fn a_run_with_alpha_zero_ends_on_its_starting_backbone() {
    let mut backbones = Vec::new();
    for (name, wise) in [("wise-none", None), ("wise-zero", Some(0.0))] {
        let mut cfg = tiny_config(name, Schedule::TwoStage, 1, 1);
        cfg.departures = Departures {
            head_fit: HeadFitPlan::After,
            head_fit_config: HeadFitConfig { pairs: Some(12), steps: 20, batch: 4, lr: 1e-2 },
            wise,
            ..Departures::default()
        };
        let dir = run_dir(name);
        train::train(gpu(), &cfg, &dir, false, &mut Progress::new(true)).unwrap();
        let mut m = RelMobNet::new(gpu(), 0).unwrap();
        weights::load(gpu(), &mut m, &dir.join("checkpoints/stage2.safetensors"), LoadScope::Full).unwrap();
        let backbone: Vec<_> = tensors(&mut m, true).into_iter().filter(|(n, _)| n.starts_with("features.")).collect();
        let mut start = starting_model(gpu(), &cfg).unwrap();
        let started: Vec<_> =
            tensors(&mut start, true).into_iter().filter(|(n, _)| n.starts_with("features.")).collect();
        backbones.push((backbone, started));
        let _ = std::fs::remove_dir_all(&dir);
    }
    let (tuned, start) = &backbones[0];
    assert_ne!(tuned, start, "fine-tuning did not move the backbone: the test would prove nothing");
    let (reverted, start) = &backbones[1];
    assert_eq!(reverted, start, "alpha 0 did not give back the starting backbone");
}

/// `--wise` outside [0, 1], or without a final head fit to follow it, is refused by name.
#[test]
fn wise_needs_a_final_fit_and_an_alpha_within_0_and_1() {
    let fit = HeadFitConfig { pairs: Some(12), steps: 20, batch: 4, lr: 1e-2 };
    let cases = [
        (HeadFitPlan::After, 1.5, "within 0 and 1"),
        (HeadFitPlan::After, f64::NAN, "within 0 and 1"),
        (HeadFitPlan::Before, 0.5, "needs one"),
        (HeadFitPlan::None, 0.5, "needs one"),
    ];
    for (plan, alpha, says) in cases {
        let d = Departures { head_fit: plan, head_fit_config: fit, wise: Some(alpha), ..Departures::default() };
        let err = d.validate().unwrap_err().to_string();
        assert!(err.contains("--wise") && err.contains(says), "{plan:?} {alpha}: {err}");
    }
    let ok = Departures { head_fit: HeadFitPlan::Both, head_fit_config: fit, wise: Some(0.5), ..Departures::default() };
    ok.validate().unwrap();
    assert!(!ok.is_paper() && ok.describe().contains("WiSE-FT"), "{}", ok.describe());
}

/// The default preset moves the backbone back (α 0.5) before its final fit; `--head-fit none`
/// is the paper's procedure, WiSE-FT included; `--wise 1` is none; an explicit `--wise`
/// without a final fit is refused.
#[test]
fn the_presets_wise_goes_with_its_final_fit() {
    use relmobnet::commands::train::{HeadFitOption, Preset, RecipeOptions, DEFAULT_WISE_ALPHA};
    let default = RecipeOptions::default().departures(Preset::Default);
    assert_eq!((default.head_fit, default.wise), (HeadFitPlan::Both, Some(DEFAULT_WISE_ALPHA)));
    let none = RecipeOptions { head_fit: Some(HeadFitOption::None), ..Default::default() };
    assert!(none.departures(Preset::Default).is_paper(), "{:?}", none.departures(Preset::Default));
    let before = RecipeOptions { head_fit: Some(HeadFitOption::Before), ..Default::default() };
    assert_eq!(before.departures(Preset::Default).wise, None);
    assert_eq!(RecipeOptions { wise: Some(1.0), ..Default::default() }.departures(Preset::Default).wise, None);
    let forced = RecipeOptions { head_fit: Some(HeadFitOption::None), wise: Some(0.5), ..Default::default() };
    assert!(forced.departures(Preset::Default).validate().is_err());
    assert!(RecipeOptions::default().departures(Preset::Paper).is_paper());
}
