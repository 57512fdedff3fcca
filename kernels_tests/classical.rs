//! The classical SIFT + LMedS baseline and the four-panel epipolar figure. The estimator's
//! tests need the `classical` feature (OpenCV); the figure's and the build-without-it tests
//! run in every build.

use std::path::Path;

use relmobnet::data::synth::{walk, World};
use relmobnet::pose::{self, CameraPose};
use relmobnet::rng::Rng;

fn render_rgb(world: &World, p: &CameraPose, w: usize, h: usize) -> image::RgbImage {
    image::RgbImage::from_raw(w as u32, h as u32, world.render(p, w, h, 2)).unwrap()
}

#[cfg(feature = "classical")]
mod estimator {
    use super::*;
    use relmobnet::classical::{self, ClassicalOptions, ClassicalResult, Gates, Outcome, Robust};

    fn gray(world: &World, p: &CameraPose, w: usize, h: usize) -> image::GrayImage {
        classical::gray_like_opencv(&render_rgb(world, p, w, h))
    }

    fn gated() -> ClassicalOptions {
        ClassicalOptions { gates: Some(Gates::STRICT), ..Default::default() }
    }

    fn estimate(a: &image::GrayImage, b: &image::GrayImage, options: &ClassicalOptions) -> Outcome {
        classical::estimate_pair(a, b, &classical::intrinsics_for(a), options).unwrap()
    }

    fn median(mut v: Vec<f64>) -> f64 {
        relmobnet::eval::median(&mut v)
    }

    /// Pairs of the built-in square at 480×270 (exact intrinsics: the renderer's), frames 2
    /// and 4 apart along six walks (a median true rotation of 4.3°, 1–3 m apart).
    fn rendered_pairs() -> Vec<(image::GrayImage, image::GrayImage, pose::RelPose)> {
        let world = World::square();
        let mut rng = Rng::new(9);
        let mut pairs = Vec::new();
        for _ in 0..6 {
            let poses = walk(&world, &mut rng, 5);
            let first = gray(&world, &poses[0], 480, 270);
            for gap in [2, 4] {
                pairs.push((
                    first.clone(),
                    gray(&world, &poses[gap], 480, 270),
                    pose::relative(&poses[0], &poses[gap]),
                ));
            }
        }
        pairs
    }

    /// Pairs that turn by 22–30° about the vertical while the camera moves 1–2 m, at 480×270:
    /// there a translation reported in the wrong camera's frame errs by about the rotation.
    fn turning_pairs() -> Vec<(image::GrayImage, image::GrayImage, pose::RelPose)> {
        let world = World::square();
        let mut rng = Rng::new(21);
        (0..6)
            .map(|i| {
                let start = walk(&world, &mut rng, 1)[0];
                let turn = (22.0 + 1.6 * i as f64).to_radians() * if i % 2 == 0 { 1.0 } else { -1.0 };
                // World-to-camera R: the camera's axes are its rows; turning them about world z
                // by `turn` is R · Rz(turn)ᵀ.
                let rotation = start.rotation * glam::DQuat::from_rotation_z(-turn);
                // Forward and sideways (away from the turn): a direction with parallax, not the
                // epipole at the image centre that pure forward motion gives.
                let (forward, right) = (rotation.inverse() * glam::DVec3::Z, rotation.inverse() * glam::DVec3::X);
                let side = if turn > 0.0 { -1.0 } else { 1.0 };
                let centre = start.centre + forward * (0.8 + 0.1 * i as f64) + right * (side * 1.2);
                let end = CameraPose::new(centre, rotation);
                (gray(&world, &start, 480, 270), gray(&world, &end, 480, 270), pose::relative(&start, &end))
            })
            .collect()
    }

