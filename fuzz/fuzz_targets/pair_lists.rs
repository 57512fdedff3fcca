//! The RPNet and plain pair-list parsers against a fixed split: any bytes give pairs of two
//! different frames of one sequence, or an error, never a panic.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use relmobnet::data::cambridge::{parse_labels, Frame, ReadOptions, ReadReport};
use relmobnet::data::pairs::{parse_plain, parse_rpnet, Pair};

const LABELS: &str = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n\
seq1/frame00001.png 1 2 3 1 0 0 0\nseq1/frame00002.png 1.5 2 3 0.6 0.8 0 0\n\
seq1/frame00009.png 2 2 3 0 0 1 0\nseq2/frame00001.png 4 2 3 1 0 0 0\nseq2/frame00002.png 5 2 3 0 0 0 1\n";

fn check(frames: &[Frame], pairs: &[Pair]) {
    for p in pairs {
        assert_ne!(p.first, p.second);
        assert_eq!(frames[p.first].sequence, frames[p.second].sequence);
    }
}

fuzz_target!(|data: &[u8]| {
    let frames = parse_labels(
        Path::new("labels.txt"),
        LABELS,
        ReadOptions { skip_bad_lines: false, require_images: false },
        &mut ReadReport::default(),
    )
    .expect("the fixed labels parse");
    let text = String::from_utf8_lossy(data);
    if let Ok(pairs) = parse_rpnet(Path::new("fuzz/pairs_rpnet.txt"), &text, "Scene", &frames) {
        check(&frames, &pairs);
    }
    if let Ok(pairs) = parse_plain(Path::new("fuzz/pairs.txt"), &text, &frames) {
        check(&frames, &pairs);
    }
});
