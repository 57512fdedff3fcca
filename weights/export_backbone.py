#!/usr/bin/env python3
"""Writes the backbone (`features.*`) of a RelMobNet state_dict saved by `tools/train_pytorch.py
--save` as an f16 safetensors file in torchvision's names, for `relmobnet train --weights`,
with how it was made in its metadata (`relmobnet.pretraining.*`) computed from the runs' own
JSON lines (`train_pytorch.py --json-out`): each phase's command, steps, time and final
held-out medians against its mean-pose baseline, and the commit of this checkout.

    python3 weights/export_backbone.py pre.pt --out weights/FILE.safetensors \\
        --phase turning=turn.json --phase "walks and turns"=pre.json \\
        --data "worlds 1-4 (never the built-in square, world 0): ..."
"""

import argparse
import json
import subprocess
import sys

import torch
from safetensors.torch import save_file


def read_phase(path):
    """The config row and the final evaluation of one run's JSON lines."""
    rows = [json.loads(line) for line in open(path)]
    config = next((r for r in rows if r.get("phase") == "config"), None)
    evals = [r for r in rows if r.get("phase") != "config"]
    if config is None or not evals:
        sys.exit(f"{path}: not a train_pytorch.py --json-out file with its config row and an evaluation")
    return config, evals[-1]


def steps_of(args):
    stage2 = args["stage2_steps"] if args.get("stage2_steps") is not None else args["steps"]
    if args.get("stages", 2) == 1 or args.get("one_stage"):
        return f"{args['steps']} (stage 1)"
    return f"{args['steps']} (stage 1) + {stage2} (stage 2)"


def heldout_of(name, config, final):
    text = (f"{name}: median R {final['median_r_deg']:.2f} deg vs mean-pose {config['baseline_r_deg']:.2f}")
    if final["median_t"] == final["median_t"]:  # not NaN: a metric stage was evaluated
        text += f", median t {final['median_t']:.2f} m vs {config['baseline_t']:.2f}"
    return text + f" ({config['test_pairs']} held-out pairs)"


def commit():
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, check=True).stdout.strip()
        return head.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"


def metadata(phases, data):
    read = [(name, *read_phase(path)) for name, path in phases]
    return {
        "relmobnet.pretraining.source": "tools/train_pytorch.py (the PyTorch twin of relmobnet train): "
                                        + ", then ".join(name for name, _, _ in read),
        "relmobnet.pretraining.command": "; ".join(
            f"{name}: python3 tools/train_pytorch.py {' '.join(c['argv'])}" for name, c, _ in read),
        "relmobnet.pretraining.data": data,
        "relmobnet.pretraining.steps": " + ".join(f"{steps_of(c['args'])} {name}" for name, c, _ in read),
        "relmobnet.pretraining.seconds": " + ".join(
            f"{f['seconds']:.0f} ({name}, {c['args']['threads']} threads)" for name, c, f in read),
        "relmobnet.pretraining.heldout": "; ".join(heldout_of(name, c, f) for name, c, f in read),
        "relmobnet.pretraining.commit": commit(),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("state_dict")
    ap.add_argument("--out", required=True)
    ap.add_argument("--phase", action="append", required=True, metavar="NAME=RUN.json",
                    help="a phase of the pretraining and its train_pytorch.py --json-out file, in order")
    ap.add_argument("--data", required=True, help="the scenes, beginning 'worlds N-M' and saying "
                                                  "'never the built-in square, world 0'")
    a = ap.parse_args()
    phases = []
    for p in a.phase:
        name, sep, path = p.partition("=")
        if not sep:
            sys.exit(f"--phase {p}: expected NAME=RUN.json")
        phases.append((name, path))
    state = torch.load(a.state_dict)
    backbone = {}
    for k, v in state.items():
        if not k.startswith("features."):
            continue
        # Counters stay integers; every float tensor goes to f16 (the engine converts on load).
        backbone[k] = v.contiguous() if not v.is_floating_point() else v.to(torch.float16).contiguous()
    meta = {"format": "pt", **metadata(phases, a.data)}
    save_file(backbone, a.out, metadata=meta)
    print(f"{len(backbone)} tensors to {a.out}")
    for k, v in meta.items():
        print(f"  {k}: {v}")


if __name__ == "__main__":
    main()
