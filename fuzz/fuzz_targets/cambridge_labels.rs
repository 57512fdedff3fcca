//! The Cambridge Landmarks label-file parser: any bytes give frames or an error, never a
//! panic; parsed frames have finite centres, unit quaternions and relative names.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use relmobnet::data::cambridge::{check_relative, parse_labels, ReadOptions, ReadReport};

fuzz_target!(|data: &[u8]| {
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
});
