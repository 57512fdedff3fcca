//! The built-in synthetic scene: written in the Cambridge format, read back by the loader,
//! and its images agree with its poses: a known point (a façade sign) projects, with the
//! written pose and the paper's intrinsics, onto pixels of the sign's colour, and two views
//! of it satisfy the epipolar constraint with the labelled relative pose.

use glam::DVec3;
use relmobnet::data::cambridge::{ReadOptions, Scene};
use relmobnet::data::synth::{self, SynthConfig, FACADES};
use relmobnet::pose::{self, CAMBRIDGE_FOV_DEG};

#[test]
fn synthetic_scene_images_agree_with_their_poses() {
    let dir = std::env::temp_dir().join(format!("relmobnet-synth-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = SynthConfig {
        width: 160,
        height: 90,
        train_sequences: 2,
        test_sequences: 1,
        frames_per_sequence: 12,
        ..Default::default()
    };
    let (train, test) = synth::write_scene(&dir, &config).unwrap();
    let scene = Scene::open(&dir, ReadOptions { require_images: true, ..Default::default() }).unwrap();
    assert_eq!((scene.train.len(), scene.test.len()), (train.len(), test.len()));
    for (a, b) in scene.train.iter().zip(&train) {
        assert_eq!(a.name, b.name);
        assert!((a.pose.centre - b.pose.centre).length() < 1e-5, "written centre");
        assert!(pose::rotation_error_deg(pose::wxyz(a.pose.rotation), pose::wxyz(b.pose.rotation)) < 1e-3);
    }
    let k = pose::intrinsics(config.width as f64, config.height as f64, CAMBRIDGE_FOV_DEG);
    let mut hits = 0;
    let mut views: Vec<Vec<(usize, (f64, f64))>> = vec![Vec::new(); FACADES.len()];
    for (fi, frame) in scene.train.iter().chain(&scene.test).enumerate() {
        let img = image::open(scene.image_path(frame)).unwrap().to_rgb8();
        for (i, view) in views.iter_mut().enumerate() {
            let (p, color) = synth::sign_point(i);
            let Some((u, v)) = pose::project(&k, frame.pose.to_camera(p)) else { continue };
            if u < 2.0 || v < 2.0 || u > config.width as f64 - 3.0 || v > config.height as f64 - 3.0 {
                continue;
            }
            // Visible (not hidden by the fountain or another façade)?
            let (surface, hit, _) = synth::trace(frame.pose.centre, (p - frame.pose.centre).normalize());
            if surface != synth::Surface::Facade(i) || (hit - p).length() > 0.05 {
                continue;
            }
            let dist = (p - frame.pose.centre).length();
            if dist > 14.0 {
                continue; // too far: the sign is a couple of pixels and blends with its frame
            }
            let px = img.get_pixel(u as u32, v as u32);
            let got = [px[0] as f32 / 255.0, px[1] as f32 / 255.0, px[2] as f32 / 255.0];
            let err = got.iter().zip(&color).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(
                err < 0.2,
                "frame {} sign {i}: pixel ({u:.1}, {v:.1}) is {got:?}, the sign is {color:?}",
                frame.name
            );
            hits += 1;
            view.push((fi, (u, v)));
        }
    }
    assert!(hits >= 5, "the signs were seen only {hits} times");
    // Epipolar constraint between two views of the same sign, with the labelled relative pose.
    let frames: Vec<_> = scene.train.iter().chain(&scene.test).collect();
    let mut pairs_checked = 0;
    for view in &views {
        for w in view.windows(2) {
            let ((a, xa), (b, xb)) = (w[0], w[1]);
            let rel = pose::relative(&frames[a].pose, &frames[b].pose);
            let f = pose::fundamental(&rel, &k, &k);
            let l = f * DVec3::new(xa.0, xa.1, 1.0);
            let d = DVec3::new(xb.0, xb.1, 1.0).dot(l) / l.truncate().length();
            assert!(d.abs() < 0.05, "views {a} and {b}: point {d:.3} px off its epipolar line");
            pairs_checked += 1;
        }
    }
    assert!(pairs_checked >= 2, "{pairs_checked} view pairs");
    std::fs::remove_dir_all(&dir).unwrap();
}
