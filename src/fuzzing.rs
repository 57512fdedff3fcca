//! The fuzz harnesses' bodies, shared by the libFuzzer targets in `fuzz/` and by the test
//! that replays the committed corpus (`fuzz/seeds/`, seeds and every crash ever found)
//! inside `cargo test`. Each takes arbitrary bytes and asserts the parser's invariants: an
//! error or a checked value, never a panic.

use std::path::Path;

use crate::data::cambridge::{check_relative, parse_labels, Frame, ReadOptions, ReadReport};
use crate::data::colmap::{
    parse_cameras_binary, parse_cameras_text, parse_images_binary, parse_images_text, rereference, test_split_start,
    Scale,
};
use crate::data::pairs::{parse_plain, parse_rpnet, Pair};
use crate::weights::{check_file, Checked, Expected, LoadScope};

/// A harness: arbitrary bytes in, a panic only on a broken invariant.
pub type Harness = fn(&[u8]);

/// Every harness by its target name (the folder names under `fuzz/seeds/`).
pub const TARGETS: [(&str, Harness); 6] = [
    ("cambridge_labels", cambridge_labels),
    ("pair_lists", pair_lists),
    ("colmap_text", colmap_text),
    ("colmap_binary", colmap_binary),
    ("colmap_import", colmap_import),
    ("weights", weights),
];

/// Cambridge label files: parsed frames have finite centres, unit quaternions, relative names.
pub fn cambridge_labels(data: &[u8]) {
    let Some((&mode, rest)) = data.split_first() else { return };
    let text = String::from_utf8_lossy(rest);
    let options = ReadOptions { skip_bad_lines: mode & 1 == 1, require_images: false };
    let mut report = ReadReport::default();
    if let Ok(frames) = parse_labels(Path::new("fuzz/dataset_train.txt"), &text, options, &mut report) {
        assert!(!frames.is_empty());
        for f in &frames {
            assert!(f.pose.centre.is_finite(), "{}: centre {:?}", f.name, f.pose.centre);
            assert!((f.pose.rotation.length() - 1.0).abs() < 1e-9, "{}: quaternion {:?}", f.name, f.pose.rotation);
            assert!(check_relative(&f.name).is_ok(), "{} escapes the scene", f.name);
        }
    }
}

const LABELS: &str = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n\
seq1/frame00001.png 1 2 3 1 0 0 0\nseq1/frame00002.png 1.5 2 3 0.6 0.8 0 0\n\
seq1/frame00009.png 2 2 3 0 0 1 0\nseq2/frame00001.png 4 2 3 1 0 0 0\nseq2/frame00002.png 5 2 3 0 0 0 1\n";

fn check_pairs(frames: &[Frame], pairs: &[Pair]) {
    for p in pairs {
        assert_ne!(p.first, p.second);
        assert_eq!(frames[p.first].sequence, frames[p.second].sequence);
    }
}

/// RPNet and plain pair lists: pairs of two different frames of one sequence.
pub fn pair_lists(data: &[u8]) {
    let frames = parse_labels(
        Path::new("labels.txt"),
        LABELS,
        ReadOptions { skip_bad_lines: false, require_images: false },
        &mut ReadReport::default(),
    )
    .expect("the fixed labels parse");
    let text = String::from_utf8_lossy(data);
    if let Ok(pairs) = parse_rpnet(Path::new("fuzz/pairs_rpnet.txt"), &text, "Scene", &frames) {
        check_pairs(&frames, &pairs);
    }
    if let Ok(pairs) = parse_plain(Path::new("fuzz/pairs.txt"), &text, &frames) {
        check_pairs(&frames, &pairs);
    }
}

/// COLMAP text models: registered images have finite centres and unit quaternions.
pub fn colmap_text(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(images) = parse_images_text(Path::new("fuzz/images.txt"), &text) {
        for im in &images {
            assert!(im.pose.centre.is_finite() && (im.pose.rotation.length() - 1.0).abs() < 1e-9, "{im:?}");
        }
    }
    let _ = parse_cameras_text(Path::new("fuzz/cameras.txt"), &text);
}

