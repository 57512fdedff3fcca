#!/usr/bin/env bash
# Runs the test suite on a fresh Debian/Ubuntu machine that has the Rust toolchain:
# installs lavapipe (software Vulkan) when no Mesa >= 24 Vulkan driver is present, then
# runs every test in release mode.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_lavapipe.sh
cargo test --release "$@"
