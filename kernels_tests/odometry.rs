//! Odometry: composing true relative poses reproduces the trajectory, the alignments and the
//! TUM benchmark's figures against hand-computed values, TUM files round-trip, and the
//! command's output on a tiny scene agrees with the model's own pair predictions.

use glam::{DQuat, DVec3};
use relmobnet::odometry::metrics::{self, AlignmentKind, Spread, WorldPose};
use relmobnet::odometry::{self, tum};
use relmobnet::pose::{self, CameraPose};

use crate::common::*;

fn random_walk(rng: &mut relmobnet::rng::Rng, n: usize) -> Vec<CameraPose> {
    let mut c = DVec3::new(3.0, -2.0, 1.6);
    (0..n)
        .map(|_| {
            c += DVec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-0.1, 0.1));
            let axis = DVec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 1.0).normalize();
            CameraPose::new(c, DQuat::from_axis_angle(axis, rng.range(-3.0, 3.0)))
        })
        .collect()
}

#[test]
fn composing_the_true_relative_poses_reproduces_the_trajectory() {
    let mut rng = rng("odometry_compose");
    let truth = random_walk(&mut rng, 40);
    let steps: Vec<_> = truth.windows(2).map(|w| pose::relative(&w[0], &w[1])).collect();
    let chained = odometry::compose_chain(truth[0], &steps);
    assert_eq!(chained.len(), truth.len());
    // f64 throughout: 40 compositions of centres ~10 m accumulate ~1e-14 m of rounding, so
    // 1e-9 m (the bar) and 1e-6° leave room only for a wrong formula.
    for (i, (a, b)) in chained.iter().zip(&truth).enumerate() {
        assert!((a.centre - b.centre).length() < 1e-9, "pose {i}: centre {} vs {}", a.centre, b.centre);
        let angle = pose::rotation_error_deg(pose::wxyz(a.rotation), pose::wxyz(b.rotation));
        assert!(angle < 1e-6, "pose {i}: rotation off by {angle}°");
    }
}

fn similarity(x: DVec3) -> DVec3 {
    2.5 * (DQuat::from_axis_angle(DVec3::new(1.0, 2.0, 3.0).normalize(), 1.1) * x) + DVec3::new(4.0, -1.0, 7.0)
}

#[test]
fn a_trajectory_aligned_with_its_transformed_self_has_no_error() {
    let mut rng = rng("odometry_align");
    let truth = metrics_poses(&random_walk(&mut rng, 12));
    let moved: Vec<WorldPose> = truth.iter().map(|p| WorldPose { centre: similarity(p.centre), ..*p }).collect();
    // The Jacobi sweeps converge to ~1e-15 relative: 1e-9 m on positions of ~10 m is rounding.
    let sim = metrics::ate(&moved, &truth, AlignmentKind::Similarity).unwrap();
    assert!(Spread::of(&sim).rmse < 1e-9, "similarity ATE {:?}", Spread::of(&sim));
    let a = metrics::align(
        &moved.iter().map(|p| p.centre).collect::<Vec<_>>(),
        &truth.iter().map(|p| p.centre).collect::<Vec<_>>(),
        AlignmentKind::Similarity,
    )
    .unwrap();
    assert!((a.scale - 0.4).abs() < 1e-12, "the scale undoes 2.5: {}", a.scale);
    // Rigid alignment cannot undo a scale: its error is what the scale leaves.
    let rigid = metrics::ate(&moved, &truth, AlignmentKind::Rigid).unwrap();
    assert!(Spread::of(&rigid).rmse > 0.1, "rigid ATE of a scaled copy {:?}", Spread::of(&rigid));
    let turned: Vec<WorldPose> = truth
        .iter()
        .map(|p| WorldPose { centre: (similarity(p.centre) - DVec3::new(4.0, -1.0, 7.0)) / 2.5, ..*p })
        .collect();
    let rigid = metrics::ate(&turned, &truth, AlignmentKind::Rigid).unwrap();
    assert!(Spread::of(&rigid).rmse < 1e-9, "rigid ATE of a rotated copy {:?}", Spread::of(&rigid));
}

fn metrics_poses(p: &[CameraPose]) -> Vec<WorldPose> {
    odometry::world_poses(p)
}

fn at(x: f64, y: f64, yaw_deg: f64) -> WorldPose {
    WorldPose { rotation: DQuat::from_rotation_z(yaw_deg.to_radians()), centre: DVec3::new(x, y, 0.0) }
}

