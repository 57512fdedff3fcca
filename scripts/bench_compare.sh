#!/usr/bin/env bash
# Side by side with PyTorch on the same CPU: runs `relmobnet bench --json` and
# tools/bench_pytorch.py --json alternately ROUNDS times per shape and prints the median
# ratio ours ÷ PyTorch (pairs/s) against PyTorch's default NCHW and its best configuration.
# Inference is compared with the batch norms folded into the convolutions once on both sides
# (fixed weights); the per-round lines add ours folding per batch against PyTorch unfolded.
# Run it on a quiet machine (any other load skews both sides).
#   scripts/bench_compare.sh [ROUNDS] [PYTHON]      (PYTHON: one with torch, torchvision, safetensors)
# Shapes: 270×480 batch 8 and 135×240 batch 32, as in docs/PERFORMANCE.md, and the main job's
# own 96×170 batch 8.
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
python=${2:-python3}
[[ "$rounds" =~ ^[1-9][0-9]*$ ]] || {
    echo "error: ROUNDS must be a whole number of at least 1, got '$rounds'" >&2
    exit 1
}
"$python" -c "import torch, torchvision, safetensors" 2>/dev/null || {
    echo "error: $python cannot import torch, torchvision and safetensors (pip install torch torchvision safetensors)" >&2
    exit 1
}
cargo build --release --quiet --bin relmobnet
out=runs/bench-compare-$(date +%Y%m%d-%H%M%S) # the raw JSON of every run stays here
mkdir -p "$out"
shapes=("270 480 8" "135 240 32" "96 170 8") # height width batch (heights distinct: they name the files)
# One discarded run per shape first: on a fresh machine the first process's timed step also
# paid first-use costs (a 90 s step where the next process took 9 s at 480×270 batch 8).
for shape in "${shapes[@]}"; do
    read -r h w b <<<"$shape"
    target/release/relmobnet bench --height "$h" --width "$w" --batch "$b" --steps 1 --json >"$out/warm-up-$h.json"
done
for shape in "${shapes[@]}"; do
    read -r h w b <<<"$shape"
    for r in $(seq 1 "$rounds"); do
        target/release/relmobnet bench --height "$h" --width "$w" --batch "$b" --steps 3 --json \
            >"$out/ours-$h-$r.json"
        (cd tools && "$python" bench_pytorch.py --height "$h" --width "$w" --batch "$b" --steps 3 --json) \
            >"$out/torch-$h-$r.json"
    done
done
"$python" - "$out" "$rounds" "${shapes[@]}" <<'PY'
import json, statistics, sys
out, rounds = sys.argv[1], int(sys.argv[2])
shapes = [tuple(int(v) for v in shape.split()) for shape in sys.argv[3:]]
print("| shape | ours train | PyTorch NCHW | ratio | PyTorch best | ratio | ours inference | PyTorch NCHW | ratio | PyTorch best | ratio |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
memory = []
spread = []  # the rounds behind each median: runs an hour apart differ by ±10 %
for h, w, b in shapes:
    ours = [json.load(open(f"{out}/ours-{h}-{r}.json")) for r in range(1, rounds + 1)]
    torch = [json.load(open(f"{out}/torch-{h}-{r}.json")) for r in range(1, rounds + 1)]
    cells = []
    # Inference on both sides with the batch norms folded once (weights fixed).
    for ok, tk in (("train_pairs_per_s", "train"), ("inference_pairs_per_s", "inference_folded")):
        mine = [o[ok] for o in ours]
        nchw = [t[f"nchw_{tk}"] for t in torch]
        best = [t[f"best_{tk.removesuffix('_folded')}"] for t in torch]
        ratio_nchw = statistics.median(m / n for m, n in zip(mine, nchw))
        ratio_best = statistics.median(m / n for m, n in zip(mine, best))
        cells += [f"{statistics.median(mine):.2f}", f"{statistics.median(nchw):.2f}", f"{ratio_nchw:.3f}",
                  f"{statistics.median(best):.2f}", f"{ratio_best:.3f}"]
    print(f"| {w}×{h} b{b} | " + " | ".join(cells) + " |")
    spread.append(f"{w}×{h} b{b} per-round ratios to NCHW: training "
                  + ", ".join(f"{o['train_pairs_per_s'] / t['nchw_train']:.3f}" for o, t in zip(ours, torch))
                  + "; inference (folded once) "
                  + ", ".join(f"{o['inference_pairs_per_s'] / t['nchw_inference_folded']:.3f}" for o, t in zip(ours, torch))
                  + "; inference folding per batch against PyTorch's unfolded "
                  + ", ".join(f"{o['inference_refolding_pairs_per_s'] / t['nchw_inference']:.3f}" for o, t in zip(ours, torch)))
    rss = (statistics.median(o["process_peak_rss_mib"] for o in ours), statistics.median(t["peak_rss_mib"] for t in torch))
    memory.append(f"peak RSS at {w}×{h} b{b}: ours {rss[0]:.0f} MiB, PyTorch {rss[1]:.0f} MiB (its four configurations in one process)")
print("\n" + "\n".join(spread))
print("\n" + "\n".join(memory))
print(f"\n(pairs/s, median of {rounds} alternating rounds; ratio = ours ÷ PyTorch, median of the per-round ratios)")
print("adapter:", ours[0]["adapter"], "| torch", torch[0]["torch"])
PY
