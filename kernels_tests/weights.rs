//! Checkpoints: save/load round trip with metadata, torchvision backbone files, f16 files,
//! and one error that lists every missing, unexpected and mis-shaped tensor.

use std::collections::HashMap;

use relmobnet::nn::{Mode, Module, RelMobNet, Slot};
use relmobnet::weights::{self, CheckpointInfo, LoadScope};
use relmobnet::Tensor;

use crate::common::*;

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("relmobnet-test-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn input(seed: u64) -> Tensor {
    // The model tests' size (kernels_tests/model.rs): its kernels are compiled once a run.
    upload(&relmobnet::rng::Rng::new(seed).uniform_vec(2 * 3 * 64 * 96, -1.0, 1.0), &[2, 3, 64, 96])
}

#[test]
fn save_and_load_round_trip_with_metadata() {
    let dir = temp_dir("roundtrip");
    let path = dir.join("model.safetensors");
    let mut a = RelMobNet::new(gpu(), 11).unwrap();
    // Move the running statistics and the counters away from their initial values.
    {
        let _g = relmobnet::autograd::no_grad();
        a.forward(&input(1), &input(2), Mode::Train).unwrap();
    }
    let info = CheckpointInfo {
        input_height: Some(96),
        stage: Some("2".into()),
        label_set: Some("metric-translation".into()),
        translation_units: Some("m".into()),
        scenes: Some("ShopFacade".into()),
        engine_version: None,
    };
    weights::save(&mut a, &path, &info).unwrap();
    let mut b = RelMobNet::new(gpu(), 99).unwrap();
    let report = weights::load(gpu(), &mut b, &path, LoadScope::Full).unwrap();
    assert_eq!(report.info.input_height, Some(96));
    assert_eq!(report.info.scenes.as_deref(), Some("ShopFacade"));
    assert_eq!(report.info.engine_version.as_deref(), Some(env!("CARGO_PKG_VERSION")));
    let (ya, yb) = (a.predict_batch(&input(3), &input(4)).unwrap(), b.predict_batch(&input(3), &input(4)).unwrap());
    assert_eq!(ya, yb, "a loaded model predicts exactly as the saved one");
    let mut counters = Vec::new();
    b.visit("", &mut |n, s| {
        if let Slot::Counter(c) = s {
            counters.push((n, c.load(std::sync::atomic::Ordering::Relaxed)));
        }
    });
    assert!(counters.iter().all(|(_, c)| *c == 1), "num_batches_tracked restored: {counters:?}");
    // No temporary file is left beside the checkpoint.
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 1, "{names:?}");
    std::fs::remove_dir_all(dir).unwrap();
}

