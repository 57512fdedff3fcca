#!/usr/bin/env bash
# Runs the main job on a fresh Debian/Ubuntu machine that has the Rust toolchain: installs
# lavapipe when no Mesa >= 24 Vulkan driver is present and OpenCV for the classical SIFT +
# LMedS row of the report (headers, pkg-config, g++), then trains two-stage and one-stage
# RelMobNet models on the built-in synthetic scene (or on the data given as arguments, e.g.
# `bash scripts/train.sh --data /path/to/ShopFacade --preset paper`) and evaluates them.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_lavapipe.sh
bash scripts/install_opencv.sh
cargo run --release --features classical --example train_cambridge -- "$@"
