//! `relmobnet stylize` on a small rendered scene: every test image restyled under its own
//! name and size, the label files byte-identical, the output a scene `eval` can open; an
//! interrupted run resumes without redoing finished images, and bad input is refused.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use relmobnet::data::cambridge::{ReadOptions, Scene};
use relmobnet::data::synth::{write_scene, SynthConfig};
use relmobnet::nn::{ChannelOrder, Module, Slot, TransformerNet, Upsampling};

use crate::common::*;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_relmobnet"))
}

/// A style network with small random weights, saved as a converted file would be.
fn write_weights(path: &Path) {
    let mut net = TransformerNet::new(gpu(), Upsampling::Transposed, ChannelOrder::Bgr).unwrap();
    let mut rng = relmobnet::rng::Rng::new(7);
    net.visit("", &mut |_, slot| {
        let Slot::Buffer(t) = slot else { unreachable!() };
        let fan: usize = t.dims().iter().skip(1).product::<usize>().max(1);
        let v = if t.dims().len() == 4 {
            rng.normal_vec(t.numel(), (1.0 / fan as f64).sqrt())
        } else {
            rng.uniform_vec(t.numel(), 0.5, 1.5)
        };
        *t = upload(&v, t.dims());
    });
    let meta = HashMap::from([("channel_order".to_string(), "bgr".to_string())]);
    let bytes = relmobnet::weights::serialize(&relmobnet::weights::state_bytes(&mut net).unwrap(), meta).unwrap();
    std::fs::write(path, bytes).unwrap();
}

