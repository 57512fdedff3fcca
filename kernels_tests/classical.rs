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
    use relmobnet::classical::{self, ClassicalOptions, ClassicalResult, Outcome, Robust};

    fn gray(world: &World, p: &CameraPose, w: usize, h: usize) -> image::GrayImage {
        image::DynamicImage::ImageRgb8(render_rgb(world, p, w, h)).to_luma8()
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
            assert!(e.inliers >= 12 && e.inliers <= e.matches, "{e:?}");
            assert!((e.direction.length() - 1.0).abs() < 1e-9 && (e.rotation.length() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn unrelated_images_are_failures_not_poses() {
        let mut rng = Rng::new(11);
        let (home, other) = (World::square(), World::generated(3));
        let a = gray(&home, &walk(&home, &mut rng, 2)[0], 480, 270);
        let b = gray(&other, &walk(&other, &mut rng, 2)[0], 480, 270);
        let noise = image::GrayImage::from_fn(480, 270, |x, y| image::Luma([((x * 7919 + y * 104_729) % 251) as u8]));
        for (what, img) in [("another square", &b), ("noise", &noise)] {
            match estimate(&a, img, &Default::default()) {
                Outcome::Failed { reason, .. } => println!("{what}: {reason}"),
                Outcome::Solved(e) => panic!("an image of {what} gave a pose: {e:?}"),
            }
        }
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

fn panels(path: &Path, w: u32, h: u32) -> Vec<image::RgbImage> {
    let fig = image::open(path).unwrap().to_rgb8();
    let strip = fig.height() - h;
    assert_eq!(fig.width(), 4 * w + 3 * 8, "four panels of {w} px and three gaps");
    assert!((12..=24).contains(&strip), "a caption strip above the panels");
    (0..4).map(|i| image::imageops::crop_imm(&fig, i * (w + 8), strip, w, h).to_image()).collect()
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
    let p = panels(&fig, w, h);
    assert_ne!(p[0], image::open(&p1).unwrap().to_rgb8(), "keypoints drawn on image 1");
    for (i, name) in [(1, "ground truth"), (2, "classical"), (3, "model")] {
        assert_ne!(p[i], image2, "{name}: lines drawn on image 2");
    }
    assert!(p[1] != p[2] && p[2] != p[3] && p[1] != p[3], "each pose draws its own lines");
    // Without a classical pose the third panel is image 2 dimmed, with no lines.
    relmobnet::epipolar::figure(&fig, &p1, &p2, &truth, Err("failed"), &model, 10).unwrap();
    let dimmed: Vec<u8> = image2.as_raw().iter().map(|v| 128 + v / 2).collect();
    assert_eq!(panels(&fig, w, h)[2].as_raw(), &dimmed);
    std::fs::remove_dir_all(&dir).unwrap();
}
