#!/usr/bin/env bash
# Runs the main job on a fresh Debian/Ubuntu machine that has the Rust toolchain:
# installs lavapipe when needed, then runs the training example on the built-in data.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_lavapipe.sh
# The two-stage RelMobNet trainer (examples/train_cambridge.rs) replaces this once it lands.
cargo run --release --example train_mlp -- "$@"
