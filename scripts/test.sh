#!/usr/bin/env bash
# Runs the test suite on a fresh Debian/Ubuntu machine that has the Rust toolchain:
# installs lavapipe (software Vulkan) when no Mesa >= 24 Vulkan driver is present and
# OpenCV and a C++ compiler for the classical baseline, then runs every test in release mode with the
# `classical` feature (and `fault-injection`, the kill tests' crash points).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install_lavapipe.sh
bash scripts/install_opencv.sh
# The house rules (import circles, function and file lengths): a second, before any build.
if ! command -v python3 >/dev/null 2>&1; then
    echo "test: installing python3-minimal for tools/check_structure.py"
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends python3-minimal >/dev/null
fi
python3 tools/check_structure.py
cargo test --release --features classical,fault-injection "$@"
# The API docs build without a warning (unresolved or private links, stray HTML): about 80 s
# on a fresh 2-core machine.
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps
# The engine builds without the command line (what an embedding application gets with
# `default-features = false`): no clap in the library proper.
cargo check --lib --no-default-features