/// Writes a safetensors file from (name, dtype, shape, bytes).
fn write_file(path: &std::path::Path, tensors: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)>) {
    let bytes = weights::serialize(&tensors, HashMap::new()).unwrap();
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn errors_list_every_problem_at_once() {
    let dir = temp_dir("errors");
    let mut m = RelMobNet::new(gpu(), 1).unwrap();
    let mut state = weights::state_bytes(&mut m).unwrap();
    // Remove two tensors, reshape one, change one's dtype, add an unknown one.
    state.retain(|(n, ..)| n != "t_head.0.bias" && n != "features.3.block.1.0.weight");
    for (n, d, s, b) in state.iter_mut() {
        if n == "q_head.2.weight" {
            *s = vec![4, 64];
            b.truncate(4 * 64 * 4);
        }
        if n == "features.0.0.weight" {
            *d = safetensors::Dtype::I32;
        }
    }
    state.push(("extra.weight".into(), safetensors::Dtype::F32, vec![1], vec![0; 4]));
    let path = dir.join("bad.safetensors");
    write_file(&path, state);
    let before = m.t_head.fc1.weight.to_vec().unwrap();
    let e = weights::load(gpu(), &mut m, &path, LoadScope::Full).unwrap_err().to_string();
    for needle in [
        "bad.safetensors",
        "t_head.0.bias",
        "features.3.block.1.0.weight",
        "q_head.2.weight",
        "[4, 64]",
        "features.0.0.weight",
        "I32",
        "extra.weight",
    ] {
        assert!(e.contains(needle), "error should name {needle}: {e}");
    }
    assert_eq!(m.t_head.fc1.weight.to_vec().unwrap(), before, "a failed load changes nothing");
    // Not a safetensors file, a truncated one, and a missing one.
    std::fs::write(dir.join("junk.safetensors"), b"hello, this is not a tensor file").unwrap();
    let e = weights::load(gpu(), &mut m, &dir.join("junk.safetensors"), LoadScope::Full).unwrap_err().to_string();
    assert!(e.contains("junk.safetensors") && e.contains("safetensors"), "{e}");
    let good = weights::serialize(&weights::state_bytes(&mut m).unwrap(), HashMap::new()).unwrap();
    std::fs::write(dir.join("cut.safetensors"), &good[..good.len() / 2]).unwrap();
    assert!(weights::load(gpu(), &mut m, &dir.join("cut.safetensors"), LoadScope::Full)
        .unwrap_err()
        .to_string()
        .contains("cut.safetensors"));
    let e = weights::load(gpu(), &mut m, &dir.join("none.safetensors"), LoadScope::Full).unwrap_err().to_string();
    assert!(e.contains("none.safetensors"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn non_finite_weights_and_negative_counts_are_refused() {
    let dir = temp_dir("nonfinite");
    let mut m = RelMobNet::new(gpu(), 1).unwrap();
    let mut state = weights::state_bytes(&mut m).unwrap();
    for (n, _, _, b) in state.iter_mut() {
        if n == "t_head.0.weight" {
            b[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
            b[12..16].copy_from_slice(&f32::INFINITY.to_le_bytes());
        }
        if n == "features.1.block.0.1.num_batches_tracked" {
            b.copy_from_slice(&(-3i64).to_le_bytes());
        }
    }
    let path = dir.join("poisoned.safetensors");
    write_file(&path, state);
    let before = m.t_head.fc1.weight.to_vec().unwrap();
    let e = weights::load(gpu(), &mut m, &path, LoadScope::Full).unwrap_err().to_string();
    assert!(e.contains("poisoned.safetensors") && e.contains("t_head.0.weight: 2 of"), "{e}");
    assert!(e.contains("num_batches_tracked: -3"), "{e}");
    assert_eq!(m.t_head.fc1.weight.to_vec().unwrap(), before, "a refused file changes nothing");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn torchvision_backbone_files_load_and_f16_converts() {
    let dir = temp_dir("backbone");
    let mut src = RelMobNet::new(gpu(), 5).unwrap();
    let mut state = weights::state_bytes(&mut src).unwrap();
    // A torchvision state dict: features.* and classifier.*, no heads; stored as f16.
    state.retain(|(n, ..)| n.starts_with("features."));
    for (_, d, _, b) in state.iter_mut() {
        if *d == safetensors::Dtype::F32 {
            let halves: Vec<u8> = b
                .chunks_exact(4)
                .flat_map(|c| f32_to_f16(f32::from_le_bytes([c[0], c[1], c[2], c[3]])).to_le_bytes())
                .collect();
            *b = halves;
            *d = safetensors::Dtype::F16;
        }
    }
    state.push(("classifier.0.weight".into(), safetensors::Dtype::F32, vec![2, 2], vec![0; 16]));
    let path = dir.join("mobilenet_v3_large.safetensors");
    write_file(&path, state);
    let mut dst = RelMobNet::new(gpu(), 6).unwrap();
    let head_before = dst.t_head.fc1.weight.to_vec().unwrap();
    let report = weights::load(gpu(), &mut dst, &path, LoadScope::Backbone).unwrap();
    assert_eq!(report.ignored, vec!["classifier.0.weight".to_string()]);
    assert!(report.converted > 100);
    assert_eq!(dst.t_head.fc1.weight.to_vec().unwrap(), head_before, "heads keep their initialisation");
    let a = src.features.stem.conv.weight.to_vec().unwrap();
    let b = dst.features.stem.conv.weight.to_vec().unwrap();
    let want: Vec<f64> = a.iter().map(|&v| v as f64).collect();
    assert_close("f16-converted stem weight", &b, &want, 1e-3, 1e-3);
    // The same file is not a full checkpoint: the heads are missing.
    let e = weights::load(gpu(), &mut dst, &path, LoadScope::Full).unwrap_err().to_string();
    assert!(e.contains("t_head.0.weight") && e.contains("classifier.0.weight"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
}

/// Round-to-nearest f32 → f16 for normal values (test data only).
fn f32_to_f16(v: f32) -> u16 {
    let bits = v.to_bits();
    let sign = ((bits >> 16) & 0x8000) as u16;
    let exp = ((bits >> 23) & 0xff) as i32 - 127 + 15;
    if v == 0.0 || exp <= 0 {
        return sign;
    }
    let mant = bits & 0x7f_ffff;
    let rounded = ((exp as u32) << 10 | (mant >> 13)) + ((mant >> 12) & 1);
    sign | rounded as u16
}

/// A backbone file in weights/: its metadata meets the pretraining contract, it holds no heads,
/// every backbone tensor loads from it, stored as f16. Returns the metadata.
fn check_backbone_file(file: &str) -> std::collections::HashMap<String, String> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights").join(file);
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap_or_default();
    let meta: std::collections::HashMap<String, String> = meta.into_iter().collect();
    relmobnet::weights::pretraining::check_backbone_metadata(&meta).unwrap_or_else(|e| panic!("{file}: {e}: {meta:?}"));
    assert!(
        meta["relmobnet.pretraining.data"].starts_with("worlds 1-4"),
        "{file}: pretrained on the four generated squares"
    );
    assert!(!weights::has_heads(&path).unwrap(), "{file}: a backbone: the pose heads start afresh");
    let mut m = RelMobNet::new(gpu(), 1).unwrap();
    let report = weights::load(gpu(), &mut m, &path, LoadScope::Backbone).unwrap();
    let features = weights::state_bytes(&mut m).unwrap().iter().filter(|(n, ..)| n.starts_with("features.")).count();
    assert_eq!(report.loaded, features, "{file}: every backbone tensor comes from the file");
    assert!(report.converted > 0, "{file}: stored as f16");
    meta
}

/// The shipped backbone, the one the default preset fine-tunes, is the engine's own: made by
/// `relmobnet pretrain`, and its metadata says so.
#[test]
fn the_shipped_backbone_is_the_engines_own_and_says_how_it_was_made() {
    let meta = check_backbone_file("relmobnet_backbone.safetensors");
    assert_eq!(meta["relmobnet.pretraining.source"], "relmobnet pretrain (this engine)");
    assert!(meta["relmobnet.pretraining.command"].starts_with("relmobnet pretrain "), "{meta:?}");
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/relmobnet_backbone.safetensors");
    assert_eq!(
        path,
        std::path::Path::new(relmobnet::commands::train::SHIPPED_BACKBONE),
        "the file the default preset fine-tunes"
    );
}

/// The twin-made backbone (tools/train_pytorch.py, the same recipe), kept beside it for the
/// research that used it, meets the same contract and names the twin.
#[test]
fn the_twin_made_backbone_loads_and_names_the_twin() {
    let meta = check_backbone_file("relmobnet_backbone_twin.safetensors");
    assert!(meta["relmobnet.pretraining.source"].starts_with("tools/train_pytorch.py"), "{meta:?}");
}

#[test]
fn f16_files_hold_the_model_rounded_to_nearest_and_the_backbone_file_only_its_features() {
    let dir = std::env::temp_dir().join(format!("relmobnet-f16-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut m = RelMobNet::new(gpu(), 3).unwrap();
    let original = weights::state_bytes(&mut m).unwrap();
    let meta: std::collections::HashMap<String, String> =
        [("relmobnet.pretraining.steps".to_string(), "7".to_string())].into();
    let (full, backbone) = (dir.join("full.safetensors"), dir.join("backbone.safetensors"));
    assert_eq!(weights::save_f16(&mut m, &full, meta.clone()).unwrap(), original.len());
    let features = original.iter().filter(|(n, ..)| n.starts_with(weights::BACKBONE_PREFIX)).count();
    assert!(features < original.len());
    assert_eq!(weights::save_backbone_f16(&mut m, &backbone, meta).unwrap(), features);
    assert!(weights::has_heads(&full).unwrap() && !weights::has_heads(&backbone).unwrap());
    assert_eq!(
        relmobnet::weights::pretraining::pretraining_metadata(&full).unwrap()["relmobnet.pretraining.steps"],
        "7"
    );
    // Loaded into another model: every float is the original rounded to f16 (nearest, ties
    // to even: half's conversion), every counter the same.
    let mut other = RelMobNet::new(gpu(), 4).unwrap();
    let report = weights::load(gpu(), &mut other, &full, LoadScope::Full).unwrap();
    assert_eq!(report.loaded, original.len());
    for ((name, dtype, _, bytes), (_, _, _, back)) in original.iter().zip(weights::state_bytes(&mut other).unwrap()) {
        if *dtype != safetensors::Dtype::F32 {
            assert_eq!(bytes, &back, "{name}");
            continue;
        }
        for (k, (a, b)) in bytes.chunks_exact(4).zip(back.chunks_exact(4)).enumerate() {
            let (a, b) = (f32::from_le_bytes(a.try_into().unwrap()), f32::from_le_bytes(b.try_into().unwrap()));
            assert_eq!(half::f16::from_f32(a).to_f32().to_bits(), b.to_bits(), "{name}[{k}]: {a} → {b}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
