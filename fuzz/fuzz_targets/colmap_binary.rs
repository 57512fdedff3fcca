//! COLMAP's `images.bin` and `cameras.bin` readers: any bytes (wrong counts, truncation,
//! huge sizes) give a model or an error, never a panic or an allocation the file cannot back.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use relmobnet::data::colmap::{parse_cameras_binary, parse_images_binary};

fuzz_target!(|data: &[u8]| {
    if let Ok(images) = parse_images_binary(Path::new("fuzz/images.bin"), data) {
        for im in &images {
            assert!(im.pose.centre.is_finite() && (im.pose.rotation.length() - 1.0).abs() < 1e-9, "{im:?}");
        }
    }
    let _ = parse_cameras_binary(Path::new("fuzz/cameras.bin"), data);
});