    #[test]
    fn directions_are_in_the_second_cameras_frame() {
        // Turning pairs: the solved pairs' median direction error must be under half their
        // median true rotation; a direction expressed in the first camera's frame instead errs
        // by about the whole rotation (checked on the truth itself below).
        let pairs = turning_pairs();
        let (mut solved, mut errors) = (0, Vec::new());
        for (a, b, truth) in &pairs {
            let angle = pose::rotation_error_deg(pose::wxyz(truth.rotation), [1.0, 0.0, 0.0, 0.0]);
            let other_frame = truth.rotation.inverse() * truth.translation;
            let wrong = pose::direction_error_deg(other_frame.to_array(), truth.translation.to_array());
            assert!(angle > 20.0 && wrong > 0.75 * angle, "the pair must tell the frames apart: {angle}°, {wrong}°");
            let r = ClassicalResult::new("s", "a", "b", *truth, estimate(a, b, &Default::default()));
            if r.solved().is_some() {
                solved += 1;
                println!(
                    "rotation {angle:.1}°: errors R {:.2}°, direction {:.2}°",
                    r.r_error_deg, r.direction_error_deg
                );
                errors.push((angle, r.r_error_deg, r.direction_error_deg));
            }
        }
        // Medians: LMedS takes a wrong decomposition on some façade-dominated pairs (seen: 82°
        // and 40° direction errors on two of six), which a per-pair bound would turn into a
        // test of the scene rather than of the frame.
        let rotation = median(errors.iter().map(|e| e.0).collect());
        let (r, d) = (median(errors.iter().map(|e| e.1).collect()), median(errors.iter().map(|e| e.2).collect()));
        assert!(d < 0.5 * rotation, "median direction error {d}° at a median rotation of {rotation}°");
        assert!(r < 0.25 * rotation, "median rotation error {r}° at a median rotation of {rotation}°");
        assert!(solved >= 4, "solved only {solved} of {} turning pairs", pairs.len());
    }

