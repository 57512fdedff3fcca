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
