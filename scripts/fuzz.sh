#!/usr/bin/env bash
# Fuzzes the parsers of user files (fuzz/fuzz_targets/): each target runs for SECONDS
# (default 120) from small seed inputs. Needs a nightly toolchain (`rustup toolchain install
# nightly`) and cargo-fuzz (installed here if missing). A crash stops the run and leaves the
# input in fuzz/artifacts/<target>/: fix the parser and add the input to fuzz/seeds/<target>/, where
# `cargo test` replays it from then on.
#   scripts/fuzz.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-120}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(cambridge_labels pair_lists colmap_text colmap_binary colmap_import weights)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked

# The committed corpus (fuzz/seeds/: seeds and every crash ever found, replayed by
# `cargo test`) starts each target; libFuzzer adds what it finds in fuzz/corpus/.
for t in "${targets[@]}"; do
    mkdir -p "fuzz/corpus/$t"
    cp fuzz/seeds/"$t"/* "fuzz/corpus/$t/"
done

for t in "${targets[@]}"; do
    echo "== fuzzing $t for ${seconds} s"
    cargo +nightly fuzz run "$t" -- -max_total_time="$seconds" -rss_limit_mb=4096 -max_len=65536
done
