//! libFuzzer target; the harness is `relmobnet::fuzzing::colmap_import` (replayed by `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| relmobnet::fuzzing::colmap_import(data));
