#!/usr/bin/env bash
# Fuzzes the parsers of user files (fuzz/fuzz_targets/): each target runs for SECONDS
# (default 120) from small seed inputs. Needs a nightly toolchain (`rustup toolchain install
# nightly`) and cargo-fuzz (installed here if missing). A crash stops the run and leaves the
# input in fuzz/artifacts/<target>/: turn it into a regression test in kernels_tests/data.rs.
#   scripts/fuzz.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-120}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(cambridge_labels pair_lists colmap_text colmap_binary weights)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked

seed() { mkdir -p "fuzz/corpus/$1"; cat >"fuzz/corpus/$1/$2"; }
head -n 12 ../shared/cambridge/ShopFacade/dataset_train.txt 2>/dev/null | sed '1s/^/\x00/' | seed cambridge_labels shop ||
    true
printf '\x00Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\nseq1/frame00001.png 1 2 3 1 0 0 0\n' |
    seed cambridge_labels minimal
printf 'seq1/frame00001.png seq1/frame00009.png\n# comment\nseq2/frame00001.png seq2/frame00002.png\n' | seed pair_lists plain
printf 'h\nh\nh\n/x/Scene/seq1/frame00001.png 1 2 3 1 0 0 0 /x/Scene/seq1/frame00002.png 1 2 3 1 0 0 0\n' |
    seed pair_lists rpnet
printf '# Image list\n1 1 0 0 0 0.5 0.1 2 1 seq1/frame00001.png\n10 20 1\n2 0.9 0.1 0 0 1 1 1 1 seq1/frame00002.png\n\n' |
    seed colmap_text images
printf '# Camera list\n1 SIMPLE_RADIAL 480 270 400 240 135 0.01\n2 PINHOLE 640 480 500 500 320 240\n' | seed colmap_text cameras
python3 - <<'PY'
import struct, os
os.makedirs("fuzz/corpus/colmap_binary", exist_ok=True)
img = struct.pack("<Q", 1) + struct.pack("<i4d3di", 1, 1, 0, 0, 0, 0.5, 0.1, 2, 1) + b"seq1/frame00001.png\0"
img += struct.pack("<Q", 1) + struct.pack("<ddq", 10.0, 20.0, -1)
open("fuzz/corpus/colmap_binary/images", "wb").write(img)
cam = struct.pack("<Q", 1) + struct.pack("<iiQQ", 1, 2, 480, 270) + struct.pack("<4d", 400, 240, 135, 0.01)
open("fuzz/corpus/colmap_binary/cameras", "wb").write(cam)
PY
mkdir -p fuzz/corpus/weights
cp kernels_tests/fixtures/activation_relu.safetensors fuzz/corpus/weights/

for t in "${targets[@]}"; do
    echo "== fuzzing $t for ${seconds} s"
    cargo +nightly fuzz run "$t" -- -max_total_time="$seconds" -rss_limit_mb=4096 -max_len=65536
done
