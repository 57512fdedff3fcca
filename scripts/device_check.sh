#!/usr/bin/env bash
# The ready check for a machine with a real GPU. Two steps, because such a machine may have
# no network and no Rust toolchain:
#
#   scripts/device_check.sh prepare            # here: build the CLI and the test binaries
#                                              # into dist/device/ (ignored by git)
#   scripts/device_check.sh [--accept-software] [--out FILE] [--steps N] [--size HxW]
#                           [--batches "8 64"] [--no-tests]
#                                              # there, in a copy of the repository with
#                                              # dist/device/: installs nothing, downloads nothing
#
# The check reports the Vulkan loader and ICD files it finds and the adapters wgpu sees,
# picks the first adapter that is not software (lavapipe, SwiftShader), runs the whole test
# suite on it (RELMOBNET_ADAPTER), `relmobnet bench --json` at 480×270 with batch 8 and
# batch 64 (the paper's), and tools/bench_pytorch.py on CUDA when torch sees a CUDA device,
# and writes every figure into one JSON (default dist/device_check.json). Every step runs
# under a time limit. With no GPU adapter it exits 2 with a message, unless
# --accept-software makes it run on the software adapter (to try the script itself).
set -euo pipefail
cd "$(dirname "$0")/.."
bundle=dist/device

prepare() {
    cargo build --release --bin relmobnet
    rm -rf "$bundle" && mkdir -p "$bundle"
    cp target/release/relmobnet "$bundle/"
    # The test binaries find their fixtures through the path they were built in.
    cargo test --release --no-run --message-format=json 2>/dev/null |
        python3 -c 'import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("profile", {}).get("test") and m.get("executable"):
        print(m["executable"])' >"$bundle/tests.txt"
    while read -r exe; do cp "$exe" "$bundle/"; done <"$bundle/tests.txt"
    pwd >"$bundle/built_in.txt"
    git rev-parse HEAD >"$bundle/commit.txt" 2>/dev/null || echo unknown >"$bundle/commit.txt"
    echo "prepared $(ls "$bundle" | wc -l) files in $bundle (built in $(pwd), commit $(cat "$bundle/commit.txt"))"
}

if [[ "${1:-}" == prepare ]]; then
    prepare
    exit 0
fi

accept_software=0
out=dist/device_check.json
steps=5
size=270x480
batches="8 64"
run_tests=1
while [[ $# -gt 0 ]]; do
    case "$1" in
    --accept-software) accept_software=1 ;;
    --out) out=$2 && shift ;;
    --steps) steps=$2 && shift ;;
    --size) size=$2 && shift ;;
    --batches) batches=$2 && shift ;;
    --no-tests) run_tests=0 ;;
    *) echo "error: unknown option $1 (see the head of $0)" >&2 && exit 64 ;;
    esac
    shift
done
[[ -x "$bundle/relmobnet" ]] || {
    echo "error: $bundle/relmobnet is missing: run \`scripts/device_check.sh prepare\` on a machine with cargo first" >&2
    exit 64
}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
relmobnet=$bundle/relmobnet

