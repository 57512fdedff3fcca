//! Cambridge Landmarks labels, RPNet pair lists and relative-pose labels, on committed
//! excerpts of the real files (fixtures/cambridge), and the readers' errors on bad files.

use std::path::{Path, PathBuf};

use glam::DVec3;
use relmobnet::data::cambridge::{read_labels, ReadOptions, ReadReport, Scene};
use relmobnet::data::pairs;
use relmobnet::pose::{self, LabelSet};

fn fixture_scene(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("kernels_tests/fixtures/cambridge").join(name)
}

fn data_lines(path: &Path) -> usize {
    std::fs::read_to_string(path).unwrap().lines().skip(3).filter(|l| !l.trim().is_empty()).count()
}

#[test]
fn real_labels_load_and_the_camera_y_axis_points_down() {
    // The convention (world-to-camera quaternion, y down) checked on the real data: the
    // image-down axis in world coordinates is gravity, (0, 0, −1), for both scenes.
    for name in ["KingsCollege", "ShopFacade"] {
        let root = fixture_scene(name);
        let scene = Scene::open(&root, ReadOptions::default()).unwrap();
        assert_eq!(scene.train.len(), data_lines(&root.join("dataset_train.txt")));
        assert_eq!(scene.test.len(), data_lines(&root.join("dataset_test.txt")));
        for f in scene.train.iter().chain(&scene.test) {
            let down = f.pose.axis_in_world(DVec3::Y);
            assert!(down.dot(DVec3::new(0.0, 0.0, -1.0)) > 0.9, "{name} {}: down axis {down:?}", f.name);
        }
    }
}

#[test]
fn rpnet_pair_lists_load_and_labels_match_an_independent_implementation() {
    for (name, list, split) in [("KingsCollege", "validation_set.txt", "train"), ("ShopFacade", "test_set.txt", "test")]
    {
        let root = fixture_scene(name);
        let scene = Scene::open(&root, ReadOptions::default()).unwrap();
        let frames = if split == "train" { &scene.train } else { &scene.test };
        let pairs = pairs::read_rpnet(&root.join(list), name, frames).unwrap();
        assert_eq!(pairs.len(), data_lines(&root.join(list)), "{name}/{list}: one pair per line");
        // tools/relative_labels.py computed these with numpy.
        let expected = std::fs::read_to_string(root.join("relative_labels.txt")).unwrap();
        for (line, pair) in expected.lines().zip(&pairs) {
            let f: Vec<&str> = line.split_whitespace().collect();
            assert_eq!((f[0], f[1]), (frames[pair.first].name.as_str(), frames[pair.second].name.as_str()));
            let rel = pose::relative(&frames[pair.first].pose, &frames[pair.second].pose);
            let (t, q) = LabelSet::MetricTranslation.label(&rel);
            let want: Vec<f64> = f[2..].iter().map(|v| v.parse().unwrap()).collect();
            for (g, w) in t.iter().chain(&q).zip(&want) {
                assert!((*g as f64 - w).abs() < 1e-5 * (1.0 + w.abs()), "{name} {line}: {g} vs {w}");
            }
        }
    }
}