    #[test]
    fn sift_lmeds_recovers_the_pose_of_rendered_pairs() {
        let pairs = rendered_pairs();
        let results: Vec<ClassicalResult> = pairs
            .iter()
            .map(|(a, b, truth)| ClassicalResult::new("s", "a", "b", *truth, estimate(a, b, &Default::default())))
            .collect();
        let solved: Vec<&ClassicalResult> = results.iter().filter(|r| r.solved().is_some()).collect();
        let true_rotation: Vec<f64> =
            pairs.iter().map(|p| pose::rotation_error_deg(pose::wxyz(p.2.rotation), [1.0, 0.0, 0.0, 0.0])).collect();
        let (r, d) = (
            median(solved.iter().map(|r| r.r_error_deg).collect()),
            median(solved.iter().map(|r| r.direction_error_deg).collect()),
        );
        println!("solved {}/{}, median rotation error {r:.2}°, direction {d:.2}°", solved.len(), results.len());
        // At 480 px the focal length is 401 px: SIFT's sub-pixel keypoints put each ray within
        // ~0.1°, and dozens of inliers pin most rotations to a few tenths of a degree (median
        // 0.4° here, 0.4–1.2° over three walk seeds); pairs dominated by one façade plane can
        // take a wrong decomposition (seen: 16°), hence the median. 2° and 15° leave room
        // above what was measured, while a transposed rotation errs by twice the true rotation
        // (median of these pairs over 4°, checked below) and a flipped translation by 180°.
        assert!(median(true_rotation) > 4.0, "the pairs must rotate enough for the bound to mean something");
        assert!(solved.len() >= 9, "solved only {} of {} rendered pairs", solved.len(), results.len());
        assert!(r < 2.0, "median rotation error {r}° over the solved pairs");
        assert!(d < 15.0, "median direction error {d}° over the solved pairs");
        for s in &solved {
            let e = s.solved().unwrap();
            assert!(e.matches >= 5 && e.inliers >= 1 && e.inliers <= e.matches, "{e:?}");
            assert!((e.direction.length() - 1.0).abs() < 1e-9 && (e.rotation.length() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn the_gates_fail_unrelated_images_and_opencvs_pipeline_does_not_gate() {
        let mut rng = Rng::new(11);
        let (home, other) = (World::square(), World::generated(3));
        let a = gray(&home, &walk(&home, &mut rng, 2)[0], 480, 270);
        let b = gray(&other, &walk(&other, &mut rng, 2)[0], 480, 270);
        let noise = image::GrayImage::from_fn(480, 270, |x, y| image::Luma([((x * 7919 + y * 104_729) % 251) as u8]));
        for (what, img) in [("another square", &b), ("noise", &noise)] {
            match estimate(&a, img, &gated()) {
                Outcome::Failed { reason, .. } => println!("gated, {what}: {reason}"),
                Outcome::Solved(e) => panic!("gated, an image of {what} gave a pose: {e:?}"),
            }
            // OpenCV's own pipeline fails a pair only below the solver's five matches (or
            // where it returns no essential matrix): chance matches give a pose.
            match estimate(&a, img, &Default::default()) {
                Outcome::Failed { reason, matches } => {
                    println!("OpenCV's, {what}: {reason}");
                    assert!(
                        matches < 5 || reason.contains("no essential matrix") || reason.contains("no pose"),
                        "{reason}"
                    );
                }
                Outcome::Solved(e) => {
                    println!("OpenCV's, {what}: a pose from {} matches, {} inliers", e.matches, e.inliers);
                    assert!(e.matches >= 5);
                }
            }
        }
        // The test must see a pair that OpenCV solves and the gates reject.
        let rejected_only_by_gates = rendered_pairs()
            .iter()
            .chain(std::iter::once(&(
                a.clone(),
                b.clone(),
                pose::RelPose { translation: glam::DVec3::X, rotation: glam::DQuat::IDENTITY },
            )))
            .filter(|(x, y, _)| {
                matches!(estimate(x, y, &Default::default()), Outcome::Solved(_))
                    && matches!(estimate(x, y, &gated()), Outcome::Failed { .. })
            })
            .count();
        assert!(rejected_only_by_gates >= 1, "no pair told OpenCV's acceptance from the gates");
        // The result of a failure counts at 180°.
        let failed = Outcome::Failed { reason: "x".into(), matches: 0 };
        let r = ClassicalResult::new(
            "s",
            "a",
            "b",
            pose::RelPose { translation: glam::DVec3::X, rotation: glam::DQuat::IDENTITY },
            failed,
        );
        assert_eq!((r.r_error_deg, r.direction_error_deg), (180.0, 180.0));
    }

    #[test]
    fn the_robust_estimator_chosen_reaches_opencv() {
        // LMedS has no inlier threshold: its estimate is the same whatever RANSAC's threshold
        // says. RANSAC's depends on it. Were the choice lost on the way to OpenCV, one of the
        // two would not hold.
        let pairs = rendered_pairs();
        let with = |method, threshold: f64, (a, b, _): &(image::GrayImage, image::GrayImage, pose::RelPose)| {
            format!(
                "{:?}",
                estimate(a, b, &ClassicalOptions { method, ransac_threshold_px: threshold, ..Default::default() })
            )
        };
        let differs = |method| pairs.iter().filter(|p| with(method, 0.05, p) != with(method, 3.0, p)).count();
        assert_eq!(differs(Robust::Lmeds), 0, "LMedS's estimates changed with RANSAC's threshold");
        assert!(differs(Robust::Ransac) >= 3, "RANSAC's estimates ignore its threshold");
        // The same seed gives the same estimate (OpenCV's sampler is seeded per pair).
        assert_eq!(with(Robust::Ransac, 1.0, &pairs[0]), with(Robust::Ransac, 1.0, &pairs[0]));
    }

    #[test]
    fn eval_adds_the_classical_row_on_the_models_pairs_and_epipolar_draws_one_of_them() {
        // A checkpoint that was never trained is enough: the paths under test are the
        // commands' own (which pairs, which rows, which files), not the model's accuracy.
        let scene = crate::train::tiny_scene();
        let dir = std::env::temp_dir().join(format!("relmobnet-eval-classical-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let checkpoint = dir.join("model.safetensors");
        let mut model = relmobnet::nn::RelMobNet::new(crate::common::gpu(), 5).unwrap();
        let info = relmobnet::weights::CheckpointInfo { input_height: Some(32), ..Default::default() };
        relmobnet::weights::save(&mut model, &checkpoint, &info).unwrap();
        let bin = || std::process::Command::new(env!("CARGO_BIN_EXE_relmobnet"));
        let out = dir.join("eval");
        let run = bin()
            .args(["eval", "--test-pairs", "6", "--classical", "--weights"])
            .arg(&checkpoint)
            .arg("--data")
            .arg(scene)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let table = std::fs::read_to_string(out.join("results.md")).unwrap();
        assert!(table.contains("| model |") && table.contains("| SIFT + LMedS (all pairs) |"), "{table}");
        // The classical rows are the model's pairs, in the same order.
        let pairs = |file: &str| -> Vec<String> {
            std::fs::read_to_string(out.join(file))
                .unwrap()
                .lines()
                .skip(1)
                .map(|l| l.split(',').take(3).collect::<Vec<_>>().join(","))
                .collect()
        };
        let (model_pairs, classical_pairs) = (pairs("predictions_model.csv"), pairs("predictions_classical.csv"));
        assert_eq!(model_pairs.len(), 6);
        assert_eq!(model_pairs, classical_pairs, "the baseline ran on the model's test pairs");
        let epipolar = |pair: usize, figure: &Path| {
            bin()
                .args(["epipolar", "--pair", &pair.to_string(), "--weights"])
                .arg(&checkpoint)
                .arg("--data")
                .arg(scene)
                .arg("--out")
                .arg(figure)
                .output()
                .unwrap()
        };
        let figure = dir.join("epipolar.png");
        let run = epipolar(2, &figure);
        let said = String::from_utf8_lossy(&run.stdout).into_owned();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        assert!(said.contains("SIFT + LMedS") && said.contains(&figure.display().to_string()), "{said}");
        let image = image::open(&figure).unwrap();
        // Two panels a row, the scene's 64-px images scaled up 8× (to at least 480 px).
        assert_eq!(image.width(), 2 * 8 * 64 + 8, "two panels of the scene's 64-px images scaled up");
        let refused = epipolar(9999, &dir.join("none.png"));
        let err = String::from_utf8_lossy(&refused.stderr);
        assert!(!refused.status.success() && err.contains("--pair 9999"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_classical_command_writes_its_table() {
        let scene = crate::train::tiny_scene();
        let out = std::env::temp_dir().join(format!("relmobnet-classical-{}", std::process::id()));
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_relmobnet"))
            .args(["classical", "--test-pairs", "5", "--method", "ransac", "--data"])
            .arg(scene)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&run.stdout);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        assert!(text.contains("SIFT + RANSAC on 5 test pairs"), "{text}");
        let csv = std::fs::read_to_string(out.join("predictions_classical.csv")).unwrap();
        assert_eq!(csv.lines().count(), 6, "a header and one line per pair:\n{csv}");
        assert!(out.join("classical.md").is_file() && out.join("classical.csv").is_file());
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn grey_levels_are_opencvs() {
    // OpenCV 4.6's cvtColor(RGB2GRAY) on every cube corner and edge level and 4 096 random
    // colours (tools/make_gray_fixture.py): exact, integer for integer.
    let bytes =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("kernels_tests/fixtures/gray_opencv.bin")).unwrap();
    let n = bytes.len() / 4;
    assert!(n > 4000 && bytes.len() == 4 * n);
    let rgb = image::RgbImage::from_raw(n as u32, 1, bytes[..3 * n].to_vec()).unwrap();
    let ours = relmobnet::classical::gray_like_opencv(&rgb);
    let theirs = &bytes[3 * n..];
    let wrong: Vec<usize> = (0..n).filter(|&i| ours.as_raw()[i] != theirs[i]).collect();
    assert!(
        wrong.is_empty(),
        "{} of {n} grey levels differ, first at {:?}",
        wrong.len(),
        wrong.first().map(|&i| &bytes[3 * i..3 * i + 3])
    );
    // The check tells the weightings apart: the `image` crate's Rec. 709 grey differs.
    let rec709 = image::DynamicImage::ImageRgb8(rgb).to_luma8();
    assert!(rec709.as_raw().iter().zip(theirs).filter(|(a, b)| a != b).count() > n / 2);
}

#[cfg(not(feature = "classical"))]
#[test]
fn builds_without_the_baseline_say_how_to_enable_it() {
    let a = image::GrayImage::new(64, 36);
    let e = relmobnet::classical::estimate_pair(&a, &a, &relmobnet::classical::intrinsics_for(&a), &Default::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("--features classical") && e.contains("install_opencv.sh"), "{e}");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_relmobnet"))
        .args(["classical", "--data"])
        .arg(crate::train::tiny_scene())
        .output()
        .unwrap();
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("--features classical"));
}

/// The figure's four panels: two rows of two, each row under a caption strip, 8 px gaps, the
/// legend strip (22 px) at the bottom; `w` × `h` the panels' (scaled-up) size.
fn panels(path: &Path, w: u32, h: u32) -> Vec<image::RgbImage> {
    let fig = image::open(path).unwrap().to_rgb8();
    assert!(w >= relmobnet::epipolar::MIN_PANEL_WIDTH, "panels drawn {w} px wide");
    assert_eq!(fig.width(), 2 * w + 8, "two panels of {w} px and a gap a row");
    let strip = (fig.height() - 22 - 2 * (h + 8)) / 2;
    assert_eq!(fig.height(), 2 * (strip + h + 8) + 22, "two rows and the legend");
    assert!((12..=24).contains(&strip), "a caption strip above each row");
    (0..4)
        .map(|i| image::imageops::crop_imm(&fig, (i % 2) * (w + 8), (i / 2) * (strip + h + 8) + strip, w, h).to_image())
        .collect()
}

#[test]
fn the_epipolar_figure_has_four_panels() {
    let dir = std::env::temp_dir().join(format!("relmobnet-epipolar-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let world = World::square();
    let poses = walk(&world, &mut Rng::new(3), 4);
    let (w, h) = (160u32, 90u32);
    let (p1, p2) = (dir.join("a.png"), dir.join("b.png"));
    render_rgb(&world, &poses[0], w as usize, h as usize).save(&p1).unwrap();
    let image2 = render_rgb(&world, &poses[3], w as usize, h as usize);
    image2.save(&p2).unwrap();
    let truth = pose::relative(&poses[0], &poses[3]);
    // The "classical" and the "model" poses differ from the truth and from each other.
    let turn = |deg: f64| pose::RelPose {
        translation: truth.translation,
        rotation: glam::DQuat::from_rotation_y(deg.to_radians()) * truth.rotation,
    };
    let (classical, model) = (turn(4.0), turn(-6.0));
    let fig = dir.join("fig.png");
    let corners = relmobnet::epipolar::figure(&fig, &p1, &p2, &truth, Ok(&classical), &model, 10).unwrap();
    assert!(corners.len() >= 5, "keypoints found: {}", corners.len());
    // Panels are the images scaled up by a whole factor (160 px → 480).
    let s = relmobnet::epipolar::panel_scale(w);
    assert_eq!(s, 3);
    let up = |img: &image::RgbImage| image::imageops::resize(img, w * s, h * s, image::imageops::FilterType::Triangle);
    let image2 = up(&image2);
    let p = panels(&fig, w * s, h * s);
    assert_ne!(p[0], up(&image::open(&p1).unwrap().to_rgb8()), "keypoints drawn on image 1");
    for (i, name) in [(1, "ground truth"), (2, "classical"), (3, "model")] {
        assert_ne!(p[i], image2, "{name}: lines drawn on image 2");
    }
    assert!(p[1] != p[2] && p[2] != p[3] && p[1] != p[3], "each pose draws its own lines");
    // Without a classical pose the third panel is image 2 dimmed, with no lines.
    relmobnet::epipolar::figure(&fig, &p1, &p2, &truth, Err("failed"), &model, 10).unwrap();
    let dimmed: Vec<u8> = image2.as_raw().iter().map(|v| 128 + v / 2).collect();
    assert_eq!(panels(&fig, w * s, h * s)[2].as_raw(), &dimmed);
    std::fs::remove_dir_all(&dir).unwrap();
}