# The loader, the ICDs, the driver.
{
    echo "loader: $( (ldconfig -p 2>/dev/null | grep -o 'libvulkan\.so\.1 .*' | head -1) || true)"
    for d in /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/share/vulkan/icd.d /usr/local/nvidia/share/vulkan/icd.d; do
        [[ -d "$d" ]] && ls "$d"/*.json 2>/dev/null | sed 's/^/icd: /'
    done
    [[ -n "${VK_DRIVER_FILES:-}${VK_ICD_FILENAMES:-}" ]] && echo "icd (environment): ${VK_DRIVER_FILES:-}${VK_ICD_FILENAMES:-}"
    command -v nvidia-smi >/dev/null && nvidia-smi -L 2>/dev/null | sed 's/^/nvidia-smi: /'
} >"$work/loader.txt" || true
cat "$work/loader.txt"

# The adapters, and the GPU to use.
if ! timeout 60 "$relmobnet" adapters --json >"$work/adapters.json" 2>"$work/adapters.err"; then
    echo "error: listing the adapters failed or took over 60 s: $(tail -3 "$work/adapters.err")" >&2
    exit 2
fi
pick=$(python3 - "$work/adapters.json" "$accept_software" <<'PY'
import json, sys
adapters = json.load(open(sys.argv[1]))
accept = sys.argv[2] == "1"
for a in adapters:
    print(f"adapter: {a['name']} ({a['backend']}, {a['device_type']}, {a['driver']})", file=sys.stderr)
gpus = [a for a in adapters if not a["software"]] or ([a for a in adapters] if accept else [])
print(gpus[0]["name"] if gpus else "")
PY
)
if [[ -z "$pick" ]]; then
    echo "error: no GPU adapter: wgpu sees only software adapters or none (see above)." >&2
    echo "       Bring a Vulkan loader and the GPU's ICD (docs in README, 'Real GPUs'), or pass --accept-software to run the check on the software adapter anyway." >&2
    exit 2
fi
echo "using adapter: $pick"
export RELMOBNET_ADAPTER=$pick

# The test binaries read fixtures through the folder they were built in.
built_in=$(cat "$bundle/built_in.txt")
if [[ "$built_in" != "$(pwd)" && ! -e "$built_in" ]]; then
    mkdir -p "$(dirname "$built_in")" && ln -s "$(pwd)" "$built_in" ||
        { echo "error: the tests need $built_in (where they were built); could not link it to $(pwd)" >&2 && exit 2; }
fi
# The CLI tests run the binary where cargo built it.
[[ -x "$built_in/target/release/relmobnet" ]] || { mkdir -p "$built_in/target/release" && cp "$bundle/relmobnet" "$built_in/target/release/"; }

tests_rc=0
: >"$work/tests.log"
while [[ $run_tests == 1 ]] && read -r exe; do
    name=$(basename "$exe")
    echo "running tests: $name"
    timeout 900 "$bundle/$name" --test-threads 2 >>"$work/tests.log" 2>&1 || tests_rc=$?
done <"$bundle/tests.txt"
grep -E "^test result:" "$work/tests.log" || true

height=${size%x*}
width=${size#*x}
for batch in $batches; do
    echo "bench: ${width}×${height}, batch $batch"
    timeout 600 "$relmobnet" bench --height "$height" --width "$width" --batch "$batch" --steps "$steps" --json \
        >"$work/bench-$batch.json" 2>"$work/bench-$batch.err" || echo "{\"error\":\"rc $?: $(tail -1 "$work/bench-$batch.err" | tr -d '"\\')\"}" >"$work/bench-$batch.json"
done

torch_out='null'
if timeout 120 python3 -c "import torch, torchvision, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
    for batch in $batches; do
        echo "PyTorch on CUDA: ${width}×${height}, batch $batch"
        (cd tools && timeout 600 python3 bench_pytorch.py --device cuda --height "$height" --width "$width" --batch "$batch" --steps "$steps" --json) \
            >"$work/torch-$batch.json" 2>"$work/torch-$batch.err" || echo '{"error":"failed, see stderr"}' >"$work/torch-$batch.json"
    done
    torch_out=present
else
    echo "PyTorch on CUDA: not available here (torch missing or no CUDA device); skipped and recorded as null"
fi

mkdir -p "$(dirname "$out")"
python3 - "$work" "$out" "$tests_rc" "$torch_out" "$(cat "$bundle/commit.txt")" "$pick" "$run_tests" "$size" "$batches" <<'PY'
import json, re, sys, pathlib
work, out, tests_rc, torch_out, commit, pick, run_tests, size, batches = sys.argv[1:]
batches = batches.split()
w = pathlib.Path(work)
log = (w / "tests.log").read_text(errors="replace")
counts = [tuple(map(int, m)) for m in re.findall(r"test result: \w+\. (\d+) passed; (\d+) failed; (\d+) ignored", log)]
report = {
    "commit": commit,
    "adapter": pick,
    "loader": (w / "loader.txt").read_text().splitlines(),
    "adapters": json.loads((w / "adapters.json").read_text()),
    "tests": None if run_tests == "0" else {"exit_code": int(tests_rc), "passed": sum(c[0] for c in counts), "failed": sum(c[1] for c in counts),
              "ignored": sum(c[2] for c in counts),
              "failures": re.findall(r"^---- (\S+) ", log, re.M)},
    "bench": {f"{size}_b{b}": json.loads((w / f"bench-{b}.json").read_text() or "{}") for b in batches},
    "pytorch_cuda": {f"{size}_b{b}": json.loads((w / f"torch-{b}.json").read_text() or "{}") for b in batches}
    if torch_out == "present" else None,
}
pathlib.Path(out).write_text(json.dumps(report, indent=1) + "\n")
t = report["tests"]
print("tests: not run (--no-tests)" if t is None else f"tests: {t['passed']} passed, {t['failed']} failed (exit {t['exit_code']})")
for k, v in report["bench"].items():
    print(f"bench {k}: " + (f"{v['train_pairs_per_s']:.2f} training pairs/s, {v['inference_pairs_per_s']:.2f} inference pairs/s" if "train_pairs_per_s" in v else str(v)))
for k, v in (report["pytorch_cuda"] or {}).items():
    print(f"pytorch cuda {k}: " + (f"NCHW {v['nchw_train']:.2f} training, {v['nchw_inference']:.2f} inference pairs/s" if "nchw_train" in v else str(v)))
print(f"written: {out}")
PY
exit "$tests_rc"
