//! COLMAP import: text and binary models read back, re-referenced to the first frame, scaled,
//! and the relative labels of consecutive frames equal those computed from the original
//! poses; malformed models are clear errors.

use glam::{DQuat, DVec3};
use relmobnet::data::colmap::{self, Scale};
use relmobnet::data::synth;
use relmobnet::pose::{self, CameraPose, LabelSet};
use relmobnet::rng::Rng;

/// Poses expressed in another world (a similarity X' = a·Q·X + T), as COLMAP would have them.
fn colmap_world(poses: &[CameraPose], a: f64, q: DQuat, t: DVec3) -> Vec<([f64; 4], [f64; 3])> {
    poses
        .iter()
        .map(|p| {
            let r = p.rotation * q.conjugate();
            let c = q * p.centre * a + t;
            let tr = -(r * c);
            let w = pose::wxyz(r);
            (w, [tr.x, tr.y, tr.z])
        })
        .collect()
}

fn write_text_model(dir: &std::path::Path, poses: &[([f64; 4], [f64; 3])]) {
    std::fs::write(dir.join("cameras.txt"), "# Camera list\n1 PINHOLE 480 270 380.0 380.0 240.0 135.0\n").unwrap();
    let mut s = String::from("# Image list with two lines of data per image:\n");
    for (i, (q, t)) in poses.iter().enumerate().rev() {
        s.push_str(&format!(
            "{} {} {} {} {} {} {} {} 1 frame{:05}.png\n",
            i + 1,
            q[0],
            q[1],
            q[2],
            q[3],
            t[0],
            t[1],
            t[2],
            i + 1
        ));
        s.push_str("12.5 30.25 -1 100.0 20.0 7\n");
    }
    std::fs::write(dir.join("images.txt"), s).unwrap();
}

fn write_binary_model(dir: &std::path::Path, poses: &[([f64; 4], [f64; 3])]) {
    let mut c = Vec::new();
    c.extend(1u64.to_le_bytes());
    c.extend(1i32.to_le_bytes());
    c.extend(1i32.to_le_bytes()); // PINHOLE
    c.extend(480u64.to_le_bytes());
    c.extend(270u64.to_le_bytes());
    for v in [380.0f64, 380.0, 240.0, 135.0] {
        c.extend(v.to_le_bytes());
    }
    std::fs::write(dir.join("cameras.bin"), c).unwrap();
    let mut b = Vec::new();
    b.extend((poses.len() as u64).to_le_bytes());
    for (i, (q, t)) in poses.iter().enumerate() {
        b.extend((i as i32 + 1).to_le_bytes());
        for v in q.iter().chain(t) {
            b.extend(v.to_le_bytes());
        }
        b.extend(1i32.to_le_bytes());
        b.extend(format!("frame{:05}.png\0", i + 1).as_bytes());
        b.extend(1u64.to_le_bytes());
        b.extend(1.5f64.to_le_bytes());
        b.extend(2.5f64.to_le_bytes());
        b.extend((-1i64).to_le_bytes());
    }
    std::fs::write(dir.join("images.bin"), b).unwrap();
}