fn run(args: &[&std::ffi::OsStr]) -> (bool, String) {
    let out = bin().arg("stylize").args(args).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

#[test]
fn stylize_restyles_every_test_image_and_keeps_the_labels() {
    let dir = std::env::temp_dir().join(format!("relmobnet-stylize-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let scene = dir.join("scene");
    let config = SynthConfig {
        width: 40,
        height: 33,
        frames_per_sequence: 3,
        train_sequences: 1,
        test_sequences: 2,
        render_train: false,
        supersample: 1,
        ..Default::default()
    };
    write_scene(&scene, &config).unwrap();
    std::fs::write(scene.join("test_pairs.txt"), "seq2/frame00001.png seq2/frame00002.png\n").unwrap();
    let weights = dir.join("style.safetensors");
    write_weights(&weights);
    let out = dir.join("styled");
    let os = |p: &Path| p.as_os_str().to_owned();
    let f = |s: &str| std::ffi::OsString::from(s);
    let args = [f("--weights"), os(&weights), f("--data"), os(&scene), f("--out"), os(&out)];
    let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();

    // An interrupted run: the partial folder with the same settings and one finished image,
    // whose marker bytes a resume must keep (so that image was not restyled again).
    let partial = dir.join("styled.partial");
    let (ok, log) = run(&refs);
    assert!(ok, "{log}");
    let manifest = std::fs::read_to_string(out.join("stylize.json")).unwrap();
    std::fs::rename(&out, &partial).unwrap();
    let marker = partial.join("seq2/frame00001.png");
    let original_image = std::fs::read(scene.join("seq2/frame00001.png")).unwrap();
    std::fs::write(&marker, &original_image).unwrap();
    std::fs::remove_file(partial.join("seq3/frame00003.png")).unwrap();
    let (ok, log) = run(&refs);
    assert!(ok && log.contains("wrote 1 restyled test images (5 already there"), "{log}");
    assert!(!partial.exists());
    assert_eq!(
        std::fs::read(out.join("seq2/frame00001.png")).unwrap(),
        original_image,
        "the finished image was redone"
    );
    assert_eq!(std::fs::read_to_string(out.join("stylize.json")).unwrap(), manifest);

    let source = assert_restyled_like(&scene, &out, &dir);

    // The finished folder is refused; a partial made with other settings is named.
    let (ok, log) = run(&refs);
    assert!(!ok && log.contains("exists and is not empty"), "{log}");
    std::fs::rename(&out, &partial).unwrap();
    std::fs::write(partial.join("stylize.json"), "{}").unwrap();
    let other = [f("--weights"), os(&weights), f("--data"), os(&scene), f("--out"), os(&out)];
    let (ok, log) = run(&other.iter().map(|a| a.as_os_str()).collect::<Vec<_>>());
    assert!(!ok && log.contains("styled.partial holds an unfinished restyle with other settings"), "{log}");
    // Weights that are not a style network are refused with the converter named.
    let (ok, log) = run(&[
        &f("--weights"),
        &os(&scene.join("dataset_test.txt")),
        &f("--data"),
        &os(&scene),
        &f("--out"),
        &os(&dir.join("x")),
    ]);
    assert!(!ok && log.contains("not a valid safetensors file") && !log.contains("panicked"), "{log}");

    restyles_at_a_height(&weights, &scene, &dir, &source);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every test image restyled at its own size, the labels and pair list byte for byte, no
/// training image written, and `eval` running on the output as it is; returns the source scene.
fn assert_restyled_like(scene: &Path, out: &Path, dir: &Path) -> Scene {
    let source = Scene::open(scene, ReadOptions::default()).unwrap();
    let styled = Scene::open(out, ReadOptions::default()).unwrap();
    assert_eq!(styled.test.len(), 6);
    for frame in &source.test[1..] {
        let a = image::open(source.image_path(frame)).unwrap().to_rgb8();
        let b = image::open(styled.image_path(frame)).unwrap().to_rgb8();
        assert_eq!(a.dimensions(), b.dimensions(), "{}", frame.name);
        let diff: f64 = a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>()
            / a.as_raw().len() as f64;
        assert!(diff > 8.0, "{} looks unstyled (mean difference {diff:.1})", frame.name);
    }
    for name in ["dataset_train.txt", "dataset_test.txt", "test_pairs.txt"] {
        assert_eq!(std::fs::read(scene.join(name)).unwrap(), std::fs::read(out.join(name)).unwrap(), "{name}");
    }
    assert!(!out.join("seq1").exists(), "training images are not written");
    // `eval` runs on the output as it is (on the copied pair list).
    let ckpt = dir.join("model.safetensors");
    let mut model = relmobnet::nn::RelMobNet::new(gpu(), 3).unwrap();
    relmobnet::weights::save(&mut model, &ckpt, &Default::default()).unwrap();
    let ev = bin()
        .args(["eval", "--height", "33", "--weights"])
        .arg(&ckpt)
        .arg("--data")
        .arg(out)
        .arg("--out")
        .arg(dir.join("eval"))
        .output()
        .unwrap();
    assert!(ev.status.success(), "{}", String::from_utf8_lossy(&ev.stderr));
    assert!(dir.join("eval").read_dir().unwrap().next().is_some(), "eval wrote its report");

    source
}

/// --height: every image restyled at that height, the width keeping the aspect ratio,
/// recorded in the manifest; below the minimum side refused before any work.
fn restyles_at_a_height(weights: &Path, scene: &Path, dir: &Path, source: &Scene) {
    let f = |s: &str| std::ffi::OsString::from(s);
    let os = |p: &Path| p.as_os_str().to_owned();
    let at_height = |out: &Path, height: usize| {
        let args = [
            f("--weights"),
            os(weights),
            f("--data"),
            os(scene),
            f("--out"),
            os(out),
            f("--height"),
            f(&height.to_string()),
        ];
        run(&args.iter().map(|a| a.as_os_str()).collect::<Vec<_>>())
    };
    let resized = dir.join("styled-h32");
    let (ok, log) = at_height(&resized, 32);
    assert!(ok, "{log}");
    let width = relmobnet::data::images::resized_width(40, 33, 32) as u32;
    for frame in &source.test {
        let b = image::open(resized.join(&frame.name)).unwrap();
        assert_eq!((b.width(), b.height()), (width, 32), "{}", frame.name);
    }
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(resized.join("stylize.json")).unwrap()).unwrap();
    assert_eq!(manifest["height"], 32, "{manifest}");
    let too_small = relmobnet::data::images::MIN_SIDE - 1;
    let (ok, log) = at_height(&dir.join("tiny"), too_small);
    assert!(
        !ok && log.contains("below the minimum") && !dir.join("tiny").exists() && !dir.join("tiny.partial").exists(),
        "{log}"
    );
}
