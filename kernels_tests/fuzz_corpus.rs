//! The committed fuzz corpus (`fuzz/seeds/<target>/`: seeds and every crash ever found),
//! replayed through the same harnesses the fuzzer runs (`relmobnet::fuzzing`), so a parser
//! change that brings back an old crash fails `cargo test`.

#[test]
fn every_committed_fuzz_input_passes_its_harness() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds");
    let mut replayed = 0;
    for (target, harness) in relmobnet::fuzzing::TARGETS {
        let dir = root.join(target);
        let inputs: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        assert!(!inputs.is_empty(), "{} has no inputs", dir.display());
        for input in inputs {
            let data = std::fs::read(&input).unwrap();
            let outcome = std::panic::catch_unwind(|| harness(&data));
            assert!(outcome.is_ok(), "{target}: {} fails its harness", input.display());
            replayed += 1;
        }
    }
    eprintln!("replayed {replayed} fuzz inputs");
}

#[test]
fn the_weights_corpus_reaches_the_success_path_and_both_value_checks() {
    use relmobnet::fuzzing::check_weights;
    use relmobnet::weights::LoadScope as WeightsScope;
    let seed = |name: &str| {
        std::fs::read(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds/weights").join(name)).unwrap()
    };
    for scope in [WeightsScope::Full, WeightsScope::Backbone] {
        let values = check_weights(&seed("valid.safetensors"), scope).unwrap_or_else(|e| panic!("{scope:?}: {e}"));
        assert_eq!(values.len(), 4);
        assert!(values[..3].iter().all(|v| v.is_some()), "{scope:?}: the backbone's tensors checked");
        let nan = check_weights(&seed("nan.safetensors"), scope).unwrap_err().to_string();
        assert!(nan.contains("NaN or infinite") && nan.contains("features.0.0.weight"), "{nan}");
        let negative = check_weights(&seed("negative_counter.safetensors"), scope).unwrap_err().to_string();
        assert!(negative.contains("cannot be negative") && negative.contains("num_batches_tracked"), "{negative}");
    }
}
