//! libFuzzer target; the harness is `relmobnet::fuzzing::pair_lists` (replayed by `cargo test`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| relmobnet::fuzzing::pair_lists(data));
