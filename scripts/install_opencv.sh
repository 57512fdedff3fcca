#!/usr/bin/env bash
# Installs what the `classical` feature (the SIFT + LMedS baseline through OpenCV) needs to
# build: OpenCV's headers and libraries (4.x, SIFT in features2d; Debian 12 ships 4.6), found
# by pkg-config, and a C++ compiler for the small shim build.rs compiles against them.
set -euo pipefail

have() {
    pkg-config --exists opencv4 2>/dev/null && command -v c++ >/dev/null 2>&1
}

if have; then
    echo "opencv: OpenCV $(pkg-config --modversion opencv4) and $(c++ --version | head -1) already installed"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "opencv: no apt-get here; install OpenCV >= 4.4 development files, pkg-config and a C++ compiler with your package manager" >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends libopencv-dev pkg-config g++ >/dev/null
have || { echo "opencv: installed, but pkg-config's opencv4 or a C++ compiler is still missing" >&2; exit 1; }
echo "opencv: installed OpenCV $(pkg-config --modversion opencv4) and $(c++ --version | head -1)"