#[test]
fn generated_pairs_follow_rpnet_rule() {
    let scene = Scene::open(&fixture_scene("ShopFacade"), ReadOptions::default()).unwrap();
    let a = pairs::generate(&scene.train, 7);
    assert_eq!(a, pairs::generate(&scene.train, 7), "deterministic for a seed");
    assert_ne!(a, pairs::generate(&scene.train, 8));
    let mut sorted: Vec<usize> = (0..scene.train.len()).collect();
    sorted.sort_by(|&x, &y| scene.train[x].name.cmp(&scene.train[y].name));
    let pos: std::collections::HashMap<usize, usize> = sorted.iter().enumerate().map(|(p, &i)| (i, p)).collect();
    let mut per_image = std::collections::HashMap::new();
    for p in &a {
        assert_eq!(scene.train[p.first].sequence, scene.train[p.second].sequence);
        let gap = pos[&p.first].abs_diff(pos[&p.second]);
        assert!((pairs::MIN_GAP..=pairs::MAX_GAP).contains(&gap), "gap {gap}");
        *per_image.entry(p.first).or_insert(0) += 1;
    }
    assert!(per_image.values().all(|&n| n <= pairs::PARTNERS));
    // Plain lists round-trip.
    let dir = std::env::temp_dir().join(format!("relmobnet-pairs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    pairs::write_plain(&dir.join("pairs.txt"), &scene.train, &a).unwrap();
    assert_eq!(pairs::read_plain(&dir.join("pairs.txt"), &scene.train).unwrap(), a);
    std::fs::remove_dir_all(dir).unwrap();
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const HEADER: &str = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n";

#[test]
fn malformed_label_files_give_errors_naming_file_and_line() {
    let dir = std::env::temp_dir().join(format!("relmobnet-labels-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = "seq1/frame00001.png 1 2 3 1 0 0 0\n";
    let cases = [
        ("empty.txt", String::new(), "3 header lines"),
        ("header_only.txt", HEADER.to_string(), "no frames"),
        ("truncated.txt", format!("{HEADER}{good}seq1/frame00002.png 1 2 3 1 0\n"), "line 5"),
        ("extra.txt", format!("{HEADER}seq1/frame00002.png 1 2 3 1 0 0 0 9\n"), "found 9 fields"),
        ("text.txt", format!("{HEADER}seq1/frame00002.png 1 two 3 1 0 0 0\n"), "\"two\" is not a number"),
        ("nan.txt", format!("{HEADER}seq1/frame00002.png 1 2 3 NaN 0 0 0\n"), "not finite"),
        ("inf.txt", format!("{HEADER}seq1/frame00002.png inf 2 3 1 0 0 0\n"), "not finite"),
        ("zero_q.txt", format!("{HEADER}seq1/frame00002.png 1 2 3 0 0 0 0\n"), "norm 0.0000"),
        ("far_q.txt", format!("{HEADER}seq1/frame00002.png 1 2 3 1.2 0 0 0\n"), "norm 1.2000"),
        ("dup.txt", format!("{HEADER}{good}{good}"), "listed twice"),
        ("escape.txt", format!("{HEADER}../../etc/passwd 1 2 3 1 0 0 0\n"), "inside the scene folder"),
        ("absolute.txt", format!("{HEADER}/etc/passwd 1 2 3 1 0 0 0\n"), "inside the scene folder"),
    ];
    for (name, text, needle) in &cases {
        let p = write(&dir, name, text);
        let e = read_labels(&p, ReadOptions::default(), &mut ReadReport::default()).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains(needle), "{name}: expected {needle:?} in: {e}");
    }
    // Slightly non-unit quaternions are normalised and counted; bad lines can be skipped.
    let p = write(
        &dir,
        "mixed.txt",
        &format!("{HEADER}{good}seq1/frame00002.png 1 2 3 1.03 0 0 0\nseq1/frame00003.png oops\n"),
    );
    let mut report = ReadReport::default();
    let frames = read_labels(&p, ReadOptions { skip_bad_lines: true, ..Default::default() }, &mut report).unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(report.normalised, 1);
    assert_eq!(report.skipped.len(), 1);
    assert!(report.skipped[0].contains("mixed.txt:6"), "{:?}", report.skipped);
    assert!((frames[1].pose.rotation.length() - 1.0).abs() < 1e-12);
    // A directory instead of a file, and missing images when images are required.
    let e = read_labels(&dir, ReadOptions::default(), &mut ReadReport::default()).unwrap_err().to_string();
    assert!(e.contains("directory"), "{e}");
    let scene_dir = dir.join("scene");
    std::fs::create_dir_all(&scene_dir).unwrap();
    write(&scene_dir, "dataset_train.txt", &format!("{HEADER}{good}"));
    write(&scene_dir, "dataset_test.txt", &format!("{HEADER}{good}"));
    assert!(Scene::open(&scene_dir, ReadOptions::default()).is_ok(), "labels-only mode needs no images");
    let e =
        Scene::open(&scene_dir, ReadOptions { require_images: true, ..Default::default() }).unwrap_err().to_string();
    assert!(e.contains("frame00001.png") && e.contains("missing"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn bad_pair_lists_are_rejected() {
    let dir = std::env::temp_dir().join(format!("relmobnet-badpairs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = write(
        &dir,
        "labels.txt",
        &format!("{HEADER}seq1/a.png 0 0 0 1 0 0 0\nseq1/b.png 1 0 0 1 0 0 0\nseq2/c.png 2 0 0 1 0 0 0\n"),
    );
    let frames = read_labels(&p, ReadOptions::default(), &mut ReadReport::default()).unwrap();
    for (text, needle) in [
        ("seq1/a.png seq1/zz.png\n", "unknown image seq1/zz.png"),
        ("seq1/a.png seq1/a.png\n", "paired with itself"),
        ("seq1/a.png seq2/c.png\n", "different sequences"),
        ("seq1/a.png\n", "two image names"),
    ] {
        let list = write(&dir, "pairs.txt", text);
        let e = pairs::read_plain(&list, &frames).unwrap_err().to_string();
        assert!(e.contains("pairs.txt") && e.contains("line 1") && e.contains(needle), "expected {needle:?}: {e}");
    }
    let rp =
        write(&dir, "rpnet.txt", &format!("{HEADER}/x/S/seq1/a.png 0 0 0 1 0 0 0 /x/S/seq1/q.png 0 0 0 1 0 0 0\n"));
    let e = pairs::read_rpnet(&rp, "S", &frames).unwrap_err().to_string();
    assert!(e.contains("seq1/q.png") && e.contains("line 4"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn bad_images_in_a_scene_are_errors_naming_the_file() {
    use relmobnet::data::dataset::{PairSet, Split};
    let dir = std::env::temp_dir().join(format!("relmobnet-badimages-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("seq1")).unwrap();
    let mut labels = String::from(HEADER);
    for i in 0..8 {
        labels.push_str(&format!("seq1/frame{i:05}.png {i} 0 0 1 0 0 0\n"));
        image::RgbImage::from_pixel(96, 54, image::Rgb([10 * i as u8, 80, 160]))
            .save(dir.join(format!("seq1/frame{i:05}.png")))
            .unwrap();
    }
    std::fs::write(dir.join("dataset_train.txt"), &labels).unwrap();
    std::fs::write(dir.join("dataset_test.txt"), &labels).unwrap();
    let pairs: String = (1..8).map(|i| format!("seq1/frame{:05}.png seq1/frame{i:05}.png\n", i - 1)).collect();
    std::fs::write(dir.join("train_pairs.txt"), &pairs).unwrap();
    std::fs::write(dir.join("test_pairs.txt"), &pairs).unwrap();
    let load = || {
        PairSet::load(&[Scene::open(&dir, ReadOptions::default()).unwrap()], Split::Train, 48, None, 1)
            .map(|s| s.samples.len())
    };
    assert_eq!(load().unwrap(), 7, "the good scene loads");
    let victim = dir.join("seq1/frame00003.png");
    // Another aspect ratio than the rest of the scene.
    image::RgbImage::from_pixel(64, 64, image::Rgb([0, 0, 0])).save(&victim).unwrap();
    let e = load().unwrap_err().to_string();
    assert!(e.contains("frame00003.png") && e.contains("aspect ratio"), "{e}");
    // Too small for the model.
    image::RgbImage::from_pixel(30, 17, image::Rgb([0, 0, 0])).save(&victim).unwrap();
    let e = load().unwrap_err().to_string();
    assert!(e.contains("frame00003.png") && e.contains("32"), "{e}");
    // A truncated PNG, and a JPEG that is not one.
    let good = std::fs::read(dir.join("seq1/frame00004.png")).unwrap();
    std::fs::write(&victim, &good[..good.len() / 3]).unwrap();
    let e = load().unwrap_err().to_string();
    assert!(e.contains("frame00003.png") && e.contains("not a readable"), "{e}");
    std::fs::write(&victim, b"\xFF\xD8\xFF\xE0 not really a jpeg").unwrap();
    assert!(load().unwrap_err().to_string().contains("frame00003.png"));
    // A missing image.
    std::fs::remove_file(&victim).unwrap();
    let e = load().unwrap_err().to_string();
    assert!(e.contains("frame00003.png"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
