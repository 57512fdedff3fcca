//! COLMAP's `images.txt` and `cameras.txt` readers: any bytes give a model or an error, never
//! a panic; parsed poses are finite with unit rotations.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use relmobnet::data::colmap::{parse_cameras_text, parse_images_text};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(images) = parse_images_text(Path::new("fuzz/images.txt"), &text) {
        for im in &images {
            assert!(im.pose.centre.is_finite() && (im.pose.rotation.length() - 1.0).abs() < 1e-9, "{im:?}");
        }
    }
    let _ = parse_cameras_text(Path::new("fuzz/cameras.txt"), &text);
});
