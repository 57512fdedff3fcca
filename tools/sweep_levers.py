#!/usr/bin/env python3
"""Runs tools/train_pytorch.py over fine-tuning levers and seeds, and tabulates the final
medians against each seed's mean-pose baseline (docs/TRAINING.md's lever table).

    python3 tools/sweep_levers.py SCENE --out DIR [--seeds 1,2,3] [--levers paper,lpft,...]
    python3 tools/sweep_levers.py SCENE --out DIR --table      # the table of what DIR holds

Each run writes DIR/<lever>-s<seed>.json (train_pytorch.py's JSON lines); a finished run is
not run again, so an interrupted sweep resumes where it stopped.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

COMMON = ["--init", "weights/relmobnet_backbone_twin.safetensors", "--steps", "64", "--eval-every", "64",
          "--train-pairs", "512", "--test-pairs", "500", "--recalibrate-pairs", "400"]
LPFT = ["--head-fit", "both", "--head-fit-pairs", "4000", "--head-fit-steps", "2000"]
# Every training pair of the built-in scene (28 800): features of all 3 600 frames cost about
# what 4 000 pairs' (~3 000 frames) do.
ALL = ["--head-fit", "both", "--head-fit-pairs", "30000", "--head-fit-steps", "2000"]
# The main job's default fits: the same pair-visits as LPFT's in a quarter of the steps.
FAST = ["--head-fit", "both", "--head-fit-pairs", "4000", "--head-fit-steps", "500", "--head-fit-batch", "256"]
# The main job's recipe from the engine's shipped backbone, with the frozen comparison (alpha 0).
SHIP = FAST + ["--init", "weights/relmobnet_backbone.safetensors", "--wise", "0,0.5", "--final-fit-pairs", "0",
               "--final-fit-steps", "2000", "--final-fit-lr", "2e-3"]
LEVERS = {
    "paper": [],
    "adam-keep": ["--adam", "keep"],
    "fit-after": ["--head-fit", "after", "--head-fit-pairs", "4000", "--head-fit-steps", "2000"],
    "lpft": LPFT,
    "lpft-refit": LPFT + ["--switch", "refit"],
    "lpft-bb0.3": LPFT + ["--backbone-lr-scale", "0.3"],
    "lpft-freeze6": LPFT + ["--freeze-blocks", "6"],
    "lpft-warm16": LPFT + ["--warmup", "16"],
    "lpft-s2lr3e-4": LPFT + ["--stage2-lr", "3e-4"],
    "lpft-128": LPFT + ["--steps", "128", "--eval-every", "128"],
    "lpft-one": LPFT + ["--one-stage", "--steps", "128", "--eval-every", "128"],
    "paper-one": ["--one-stage", "--steps", "128", "--eval-every", "128"],
    "lpft-ends": ["--head-fit", "first+after", "--head-fit-pairs", "4000", "--head-fit-steps", "2000"],
    "lpft-ends-2k": ["--head-fit", "first+after", "--head-fit-pairs", "2000", "--head-fit-steps", "2000"],
    "lpft-ends-fast": ["--head-fit", "first+after", "--head-fit-pairs", "4000", "--head-fit-steps", "500",
                       "--head-fit-batch", "256"],
    "lpft-fast": FAST,
    "lpft-fast-s2bb0.1": FAST + ["--stage2-backbone-lr-scale", "0.1"],
    "lpft-fast-s2bb0.3": FAST + ["--stage2-backbone-lr-scale", "0.3"],
    "lpft-fast-wise0.5": FAST + ["--wise", "0.5"],
    # The main job's recipe with half as many steps again in stage 2 (where translation is learnt).
    "lpft-fast-wise0.5-s2x96": FAST + ["--wise", "0.5", "--stage2-steps", "96"],
    # The main job's recipe with its final fit on every training pair, 2 000 steps at 2e-3.
    "lpft-fast-wise0.5-final": FAST + ["--wise", "0.5", "--final-fit-pairs", "0", "--final-fit-steps", "2000",
                                       "--final-fit-lr", "2e-3"],
    # The main job's recipe with stage 2's backbone at 0.3 of the heads' rate, and (alpha 0) the
    # final fit on the untouched starting backbone: the frozen comparison, paired within the run.
    "lpft-fast-wise0.5-final-s2bb0.3": FAST + ["--wise", "0,0.5", "--final-fit-pairs", "0", "--final-fit-steps",
                                               "2000", "--final-fit-lr", "2e-3", "--stage2-backbone-lr-scale", "0.3"],
    # The same with every batch-norm recalibration over 200 pairs instead of 400 (a time lever).
    "lpft-fast-wise0.5-final-recal200": FAST + ["--wise", "0.5", "--final-fit-pairs", "0", "--final-fit-steps",
                                                "2000", "--final-fit-lr", "2e-3", "--recalibrate-pairs", "200"],
    # The main job's recipe on the engine's shipped backbone (the one the engine fine-tunes), with
    # the frozen comparison (alpha 0) from the same run; then the same with the fitted rotation
    # head kept fixed through the fine-tuning. (Their --init follows COMMON's, and the last one given wins.)
    "ship-final": FAST + ["--init", "weights/relmobnet_backbone.safetensors", "--wise", "0,0.5",
                          "--final-fit-pairs", "0", "--final-fit-steps", "2000", "--final-fit-lr", "2e-3"],
    "ship-final-qfix": FAST + ["--init", "weights/relmobnet_backbone.safetensors", "--wise", "0,0.5",
                               "--final-fit-pairs", "0", "--final-fit-steps", "2000", "--final-fit-lr", "2e-3",
                               "--fixed-rotation-head"],
    # The same with the stem and blocks 1-7 (features[0..8]) frozen under fixed statistics (their
    # outputs then a function of the image alone: cacheable), at 64 and 128 steps a stage; and the
    # unfrozen recipe at 128 steps a stage.
    "ship-final-f8": SHIP + ["--freeze-blocks", "8", "--frozen-bn", "fixed"],
    "ship-final-f8-128": SHIP + ["--freeze-blocks", "8", "--frozen-bn", "fixed", "--steps", "128",
                                 "--eval-every", "128"],
    "ship-final-128": SHIP + ["--steps", "128", "--eval-every", "128"],
    # The frozen-blocks recipe as the engine runs it: 128 steps a stage over 1 024 training pairs.
    "ship-final-f8-p1024": SHIP + ["--freeze-blocks", "8", "--frozen-bn", "fixed", "--steps", "128",
                                   "--eval-every", "128", "--train-pairs", "1024"],
    # One fine-tuning, four final fits: alpha 1 is lpft-fast itself.
    "lpft-fast-wise": FAST + ["--wise", "0.3,0.5,0.7,1"],
    "lpft-fast-freeze12": FAST + ["--freeze-blocks", "13"],
    "lpft-fast-warm16": FAST + ["--warmup", "16"],
    "lpft-all": ALL,
    "lpft-all-refit": ALL + ["--switch", "refit"],
    "lpft-all-bb0.3": ALL + ["--backbone-lr-scale", "0.3"],
    "lpft-all-s2lr3e-4": ALL + ["--stage2-lr", "3e-4"],
    "lpft-all-fast": ["--head-fit", "both", "--head-fit-pairs", "30000", "--head-fit-steps", "500",
                      "--head-fit-batch", "256"],
    "lpft-all-one": ALL + ["--one-stage", "--steps", "128", "--eval-every", "128"],
}


def rows(path):
    return [json.loads(line) for line in open(path)] if os.path.exists(path) else []


def finished(path, lever):
    r = rows(path)
    args = LEVERS[lever]
    fits_after = "--head-fit" in args and args[args.index("--head-fit") + 1] in ("after", "both", "first+after")
    want = "final-head-fit" if fits_after else "train"
    return bool(r) and r[-1]["phase"] == want and r[-1]["stage"] == 2


def table(out, levers, seeds):
    print("| lever | t ratio per seed | mean t | R ratio per seed | mean R |")
    print("|---|---|---:|---|---:|")
    for lever in levers:
        runs = [rows(f"{out}/{lever}-s{s}.json") for s in seeds]
        alphas = sorted({r["wise"] for run in runs for r in run if "wise" in r})
        for alpha in alphas or [None]:
            if alpha is None:
                finals = [run[-1] for run in runs if run]
            else:
                finals = [[r for r in run if r.get("wise") == alpha and r["phase"] == "final-head-fit"] for run in runs]
                finals = [f[-1] for f in finals if f]
            if finals:
                table_row(lever if alpha is None else f"{lever} (alpha {alpha:g})", finals)


def table_row(lever, finals):
    t = [f["t_ratio"] for f in finals]
    r = [f["r_ratio"] for f in finals]
    sd = lambda v: f" (sd {statistics.stdev(v):.2f})" if len(v) > 1 else ""
    print(f"| {lever} | {' / '.join(f'{v:.2f}' for v in t)} | {statistics.mean(t):.2f}{sd(t)} "
          f"| {' / '.join(f'{v:.2f}' for v in r)} | {statistics.mean(r):.2f}{sd(r)} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--levers", default=",".join(LEVERS))
    ap.add_argument("--threads", default="2")
    ap.add_argument("--table", action="store_true")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    levers = a.levers.split(",")
    unknown = [lv for lv in levers if lv not in LEVERS]
    if unknown:
        sys.exit(f"unknown levers {unknown}; known: {', '.join(LEVERS)}")
    os.makedirs(a.out, exist_ok=True)
    here = os.path.dirname(os.path.abspath(__file__))
    if not a.table:
        for lever in levers:
            for seed in seeds:
                path = f"{a.out}/{lever}-s{seed}.json"
                if finished(path, lever):
                    continue
                cmd = [sys.executable, f"{here}/train_pytorch.py", a.scene, *COMMON, *LEVERS[lever],
                       "--seed", str(seed), "--threads", a.threads, "--json-out", path]
                print(" ".join(cmd), flush=True)
                subprocess.run(cmd, check=True, cwd=os.path.dirname(here), stdout=subprocess.DEVNULL)
    table(a.out, levers, seeds)


if __name__ == "__main__":
    main()
