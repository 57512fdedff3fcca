//! Training end to end on a tiny synthetic scene: a two-stage run whose stage 2 starts from
//! stage 1's weights and whose training loss falls, and a run interrupted mid-epoch and
//! resumed that ends with exactly the weights of an uninterrupted run (training is
//! deterministic: no float atomics, fixed reduction orders).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use relmobnet::data::synth::{self, SynthConfig};
use relmobnet::nn::RelMobNet;
use relmobnet::train::{self, Departures, Progress, Schedule, TrainConfig, TrainEvent};
use relmobnet::weights::{self, LoadScope};

use crate::common::gpu;

/// A tiny scene rendered once per test binary.
pub fn tiny_scene() -> &'static Path {
    static SCENE: OnceLock<PathBuf> = OnceLock::new();
    SCENE.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("relmobnet-train-scene-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = SynthConfig {
            width: 64,
            height: 36,
            train_sequences: 2,
            test_sequences: 1,
            frames_per_sequence: 26,
            supersample: 1,
            ..Default::default()
        };
        synth::write_scene(&dir, &config).unwrap();
        dir
    })
}

pub fn tiny_config(name: &str, schedule: Schedule, stage1: usize, stage2: usize) -> TrainConfig {
    TrainConfig {
        name: name.into(),
        scenes: vec![tiny_scene().to_path_buf()],
        schedule,
        height: 32,
        batch: 4,
        micro_batch: 4,
        stage1_epochs: stage1,
        stage2_epochs: stage2,
        lr: 1e-3,
        seed: 5,
        weights: None,
        max_train_pairs: Some(12),
        max_test_pairs: Some(6),
        recalibrate_bn: true,
        recalibrate_pairs: None,
        units: "m".into(),
        departures: Departures::default(),
    }
}

