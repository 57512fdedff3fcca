#!/usr/bin/env python3
"""Where a step's time goes as the planes shrink: per kernel family, the profiled time of one
training step and one inference (every dispatch synchronised, `relmobnet bench --profile`)
at several input sizes, fitted as time = a + b·pixels (a: what the family costs whatever the
size, the small planes' overhead; b: its cost per input pixel). Also the 170×96 step with
one llvmpipe thread against two (how well both cores are used) and batch 16 against 8.

    python3 tools/kernel_costs.py [--bin target/release/relmobnet] [--out FILE.json]

Run it on a quiet machine: it is a benchmark. Prints Markdown tables (docs/PERFORMANCE.md).
"""

import argparse
import json
import os
import subprocess

SHAPES = [(96, 170), (135, 240), (270, 480)]


def bench(binary, h, w, batch, threads=None):
    env = dict(os.environ)
    if threads:
        env["LP_NUM_THREADS"] = str(threads)
    cmd = [binary, "bench", "--height", str(h), "--width", str(w), "--batch", str(batch), "--steps", "2",
           "--json", "--profile"]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def families(rows):
    fam = {}
    for r in rows:
        name = r["kernel"].split("::")[0]
        s, n = fam.get(name, (0.0, 0))
        fam[name] = (s + r["s"], n + r["dispatches"])
    return fam


def fit(xs, ys):
    """Least squares y = a + b·x."""
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx
    return my - b * mx, b


def fit_table(runs, what):
    pixels = [r["height"] * r["width"] for r in runs]
    fams = [families(r["profile"][what]) for r in runs]
    names = sorted(set().union(*fams), key=lambda k: -fams[0].get(k, (0, 0))[0])
    head = " | ".join(f"{r['width']}×{r['height']} (ms)" for r in runs)
    print(f"\n{what}, batch {runs[0]['batch']} pairs: per family, ms, and the fit a + b·pixels")
    print(f"| family | {head} | a (ms) | b (ms per 1 000 px) | a's share at {runs[0]['width']}×{runs[0]['height']} |")
    print("|---|" + "---:|" * (len(runs) + 3))
    total = [0.0] * len(runs)
    for name in names:
        ms = [1e3 * f.get(name, (0.0, 0))[0] for f in fams]
        total = [t + m for t, m in zip(total, ms)]
        a, b = fit(pixels, ms)
        share = a / ms[0] if ms[0] > 0 else float("nan")
        print(f"| {name} | " + " | ".join(f"{m:.1f}" for m in ms) + f" | {a:.1f} | {1e3 * b:.2f} | {share:.0%} |")
    a, b = fit(pixels, total)
    print("| **all** | " + " | ".join(f"{m:.1f}" for m in total) + f" | {a:.1f} | {1e3 * b:.2f} | {a / total[0]:.0%} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default="target/release/relmobnet")
    ap.add_argument("--out", help="also write every run's JSON here")
    a = ap.parse_args()
    runs = [bench(a.bin, h, w, 8) for h, w in SHAPES]
    one = bench(a.bin, 96, 170, 8, threads=1)
    b16 = bench(a.bin, 96, 170, 16)
    if a.out:
        json.dump({"shapes": runs, "one_thread": one, "batch16": b16}, open(a.out, "w"), indent=1)
    for what in ("training step", "inference"):
        fit_table(runs, what)
    print("\n170×96: the timed figures (pairs/s), two llvmpipe threads against one, batch 8 against 16")
    print("| run | training pairs/s | inference pairs/s |")
    print("|---|---:|---:|")
    for label, r in (("batch 8, 2 threads", runs[0]), ("batch 8, LP_NUM_THREADS=1", one), ("batch 16, 2 threads", b16)):
        print(f"| {label} | {r['train_pairs_per_s']:.2f} | {r['inference_pairs_per_s']:.2f} |")


if __name__ == "__main__":
    main()