/// COLMAP binary models: as the text ones.
pub fn colmap_binary(data: &[u8]) {
    if let Ok(images) = parse_images_binary(Path::new("fuzz/images.bin"), data) {
        for im in &images {
            assert!(im.pose.centre.is_finite() && (im.pose.rotation.length() - 1.0).abs() < 1e-9, "{im:?}");
        }
    }
    let _ = parse_cameras_binary(Path::new("fuzz/cameras.bin"), data);
}

/// `import-colmap`'s flow short of copying images: a text or binary model (the first byte
/// picks, and the scale and the test fraction), re-referenced under a factor or a known
/// distance between two of its images, then split. Imported frames are in name order with
/// finite centres, the first at the origin with no rotation, and both splits non-empty.
pub fn colmap_import(data: &[u8]) {
    let Some((&mode, rest)) = data.split_first() else { return };
    let parsed = if mode & 1 == 0 {
        parse_images_text(Path::new("fuzz/images.txt"), &String::from_utf8_lossy(rest))
    } else {
        parse_images_binary(Path::new("fuzz/images.bin"), rest)
    };
    let Ok(images) = parsed else { return };
    let scale = match (mode & 2, images.first(), images.last()) {
        (0, ..) | (_, None, _) | (_, _, None) => Scale::Factor { factor: 1.0 + (mode >> 4) as f64, units: "m".into() },
        (_, Some(a), Some(b)) => Scale::KnownDistance { first: a.name.clone(), second: b.name.clone(), metres: 3.2 },
    };
    let fraction = ((mode >> 2) & 3) as f64 * 0.25 + 0.1;
    let Ok((frames, _units)) = rereference(images, &scale) else { return };
    assert!(frames.windows(2).all(|w| w[0].name <= w[1].name), "name order");
    for f in &frames {
        assert!(f.pose.centre.is_finite() && (f.pose.rotation.length() - 1.0).abs() < 1e-6, "{f:?}");
    }
    let first = &frames[0].pose;
    assert!(first.centre.length() < 1e-9 && first.rotation.w.abs() > 1.0 - 1e-9, "first frame {first:?}");
    if let Ok(start) = test_split_start(frames.len(), fraction) {
        assert!(start >= 1 && start < frames.len(), "split at {start} of {}", frames.len());
    }
}

/// The tensors the weights harness expects (the committed seeds `valid`, `nan` and
/// `negative_counter` hold exactly these: tools/make_fuzz_seeds.py).
fn expected_weights() -> Vec<(String, Expected)> {
    vec![
        ("features.0.0.weight".to_string(), Expected::Floats(vec![4, 3, 3, 3])),
        ("features.0.1.running_mean".to_string(), Expected::Floats(vec![4])),
        ("features.0.1.num_batches_tracked".to_string(), Expected::Counter),
        ("regressor.weight".to_string(), Expected::Floats(vec![7, 2])),
    ]
}

/// The weights parser on fuzz bytes against `expected_weights`.
pub fn check_weights(data: &[u8], scope: LoadScope) -> crate::error::Result<Vec<Option<Checked>>> {
    check_file(Path::new("fuzz/weights.safetensors"), data, &expected_weights(), scope).map(|(values, _)| values)
}

/// safetensors weights: one checked value of the right size per expected tensor.
pub fn weights(data: &[u8]) {
    let expected = expected_weights();
    for scope in [LoadScope::Full, LoadScope::Backbone] {
        if let Ok(values) = check_weights(data, scope) {
            assert_eq!(values.len(), expected.len());
            for ((name, want), value) in expected.iter().zip(&values) {
                match (want, value) {
                    (Expected::Floats(dims), Some(Checked::Floats(v))) => {
                        assert_eq!(v.len(), dims.iter().product::<usize>(), "{name}");
                        assert!(v.iter().all(|x| x.is_finite()), "{name}: a non-finite value was accepted");
                    }
                    (Expected::Counter, Some(Checked::Counter(c))) => assert!(*c >= 0, "{name}: negative count {c}"),
                    (_, None) => assert!(scope == LoadScope::Backbone && !name.starts_with("features."), "{name}"),
                    _ => panic!("{name}: value of the wrong kind"),
                }
            }
        }
    }
}
