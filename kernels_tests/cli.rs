//! The `relmobnet` binary: `predict` on two image files with a checkpoint, and its errors.

use std::process::Command;

use relmobnet::nn::RelMobNet;
use relmobnet::weights::{self, CheckpointInfo};

use crate::common::*;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_relmobnet"))
}

fn write_png(path: &std::path::Path, w: u32, h: u32, seed: u8) {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 7 + seed as u32) as u8, (y * 5) as u8, ((x + y) * 3) as u8])
    });
    img.save(path).unwrap();
}

#[test]
fn predict_prints_a_unit_quaternion_and_reports_bad_input() {
    let dir = std::env::temp_dir().join(format!("relmobnet-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = dir.join("model.safetensors");
    let mut model = RelMobNet::new(gpu(), 3).unwrap();
    weights::save(
        &mut model,
        &ckpt,
        &CheckpointInfo { input_height: Some(48), translation_units: Some("m".into()), ..Default::default() },
    )
    .unwrap();
    let (a, b) = (dir.join("a.png"), dir.join("b.png"));
    write_png(&a, 96, 54, 0);
    write_png(&b, 96, 54, 40);

    let out = bin().args(["predict", "--json", "--weights"]).arg(&ckpt).arg(&a).arg(&b).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let nums: Vec<f64> = text
        .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e'))
        .filter(|s| !s.is_empty() && s.parse::<f64>().is_ok())
        .map(|s| s.parse().unwrap())
        .collect();
    assert!(text.starts_with("{\"translation\":[") && text.contains("\"rotation\":["), "{text}");
    assert_eq!(nums.len(), 7, "{text}");
    let qn: f64 = nums[3..].iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!((qn - 1.0).abs() < 1e-6 && nums[3] >= 0.0, "rotation is a unit quaternion with w ≥ 0: {text}");

    let fails = |args: &[&std::ffi::OsStr], needle: &str| {
        let out = bin().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success() && err.contains(needle), "expected an error naming {needle:?}, got: {err}");
        assert!(!err.contains("panicked"), "{err}");
    };
    let s = |p: &std::path::Path| p.as_os_str().to_owned();
    let predict = std::ffi::OsString::from("predict");
    let wflag = std::ffi::OsString::from("--weights");
    fails(&[&predict, &wflag, &s(&ckpt), &s(&a), &s(&dir.join("missing.png"))], "missing.png");
    std::fs::write(dir.join("text.png"), "not an image").unwrap();
    fails(&[&predict, &wflag, &s(&ckpt), &s(&a), &s(&dir.join("text.png"))], "text.png");
    write_png(&dir.join("tiny.png"), 20, 20, 0);
    fails(&[&predict, &wflag, &s(&ckpt), &s(&a), &s(&dir.join("tiny.png"))], "32");
    // A weights file of another model: a bare MLP's tensors.
    let other = dir.join("other.safetensors");
    let tensors = vec![("fc.weight".to_string(), safetensors::Dtype::F32, vec![2, 2], vec![0u8; 16])];
    std::fs::write(&other, weights::serialize(&tensors, Default::default()).unwrap()).unwrap();
    fails(&[&predict, &wflag, &s(&other), &s(&a), &s(&b)], "missing");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn train_refuses_out_of_range_options_before_any_work() {
    let runs = std::env::temp_dir().join(format!("relmobnet-cli-opts-{}", std::process::id()));
    for (args, needle) in [
        (vec!["--batch", "0"], "--batch"),
        (vec!["--height", "0"], "--height"),
        (vec!["--lr=-1"], "--lr"),
        (vec!["--lr=0"], "--lr"),
        (vec!["--stage1-epochs", "0"], "epochs"),
        (vec!["--train-pairs", "0"], "pair limits"),
        (vec!["--recalibrate-pairs", "0"], "pair limits"),
        (vec!["--weights", "/nonexistent/backbone.safetensors"], "no such file"),
        (vec!["--data", "/nonexistent/scene"], "not a scene folder"),
        (vec!["--resume", "--name", "never-started"], "not a run directory"),
    ] {
        let out = bin().arg("train").args(&args).arg("--runs").arg(&runs).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success() && err.contains(needle), "{args:?}: expected {needle:?} in: {err}");
        assert!(!err.contains("panicked"), "{err}");
        // Refused before any work: nothing was trained, so no run directory holds a checkpoint.
        let trained =
            std::fs::read_dir(&runs).into_iter().flatten().flatten().any(|e| e.path().join("checkpoints").exists());
        assert!(!trained, "{args:?} was refused only after a run started");
    }
    assert!(!relmobnet::commands::train::synth_dir(96).with_extension("partial").exists());
    let _ = std::fs::remove_dir_all(&runs);
}

/// Stage-2 checkpoint tensors by name.
fn tensors_of(path: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut names: Vec<String> = st.names().into_iter().map(|n| n.to_string()).collect();
    names.sort();
    names.into_iter().map(|n| (n.clone(), st.tensor(&n).unwrap().data().to_vec())).collect()
}

#[test]
fn a_run_aborted_at_any_write_point_resumes_to_the_same_weights() {
    use std::os::unix::process::ExitStatusExt;
    let scene = crate::train::tiny_scene();
    let runs = std::env::temp_dir().join(format!("relmobnet-cli-kill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&runs);
    // 12 pairs in batches of 4: 3 steps an epoch, 3 + 1 epochs, a checkpoint after each epoch
    // and each stage's end (checkpoints 1-3: stage 1's epochs, 4: its end, 5, 6: stage 2).
    let train = |name: &str, resume: bool, fail_at: Option<String>| {
        let mut c = bin();
        c.arg("train").arg("--data").arg(scene).args([
            "--height",
            "32",
            "--batch",
            "4",
            "--train-pairs",
            "12",
            "--test-pairs",
            "6",
            // The default recipe's head fits, small: the write points come after them too. The
            // final fit too (its default 2 000 steps made each of the eleven runs a minute long).
            "--head-fit-pairs",
            "12",
            "--head-fit-steps",
            "20",
            "--final-fit-steps",
            "20",
        ]);
        c.args(["--stage1-epochs", "3", "--stage2-epochs", "1", "--schedules", "two-stage", "--name", name])
            .arg("--runs")
            .arg(&runs);
        if resume {
            c.arg("--resume");
        }
        match fail_at {
            Some(spec) => c.env(relmobnet::train::fail::FAIL_AT_ENV, spec),
            None => c.env_remove(relmobnet::train::fail::FAIL_AT_ENV),
        };
        c
    };
    let out = train("whole", false, None).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let whole = tensors_of(&runs.join("whole-two-stage/checkpoints/stage2.safetensors"));
    // The report names the recipe above its table, once.
    let results = std::fs::read_to_string(runs.join("whole-report/results.md")).unwrap();
    assert!(results.starts_with("Fine-tuning departures from the paper's procedure: heads fitted"), "{results}");
    assert_eq!(results.matches("Fine-tuning departures").count(), 1, "{results}");
    // Every write point (the steps are covered one by one in-process: train.rs), with the
    // epoch the resumed run must report having finished, and the folder of the temporary file
    // a "-temp" point leaves behind (checkpoints 1-3: stage 1's epochs, 4: its end, 5, 6: stage 2's).
    let cases = [
        ("checkpoint-temp:2", "at stage 1 after 1 epochs", Some("checkpoints")),
        ("checkpoint-renamed:2", "at stage 1 after 2 epochs", None),
        ("checkpoint-pruned:3", "at stage 1 after 3 epochs", None),
        ("stage-checkpoint-temp:1", "at stage 1 after 3 epochs", Some("checkpoints")),
        ("predictions-temp:2", "at stage 2 after 1 epochs", Some("")),
    ];
    let covered: Vec<&str> = cases.iter().map(|c| c.0.split(':').next().unwrap()).collect();
    for point in relmobnet::train::fail::POINTS.iter().filter(|p| **p != "step") {
        assert!(covered.contains(point), "crash point {point} is not covered");
    }
    let temporaries = |dir: &std::path::Path| {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|f| f.contains(".tmp"))
            .count()
    };
    for (i, &(spec, said, temp_in)) in cases.iter().enumerate() {
        let name = format!("abort{i}");
        let out = train(&name, false, Some(spec.to_string())).output().unwrap();
        assert_eq!(out.status.signal(), Some(6), "{spec}: the run was not aborted ({:?})", out.status);
        let (point, n) = spec.split_once(':').unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(&format!("aborting at {point} #{n}")), "{spec}: no abort message:\n{stderr}");
        let dir = runs.join(format!("{name}-two-stage"));
        if let Some(sub) = temp_in {
            assert_eq!(temporaries(&dir.join(sub)), 1, "{spec}: the abort left no temporary file in {sub:?}");
        }
        let out = train(&name, true, None).output().unwrap();
        let log = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{spec}: resume failed: {log}");
        assert!(log.contains(said), "{spec}: the resumed run should start {said}:\n{log}");
        let resumed = tensors_of(&dir.join("checkpoints/stage2.safetensors"));
        assert_eq!(resumed.len(), whole.len());
        for ((n, a), (_, b)) in whole.iter().zip(&resumed) {
            assert!(a == b, "{spec}: {n} differs after abort and resume");
        }
        assert_eq!(
            std::fs::read_to_string(dir.join("metrics.csv")).unwrap().lines().count(),
            5,
            "{spec}: metrics.csv has a header and the 4 epochs"
        );
        assert_eq!(
            temporaries(&dir.join("checkpoints")) + temporaries(&dir),
            0,
            "{spec}: a temporary file left behind"
        );
    }
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn unwritable_output_locations_are_errors_naming_the_path() {
    let scene = crate::train::tiny_scene();
    let dir = std::env::temp_dir().join(format!("relmobnet-cli-unwritable-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("a-file");
    std::fs::write(&file, "not a folder").unwrap();
    // Below a regular file and inside /proc: unwritable even for root, unlike a chmod.
    for runs in [file.join("runs"), std::path::PathBuf::from("/proc/relmobnet-runs")] {
        let out = bin()
            .args(["train", "--data"])
            .arg(scene)
            .args(["--height", "32", "--batch", "4", "--train-pairs", "8", "--test-pairs", "4"])
            .args(["--head-fit-pairs", "8", "--head-fit-steps", "10"])
            .args(["--stage1-epochs", "1", "--stage2-epochs", "1", "--schedules", "two-stage", "--runs"])
            .arg(&runs)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success(), "{}: {err}", runs.display());
        assert!(err.contains(&runs.display().to_string()) && !err.contains("panicked"), "{err}");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn pretrain_renders_other_squares_runs_both_phases_and_writes_a_backbone_with_its_recipe() {
    let root = std::env::temp_dir().join(format!("relmobnet-pretrain-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let out = root.join("backbone.safetensors");
    let refused = bin().args(["pretrain", "--worlds", "0,1", "--out"]).arg(&out).output().unwrap();
    let err = String::from_utf8_lossy(&refused.stderr).into_owned();
    assert!(!refused.status.success() && err.contains("world 0"), "{err}");
    assert!(!out.exists() && !root.exists(), "refused before any work");
    // The recipe at toy size: one generated square, 2 turning steps, 2 + 1 walking steps.
    let args =
        ["pretrain", "--worlds", "1", "--height", "32", "--turn-steps", "2", "--walk-steps", "2", "--test-pairs", "8"];
    let pretrain = |resume: bool| {
        let mut c = bin();
        c.args(args)
            .arg("--out")
            .arg(&out)
            .arg("--scenes")
            .arg(root.join("scenes"))
            .arg("--runs")
            .arg(root.join("runs"));
        if resume {
            c.arg("--resume");
        }
        let run = c.output().unwrap();
        let log = String::from_utf8_lossy(&run.stdout).into_owned() + &String::from_utf8_lossy(&run.stderr);
        (run.status.success(), log)
    };
    let (ok, log) = pretrain(false);
    assert!(ok, "{log}");
    for scene in ["turn1-56x32", "walk1-56x32"] {
        assert!(root.join("scenes").join(scene).join("dataset_test.txt").is_file(), "{scene} rendered: {log}");
    }
    // Phase 1 is stage 1 alone; phase 2 starts from phase 1's backbone and runs both stages.
    let runs = root.join("runs");
    assert!(runs.join("pretrain-turn/checkpoints/stage1.safetensors").is_file(), "{log}");
    assert!(!runs.join("pretrain-turn/checkpoints/stage2.safetensors").exists());
    assert!(runs.join("pretrain-walk/checkpoints/stage2.safetensors").is_file(), "{log}");
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(runs.join("pretrain-walk/config.json")).unwrap()).unwrap();
    assert!(cfg["weights"].as_str().unwrap().ends_with("pretrain-turn/backbone.safetensors"), "{cfg}");
    assert_eq!(cfg["scenes"].as_array().unwrap().len(), 2, "walks and turns: {cfg}");
    assert!(!weights::has_heads(&out).unwrap(), "a backbone");
    let meta = relmobnet::weights::pretraining::pretraining_metadata(&out).unwrap();
    // The same contract as the shipped backbone's (kernels_tests/weights.rs).
    relmobnet::weights::pretraining::check_backbone_metadata(&meta).unwrap_or_else(|e| panic!("{e}: {meta:?}"));
    assert!(meta["relmobnet.pretraining.data"].starts_with("worlds 1:"), "{meta:?}");
    assert!(meta["relmobnet.pretraining.command"].contains("--turn-steps 2 --walk-steps 2"), "{meta:?}");
    let mut m = RelMobNet::new(gpu(), 1).unwrap();
    let report = weights::load(gpu(), &mut m, &out, weights::LoadScope::Backbone).unwrap();
    assert!(report.loaded > 0 && report.converted > 0, "stored as f16: {report:?}");
    // --resume on the finished recipe: both phases resume at their end, no step runs again,
    // and the backbone written again is the same tensors.
    let first = tensors_of(&out);
    let (ok, log) = pretrain(true);
    assert!(ok, "{log}");
    assert_eq!(log.matches("resuming").count(), 2, "both phases resumed:\n{log}");
    assert!(!log.contains("  step "), "a finished phase took steps again:\n{log}");
    assert!(first == tensors_of(&out), "the resumed recipe wrote another backbone");
    std::fs::remove_dir_all(&root).unwrap();
}
