//! libFuzzer target; the harness is `relmobnet::fuzzing::cambridge_labels` (replayed by `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| relmobnet::fuzzing::cambridge_labels(data));