#[test]
fn imported_models_give_the_relative_labels_of_the_original_poses() {
    let dir = std::env::temp_dir().join(format!("relmobnet-colmap-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let poses = synth::walk(&synth::World::square(), &mut Rng::new(4), 9);
    let (a, q, t) = (0.37, DQuat::from_euler(glam::EulerRot::XYZ, 0.4, -1.1, 2.0), DVec3::new(3.0, -7.0, 1.5));
    let col = colmap_world(&poses, a, q, t);
    for binary in [false, true] {
        let model = dir.join(if binary { "bin" } else { "txt" });
        std::fs::create_dir_all(&model).unwrap();
        if binary {
            write_binary_model(&model, &col);
        } else {
            write_text_model(&model, &col);
        }
        let (cams, images) = colmap::read_model(&model).unwrap();
        assert_eq!(cams[0].model, "PINHOLE");
        let (images, units) =
            colmap::rereference(images, &Scale::Factor { factor: 1.0 / a, units: "m".into() }).unwrap();
        assert_eq!(units, "m");
        assert!(
            images[0].pose.centre.length() < 1e-9
                && pose::rotation_error_deg(pose::wxyz(images[0].pose.rotation), [1.0, 0.0, 0.0, 0.0]) < 1e-6,
            "first frame is the identity at the origin"
        );
        for i in 1..images.len() {
            assert_eq!(images[i].name, format!("frame{:05}.png", i + 1), "ordered by name");
            let imported = pose::relative(&images[i - 1].pose, &images[i].pose);
            let original = pose::relative(&poses[i - 1], &poses[i]);
            let (ti, qi) = LabelSet::MetricTranslation.label(&imported);
            let (to, qo) = LabelSet::MetricTranslation.label(&original);
            for (x, y) in ti.iter().chain(&qi).zip(to.iter().chain(&qo)) {
                assert!((x - y).abs() < 1e-5, "frame {i}: imported {ti:?} {qi:?} vs original {to:?} {qo:?}");
            }
        }
        // A known distance sets the same scale.
        let (_, raw) = colmap::read_model(&model).unwrap();
        let metres = (poses[0].centre - poses[5].centre).length();
        let (known, _) = colmap::rereference(
            raw,
            &Scale::KnownDistance { first: "frame00001.png".into(), second: "frame00006.png".into(), metres },
        )
        .unwrap();
        assert!((known[3].pose.centre - images[3].pose.centre).length() < 1e-9);
        // Writing the scene: images copied, both splits and their pairs.
        let imgs = dir.join("images");
        std::fs::create_dir_all(&imgs).unwrap();
        for i in 0..images.len() {
            std::fs::write(imgs.join(format!("frame{:05}.png", i + 1)), b"png").unwrap();
        }
        let out = dir.join(format!("scene_{binary}"));
        let summary = colmap::write_scene(&images, &imgs, &out, 6, "m").unwrap();
        assert_eq!((summary.train_frames, summary.test_frames), (6, 3));
        let scene = relmobnet::data::cambridge::Scene::open(&out, Default::default()).unwrap();
        let pairs = relmobnet::data::pairs::read_plain(&out.join("train_pairs.txt"), &scene.train).unwrap();
        assert_eq!(pairs.len(), 5);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn malformed_colmap_models_are_clear_errors() {
    let dir = std::env::temp_dir().join(format!("relmobnet-colmap-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let e = colmap::read_model(&dir).unwrap_err().to_string();
    assert!(e.contains("no COLMAP model"), "{e}");
    std::fs::write(dir.join("cameras.txt"), "1 PINHOLE 480 270 1 1 1 1\n").unwrap();
    std::fs::write(dir.join("images.txt"), "1 1 0 0 0 0 0 zero 1 a.png\n\n").unwrap();
    let e = colmap::read_model(&dir).unwrap_err().to_string();
    assert!(e.contains("images.txt") && e.contains("line 1") && e.contains("\"zero\""), "{e}");
    std::fs::write(dir.join("images.txt"), "1 1 0 0\n").unwrap();
    assert!(colmap::read_model(&dir).unwrap_err().to_string().contains("found 4 fields"));
    std::fs::write(dir.join("images.txt"), "1 0 0 0 0 1 2 3 1 a.png\n\n").unwrap();
    assert!(colmap::read_model(&dir).unwrap_err().to_string().contains("invalid pose"));
    std::fs::remove_file(dir.join("images.txt")).unwrap();
    // Binary: a count larger than the file, and a truncated record.
    std::fs::write(dir.join("images.bin"), 1_000_000u64.to_le_bytes()).unwrap();
    std::fs::write(dir.join("cameras.bin"), 0u64.to_le_bytes()).unwrap();
    let e = colmap::read_model(&dir).unwrap_err().to_string();
    assert!(e.contains("images.bin") && e.contains("does not fit"), "{e}");
    let mut b = 1u64.to_le_bytes().to_vec();
    b.extend([0x41u8; 70]);
    std::fs::write(dir.join("images.bin"), b).unwrap();
    let e = colmap::read_model(&dir).unwrap_err().to_string();
    assert!(e.contains("images.bin") && (e.contains("truncated") || e.contains("unterminated")), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The paper's Section 4.4 flow on a small case: frames of an "own video" (rendered), a
/// COLMAP model of them (in COLMAP's arbitrary similarity frame), `import-colmap`, a
/// checkpoint trained on the built-in scene fine-tuned on the imported scene, then `eval`.
#[test]
fn a_colmap_imported_scene_fine_tunes_a_trained_checkpoint_and_is_evaluated() {
    use std::process::Command;
    let bin = || Command::new(env!("CARGO_BIN_EXE_relmobnet"));
    let run = |cmd: &mut Command| {
        let out = cmd.output().unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success() && !text.contains("panicked"), "{cmd:?} failed:\n{text}");
        text
    };
    let dir = std::env::temp_dir().join(format!("relmobnet-colmap-flow-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (video, model) = (dir.join("video"), dir.join("sparse"));
    std::fs::create_dir_all(&video).unwrap();
    std::fs::create_dir_all(&model).unwrap();
    let poses = synth::walk(&synth::World::square(), &mut Rng::new(11), 16);
    for (i, p) in poses.iter().enumerate() {
        let pixels = synth::render(p, 64, 36, 1);
        image::RgbImage::from_raw(64, 36, pixels).unwrap().save(video.join(format!("frame{:05}.png", i + 1))).unwrap();
    }
    let a = 0.25;
    write_text_model(&model, &colmap_world(&poses, a, DQuat::from_rotation_z(0.7), DVec3::new(1.0, 2.0, -3.0)));
    let scene = dir.join("own_scene");
    run(bin()
        .args(["import-colmap", "--model"])
        .arg(&model)
        .arg("--images")
        .arg(&video)
        .arg("--out")
        .arg(&scene)
        .args(["--scale", &format!("{}", 1.0 / a)]));

    // A checkpoint trained (briefly) on the built-in renderer's scene...
    let runs = dir.join("runs");
    let common =
        // The head fits small, the final one too (its default is 2 000 steps).
        ["--height", "32", "--batch", "4", "--stage1-epochs", "1", "--stage2-epochs", "1", "--head-fit-steps", "10", "--final-fit-steps", "10"];
    run(bin()
        .args(["train", "--data"])
        .arg(crate::train::tiny_scene())
        .args(common)
        .args(["--train-pairs", "8", "--test-pairs", "4", "--schedules", "two-stage", "--name", "base", "--runs"])
        .arg(&runs));
    let base = runs.join("base-two-stage/checkpoints/stage2.safetensors");
    assert!(base.is_file());
    // ...fine-tuned on the imported scene (metric labels, one stage) and evaluated.
    let text = run(bin()
        .args(["train", "--data"])
        .arg(&scene)
        .args(common)
        .arg("--weights")
        .arg(&base)
        .args(["--schedules", "one-stage", "--name", "own", "--runs"])
        .arg(&runs));
    assert!(text.contains(&base.display().to_string()), "the fine-tuning loads the checkpoint:\n{text}");
    // Its one 5-frame test sequence is too short for odometry at 6 frames a step: the report
    // says so and the run still succeeds.
    assert!(text.contains("No odometry") && text.contains("seq1 (5 frames)"), "{text}");
    assert!(!runs.join("own-report/odometry").exists());
    let tuned = runs.join("own-one-stage/checkpoints/stageone.safetensors");
    let tuned_info = relmobnet::weights::read_info(&tuned).unwrap();
    assert_eq!(tuned_info.scenes.as_deref(), Some("own_scene"), "{tuned_info:?}");
    let out = dir.join("eval");
    let text = run(bin().arg("eval").arg("--weights").arg(&tuned).arg("--data").arg(&scene).arg("--out").arg(&out));
    assert!(text.contains("own_scene"), "{text}");
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let row = csv.lines().find(|l| l.contains("own_scene")).unwrap_or_else(|| panic!("no own_scene row in {csv}"));
    let median_t: f64 = row.split(',').nth(3).unwrap().parse().unwrap();
    assert!(median_t.is_finite() && median_t >= 0.0, "{row}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_test_split_of_an_imported_model_needs_two_images() {
    use relmobnet::data::colmap::test_split_start;
    // One registered image used to panic (clamp(1, 0)); now it is an error that says why.
    let e = test_split_start(1, 0.2).unwrap_err().to_string();
    assert!(e.contains("1 registered image") && e.contains("at least 2"), "{e}");
    assert!(test_split_start(0, 0.2).is_err());
    assert!(test_split_start(10, 0.0).is_err());
    assert_eq!(test_split_start(2, 0.9).unwrap(), 1, "one of each");
    assert_eq!(test_split_start(10, 0.2).unwrap(), 8);
}
