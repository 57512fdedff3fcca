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

#[test]
fn generated_squares_are_other_scenes_and_the_built_in_one_is_world_zero() {
    use relmobnet::data::synth::{World, SQUARE_X, SQUARE_Y};
    let square = World::square();
    assert_eq!(format!("{:?}", World::generated(0)), format!("{square:?}"), "world 0 is the built-in square");
    let a = World::generated(7);
    assert_eq!(format!("{a:?}"), format!("{:?}", World::generated(7)), "deterministic for its id");
    assert_ne!(format!("{a:?}"), format!("{:?}", World::generated(8)), "another id, another square");
    for id in 1..20 {
        let w = World::generated(id);
        // The outline stays: façades tile each side, the fountain is inside, the sun is up.
        for side in [(0u8, SQUARE_Y), (1, SQUARE_X), (0, 0.0), (1, 0.0)] {
            let mut spans: Vec<(f64, f64)> =
                w.facades.iter().filter(|f| (f.axis, f.coord) == side).map(|f| (f.from, f.to)).collect();
            spans.sort_by(|p, q| p.0.total_cmp(&q.0));
            let len = if side.0 == 0 { SQUARE_X } else { SQUARE_Y };
            assert_eq!(spans.first().unwrap().0, 0.0, "world {id}");
            assert_eq!(spans.last().unwrap().1, len, "world {id}");
            assert!(spans.windows(2).all(|s| s[0].1 == s[1].0 && s[0].0 < s[0].1), "world {id}: {spans:?}");
        }
        assert!(w.fountain_min.x > 3.0 && w.fountain_max.x < SQUARE_X - 3.0, "world {id}");
        assert!(w.fountain_min.y > 3.0 && w.fountain_max.y < SQUARE_Y - 3.0, "world {id}");
        assert!(w.sun.z > 0.3 && (w.sun.length() - 1.0).abs() < 1e-12, "world {id}");
        // Its walks keep clear of its own fountain.
        let poses = relmobnet::data::synth::walk(&w, &mut relmobnet::rng::Rng::new(id), 30);
        for p in poses {
            let c = p.centre;
            let inside =
                c.x > w.fountain_min.x && c.x < w.fountain_max.x && c.y > w.fountain_min.y && c.y < w.fountain_max.y;
            assert!(!inside, "world {id}: a walk enters the fountain at {c:?}");
        }
    }
}