#[test]
fn the_figures_match_hand_computed_values() {
    // Truth walks 0 → 1 → 2 along x; the estimate's last step goes 1 sideways and turns 10°:
    // step errors 0 and (0, 1, 0) with 10°, so RPE t RMSE √½, median ½, rotation 0 and 10°.
    let truth = [at(0.0, 0.0, 0.0), at(1.0, 0.0, 0.0), at(2.0, 0.0, 0.0)];
    let estimate = [at(0.0, 0.0, 0.0), at(1.0, 0.0, 0.0), at(2.0, 1.0, 10.0)];
    let (t, r) = metrics::rpe(&estimate, &truth).unwrap();
    assert!((t[0]).abs() < 1e-12 && (t[1] - 1.0).abs() < 1e-12, "{t:?}");
    assert!(r[0].abs() < 1e-9 && (r[1] - 10.0).abs() < 1e-9, "{r:?}");
    let s = Spread::of(&t);
    assert!((s.rmse - 0.5f64.sqrt()).abs() < 1e-12 && (s.median - 0.5).abs() < 1e-12, "{s:?}");
    // Drift: 1 m off after a 2 m path.
    assert!((metrics::final_drift(&estimate, &truth) - 0.5).abs() < 1e-12);
    // A square twice its size: the similarity undoes it, the best rigid fit is the identity
    // (by symmetry) and leaves each corner √2 from its true place.
    let square = [at(1.0, 1.0, 0.0), at(-1.0, 1.0, 0.0), at(-1.0, -1.0, 0.0), at(1.0, -1.0, 0.0)];
    let doubled: Vec<WorldPose> = square.iter().map(|p| WorldPose { centre: 2.0 * p.centre, ..*p }).collect();
    let rigid = Spread::of(&metrics::ate(&doubled, &square, AlignmentKind::Rigid).unwrap());
    assert!((rigid.rmse - 2f64.sqrt()).abs() < 1e-9, "{rigid:?}");
    assert!(Spread::of(&metrics::ate(&doubled, &square, AlignmentKind::Similarity).unwrap()).rmse < 1e-9);
    // An estimate that never moves (every step failed) is best put at the truth's centroid:
    // each pose then errs by its distance from it (½ for two poses 1 apart).
    let still = [at(5.0, 5.0, 0.0), at(5.0, 5.0, 0.0)];
    for kind in [AlignmentKind::Similarity, AlignmentKind::Rigid] {
        let e = metrics::ate(&still, &truth[..2], kind).unwrap();
        assert!(e.iter().all(|v| (v - 0.5).abs() < 1e-12), "{kind:?}: {e:?}");
    }
}

#[test]
fn tum_files_round_trip_and_bad_lines_name_their_line() {
    let mut rng = rng("odometry_tum");
    let poses: Vec<tum::Stamped> = metrics_poses(&random_walk(&mut rng, 9))
        .into_iter()
        .enumerate()
        .map(|(i, pose)| tum::Stamped { time: 6.0 * i as f64, pose })
        .collect();
    let path = std::path::Path::new("walk.tum");
    let text = tum::format("a walk\nof nine poses", &poses);
    assert!(text.starts_with("# a walk\n# of nine poses\n"), "{text}");
    assert_eq!(tum::parse(path, &text).unwrap(), poses, "not bit for bit");
    for (bad, needle) in [
        ("0 1 2 3 0 0 0\n", "line 1: 7 values"),
        ("# c\n0 1 2 x 0 0 0 1\n", "line 2: \"x\""),
        ("0 1 2 3 0 0 0 2\n", "norm"),
    ] {
        let e = tum::parse(path, bad).unwrap_err().to_string();
        assert!(e.contains("walk.tum") && e.contains(needle), "{e}");
    }
}

/// The model alone along `seqs` of `scene` at a step of `step` frames, height 32, in metres.
fn walking<'a>(
    scene: &'a relmobnet::data::cambridge::Scene,
    seqs: &'a [String],
    step: usize,
) -> relmobnet::odometry::report::Walking<'a> {
    relmobnet::odometry::report::Walking { scene, sequences: seqs, step, height: 32, classical: None, units: "m" }
}