pub fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("relmobnet-run-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Every parameter and buffer of a checkpoint, by name.
pub fn checkpoint_values(path: &Path) -> Vec<(String, Vec<f32>)> {
    let mut m = RelMobNet::new(gpu(), 0).unwrap();
    weights::load(gpu(), &mut m, path, LoadScope::Full).unwrap();
    let mut slots = Vec::new();
    relmobnet::nn::Module::visit(&mut m, "", &mut |n, slot| slots.push((n, slot)));
    slots
        .into_iter()
        .filter_map(|(n, slot)| match slot {
            relmobnet::nn::Slot::Param(t) | relmobnet::nn::Slot::Buffer(t) => Some((n, t.to_vec().unwrap())),
            relmobnet::nn::Slot::Counter(c) => Some((n, vec![c.load(std::sync::atomic::Ordering::Relaxed) as f32])),
        })
        .collect()
}

/// Σ|θ| over the model's parameters: a cheap fingerprint of its weights.
fn fingerprint(model: &mut RelMobNet) -> f64 {
    use relmobnet::nn::Module;
    model.parameters().iter().map(|(_, p)| p.to_vec().unwrap().iter().map(|v| v.abs() as f64).sum::<f64>()).sum()
}

/// Runs (or resumes) to the end and counts the steps this call took.
pub fn steps_of(cfg: &TrainConfig, dir: &Path, resume: bool) -> usize {
    let mut steps = 0;
    train::train_observed(gpu(), cfg, dir, resume, &mut Progress::new(true), &mut |event| {
        if let TrainEvent::StepSubmitted { steps: n } = event {
            steps = n;
        }
        Ok(())
    })
    .unwrap();
    steps
}

/// Runs (or resumes) and stops after `after` steps of this call, as a kill would.
pub fn interrupted(cfg: &TrainConfig, dir: &Path, resume: bool, after: usize) -> relmobnet::Error {
    train::train_observed(gpu(), cfg, dir, resume, &mut Progress::new(true), &mut |event| match event {
        TrainEvent::StepSubmitted { steps } if steps == after => {
            Err(relmobnet::Error::Interrupted(format!("stopped after {steps} steps")))
        }
        _ => Ok(()),
    })
    .unwrap_err()
}

#[test]
fn two_stage_training_starts_stage_two_from_stage_one_and_lowers_the_loss() {
    let cfg = tiny_config("two", Schedule::TwoStage, 4, 2);
    let dir = run_dir("two");
    // Σ|θ| of the model each stage starts from, as the run reports it.
    let mut starts = Vec::new();
    let out = train::train_observed(gpu(), &cfg, &dir, false, &mut Progress::new(true), &mut |event| {
        if let TrainEvent::StageStarting { model, .. } = event {
            starts.push(fingerprint(model));
        }
        Ok(())
    })
    .unwrap();
    let h = &out.history;
    assert_eq!(h.len(), 6, "4 + 2 epochs recorded");
    let stage1: Vec<f64> = h.iter().filter(|r| r.stage == "1").map(|r| r.train_loss).collect();
    assert!(stage1.last().unwrap() < &stage1[0], "stage-1 training loss should fall: {stage1:?}");
    // Stage 2 started from the final (recalibrated) stage-1 model.
    let mut stage1_model = RelMobNet::new(gpu(), 0).unwrap();
    weights::load(gpu(), &mut stage1_model, &dir.join("checkpoints/stage1.safetensors"), LoadScope::Full).unwrap();
    let fp = fingerprint(&mut stage1_model);
    assert_eq!(starts.len(), 2);
    assert!((starts[1] - fp).abs() <= 1e-9 * fp, "stage 2 started from {} but stage 1 ended at {fp}", starts[1]);
    assert_ne!(starts[0], fp, "stage 1 changed the weights");
    // The run directory has what a user needs.
    for f in [
        "config.json",
        "metrics.csv",
        "predictions_stage1.csv",
        "predictions_stage2.csv",
        "checkpoints/stage2.safetensors",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    // Training checkpoints after 4 + 1 and 2 + 1 saves (epochs, then each stage's end): the
    // last two are kept, the older ones removed once a newer one was in place.
    let mut kept: Vec<String> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("checkpoint-"))
        .collect();
    kept.sort();
    assert_eq!(kept, ["checkpoint-0007.safetensors", "checkpoint-0008.safetensors"]);
    let info = weights::read_info(&dir.join("checkpoints/stage2.safetensors")).unwrap();
    assert_eq!(
        (info.input_height, info.stage.as_deref(), info.translation_units.as_deref()),
        (Some(32), Some("2"), Some("m"))
    );
    let info1 = weights::read_info(&dir.join("checkpoints/stage1.safetensors")).unwrap();
    assert_eq!(info1.translation_units.as_deref(), Some("unit"));
    // Starting again in the same folder without --resume is refused.
    let e = train::train(gpu(), &cfg, &dir, false, &mut Progress::new(true)).unwrap_err().to_string();
    assert!(e.contains("not empty"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A run stopped after each of its steps in turn (as a kill after the step's submit would stop
/// it), then resumed, skips exactly the epochs it had saved and ends with the uninterrupted
/// run's weights: every step of 1 + 1 epochs of 3, the stage switch included.
#[test]
fn a_run_stopped_after_any_step_resumes_to_the_same_weights() {
    let cfg = tiny_config("every-step", Schedule::TwoStage, 1, 1);
    let whole = run_dir("every-step-whole");
    assert_eq!(steps_of(&cfg, &whole, false), 6, "1 + 1 epochs of 3 steps");
    let want = checkpoint_values(&whole.join("checkpoints/stage2.safetensors"));
    for step in 1..=6 {
        let dir = run_dir(&format!("every-step-{step}"));
        let e = interrupted(&cfg, &dir, false, step);
        assert!(matches!(e, relmobnet::Error::Interrupted(_)), "step {step}: {e}");
        // An epoch is saved after its last step's record: stopping at step 3 loses epoch 1.
        let saved_epochs = (step - 1) / 3;
        assert_eq!(steps_of(&cfg, &dir, true), 6 - 3 * saved_epochs, "stopped after step {step}");
        let got = checkpoint_values(&dir.join("checkpoints/stage2.safetensors"));
        assert_eq!(got.len(), want.len());
        for ((name, a), (_, b)) in want.iter().zip(&got) {
            assert!(a == b, "stopped after step {step}: {name} differs after resuming");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::fs::remove_dir_all(&whole);
}

#[test]
fn a_run_interrupted_mid_epoch_and_resumed_ends_with_the_same_weights() {
    let cfg = tiny_config("resume", Schedule::TwoStage, 2, 1);
    let (a, b) = (run_dir("uninterrupted"), run_dir("interrupted"));
    // 3 steps per epoch: stop in the middle of stage 1's second epoch, then again in stage 2.
    assert_eq!(steps_of(&cfg, &a, false), 9, "2 + 1 epochs of 3 steps");
    let e = interrupted(&cfg, &b, false, 5);
    assert!(matches!(e, relmobnet::Error::Interrupted(_)), "{e}");
    // Epoch 1 was saved; the resumed call stops at the last step of epoch 2, before its save.
    let e = interrupted(&cfg, &b, true, 3);
    assert!(matches!(e, relmobnet::Error::Interrupted(_)), "{e}");
    // The last call skips the saved epoch: stage 1's second epoch and stage 2, 6 steps.
    assert_eq!(steps_of(&cfg, &b, true), 6, "the resumed run redid finished work");
    let (wa, wb) = (
        checkpoint_values(&a.join("checkpoints/stage2.safetensors")),
        checkpoint_values(&b.join("checkpoints/stage2.safetensors")),
    );
    assert_eq!(wa.len(), wb.len());
    for ((na, va), (nb, vb)) in wa.iter().zip(&wb) {
        assert_eq!(na, nb);
        assert!(va == vb, "{na} differs after resuming");
    }
    // A checkpoint whose parts disagree (a state of checkpoint 7 under the name 9) is refused,
    // naming the file, not trained on.
    let ckpt = b.join("checkpoints");
    let newest = std::fs::read_dir(&ckpt)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("checkpoint-"))
        .max()
        .unwrap();
    let forged = ckpt.join("checkpoint-0009.safetensors");
    std::fs::copy(&newest, &forged).unwrap();
    let e = train::train(gpu(), &cfg, &b, true, &mut Progress::new(true)).unwrap_err().to_string();
    assert!(e.contains("disagree") && e.contains("checkpoint-0009"), "{e}");
    std::fs::remove_file(&forged).unwrap();
    // Resuming with other options is refused.
    let mut other = cfg.clone();
    other.lr = 2e-3;
    let e = train::train(gpu(), &other, &b, true, &mut Progress::new(true)).unwrap_err().to_string();
    assert!(e.contains("another configuration"), "{e}");
    std::fs::remove_dir_all(&a).unwrap();
    std::fs::remove_dir_all(&b).unwrap();
}

#[test]
fn a_full_model_that_does_not_fit_is_an_error_not_a_backbone() {
    // A file with heads is a full model: one mis-shaped head tensor must stop the run, not
    // quietly load only the backbone and start new heads.
    let dir = run_dir("bad-weights");
    std::fs::create_dir_all(&dir).unwrap();
    let mut m = RelMobNet::new(gpu(), 1).unwrap();
    let mut state = weights::state_bytes(&mut m).unwrap();
    for (n, _, s, b) in state.iter_mut() {
        if n == "q_head.2.weight" {
            *s = vec![4, 64];
            b.truncate(4 * 64 * 4);
        }
    }
    let file = dir.join("model.safetensors");
    std::fs::write(&file, weights::serialize(&state, Default::default()).unwrap()).unwrap();
    let mut cfg = tiny_config("bad-weights", Schedule::OneStage, 1, 0);
    cfg.weights = Some(file);
    let e = train::train(gpu(), &cfg, &dir.join("run"), false, &mut Progress::new(true)).unwrap_err().to_string();
    assert!(e.contains("model.safetensors") && e.contains("q_head.2.weight"), "{e}");
    assert!(!dir.join("run").exists(), "a refused run leaves no run directory");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_run_that_diverges_stops_naming_the_step_and_keeps_no_bad_checkpoint() {
    // Adam at lr 1e30 blows the weights up within a step or two: the run must stop with the
    // step, the cause and the last good checkpoint (none yet), not train on or save NaN.
    let mut cfg = tiny_config("diverge", Schedule::TwoStage, 2, 1);
    cfg.lr = 1e30;
    let dir = run_dir("diverge");
    let e = train::train(gpu(), &cfg, &dir, false, &mut Progress::new(true)).unwrap_err();
    assert!(matches!(e, relmobnet::Error::NonFinite(_)), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("stage 1 epoch 1 step"), "{msg}");
    assert!(msg.contains("non-finite"), "{msg}");
    assert!(msg.contains("none yet"), "{msg}");
    let checkpoints: Vec<_> = std::fs::read_dir(dir.join("checkpoints")).unwrap().collect();
    assert!(checkpoints.is_empty(), "nothing is saved from a diverged run: {checkpoints:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