#[test]
fn the_command_chains_the_models_own_pair_predictions() {
    let scene = relmobnet::data::cambridge::Scene::open(crate::train::tiny_scene(), Default::default()).unwrap();
    let model = relmobnet::nn::RelMobNet::new(gpu(), 5).unwrap();
    let out = std::env::temp_dir().join(format!("relmobnet-odometry-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let (_, rows) =
        relmobnet::odometry::report::odometry_report(gpu(), &[("model", &model)], &walking(&scene, &[], 6), &out)
            .unwrap();
    let chain = &odometry::chains(&scene, &[], 6).unwrap().chains[0];
    assert_eq!(chain.positions, vec![0, 6, 12, 18, 24]);
    let read = |who: &str| tum::read(&out.join(format!("{}_{who}.tum", chain.sequence))).unwrap();
    let (truth, estimate) = (read("truth"), read("model"));
    // The truth file holds the labels of frames 0, 6, …; the model's, its predictions of each
    // step (through `predict`, one pair at a time) composed from the true first pose.
    let mut expected = vec![scene.test[chain.frames[0]].pose];
    for (i, w) in chain.frames.windows(2).enumerate() {
        assert_eq!(truth[i + 1].time, chain.positions[i + 1] as f64);
        let label = WorldPose::of(&scene.test[w[1]].pose);
        assert!((truth[i + 1].pose.centre - label.centre).length() < 1e-12);
        let path = |f: usize| scene.root.join(&scene.test[f].name);
        let p = relmobnet::inference::predict_files(gpu(), &model, &path(w[0]), &path(w[1]), 32).unwrap();
        let rel = pose::RelPose {
            translation: DVec3::from(p.translation),
            rotation: pose::quat_wxyz(p.rotation[0], p.rotation[1], p.rotation[2], p.rotation[3]),
        };
        expected.push(pose::compose(expected.last().unwrap(), &rel));
    }
    // The command evaluates pairs in batches from cached per-image features, `predict` one pair
    // at a time: the same f32 network with another summation order (~1e-6 relative), composed
    // over four steps; 1e-4 relative still catches a wrong or reordered pair (metres off).
    for (i, (e, got)) in expected.iter().zip(&estimate).enumerate() {
        let d = (e.centre - got.pose.centre).length();
        assert!(d < 1e-4 * (1.0 + e.centre.length()), "pose {i}: {} vs {} (off by {d})", e.centre, got.pose.centre);
    }
    // The table's figures are those of the files.
    let (t, _) = metrics::rpe(
        &estimate.iter().map(|s| s.pose).collect::<Vec<_>>(),
        &truth.iter().map(|s| s.pose).collect::<Vec<_>>(),
    )
    .unwrap();
    // The TUM files round-trip bit for bit, so the figures recomputed from them are the table's;
    // 1e-6 relative is the check script's bound against evo.
    let row = rows.iter().find(|r| r.sequence == chain.sequence).unwrap();
    assert!((row.rpe_translation.rmse - Spread::of(&t).rmse).abs() < 1e-6 * (1.0 + Spread::of(&t).rmse), "{row:?}");
    assert_eq!(rows.last().unwrap().sequence, "all");
    for f in ["odometry.md", "odometry.csv", "trajectories.png", "rotation_error_along_walk.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // Bad input: an unknown sequence, a step longer than the walk; nothing is written.
    let bad = out.with_extension("bad");
    for (seqs, step, needle) in [
        (vec!["seq99".to_string()], 6, "seq99"),
        (vec![], 26, "seq3 (26 frames)"),
        (vec!["seq3".into()], 26, "has 26 frames"),
    ] {
        let e = relmobnet::odometry::report::odometry_report(
            gpu(),
            &[("model", &model)],
            &walking(&scene, &seqs, step),
            &bad,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(needle), "{e}");
        assert!(!bad.exists(), "{} written after: {e}", bad.display());
    }
    let leftovers: Vec<_> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".relmobnet-odometry"))
        .collect();
    assert!(leftovers.is_empty(), "temporary folders left: {leftovers:?}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_model_that_does_not_fit_the_scene_is_refused_naming_it() {
    use relmobnet::odometry::report::check_model_fits;
    use relmobnet::weights::CheckpointInfo;
    let scene = relmobnet::data::cambridge::Scene::open(crate::train::tiny_scene(), Default::default()).unwrap();
    let path = std::path::Path::new("stage1.safetensors");
    let stage1 = CheckpointInfo { label_set: Some("unit-translation".into()), ..Default::default() };
    let e = check_model_fits(path, &stage1, &scene).unwrap_err().to_string();
    assert!(e.contains("stage1.safetensors") && e.contains("unit translations"), "{e}");
    let other_units = CheckpointInfo { translation_units: Some("colmap".into()), ..Default::default() };
    let e = check_model_fits(path, &other_units, &scene).unwrap_err().to_string();
    assert!(e.contains("\"colmap\"") && e.contains("\"m\""), "{e}");
    let metric = CheckpointInfo {
        label_set: Some("metric-translation".into()),
        translation_units: Some("m".into()),
        ..Default::default()
    };
    assert_eq!(check_model_fits(path, &metric, &scene).unwrap(), "m");
}
