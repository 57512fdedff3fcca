#!/usr/bin/env python3
"""Relative-pose statistics of image pairs, side by side: RPNet's real Cambridge pairs and the
pairs RPNet's rule makes on scene folders (e.g. the built-in synthetic scene).

    python3 tools/pair_stats.py --cambridge ../shared/cambridge/KingsCollege ... --scene data/synth-96 ...

Prints a Markdown table of the rotation angle and |t| (median, p90, max) per scene and split,
then the histograms of rotation (10° bins) and of |t| of each test split as shares of its
pairs, as in docs/DATA.md. Relative pose as the paper and RPNet define it (q_rel = q2 q1⁻¹,
t_rel = R2 (c1 − c2)).
"""

import argparse
import random

import numpy as np

from train_pytorch import read_labels, relative, rpnet_pairs

BINS = list(range(0, 100, 10)) + [180]
DIST_BINS = [0, 2, 4, 6, 8, 10, 12, 15, 20, float("inf")]


def frame(fields):
    return ("", np.array(list(map(float, fields[0:3]))), np.array(list(map(float, fields[3:7]))))


def rpnet_list(path):
    """Pairs of an RPNet list: `PATH1 X Y Z W P Q R PATH2 X Y Z W P Q R` after three header lines."""
    pairs = []
    for line in open(path).read().splitlines()[3:]:
        f = line.split()
        if len(f) == 16:
            pairs.append((frame(f[1:8]), frame(f[9:16])))
    return pairs


def rule_pairs(scene, labels):
    frames = read_labels(f"{scene}/{labels}")
    return [(frames[a], frames[b]) for a, b in rpnet_pairs(frames, random.Random(1))]


def stats(pairs):
    rel = [relative(a, b) for a, b in pairs]
    rot = np.array([np.degrees(2 * np.arccos(min(1.0, abs(q[0])))) for _, q in rel])
    dist = np.array([np.linalg.norm(t) for t, _ in rel])
    return rot, dist


def row(name, split, rot, dist):
    p = lambda a, k: np.percentile(a, k)
    return (f"| {name} | {split} | {len(rot)} | {np.median(rot):.1f} / {p(rot, 90):.1f} / {rot.max():.1f} "
            f"| {np.median(dist):.2f} / {p(dist, 90):.2f} |")


def histogram(sets, which, bins, labels):
    """Shares of each test split's pairs per bin of rotation (which=0) or distance (1)."""
    print("| scene (test pairs) | " + " | ".join(labels) + " |")
    print("|---|" + "---:|" * len(labels))
    for name, split, values in sets:
        if split == "test":
            counts, _ = np.histogram(values[which], bins=bins)
            print(f"| {name} | " + " | ".join(f"{100 * c / len(values[which]):.0f} %" for c in counts) + " |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cambridge", nargs="*", default=[], help="Cambridge scene folders with RPNet's lists")
    ap.add_argument("--scene", nargs="*", default=[], help="scene folders in the Cambridge format (RPNet's rule)")
    a = ap.parse_args()
    sets = []
    for d in a.cambridge:
        name = d.rstrip("/").split("/")[-1]
        train = rpnet_list(f"{d}/train_set.txt") + rpnet_list(f"{d}/validation_set.txt")
        sets.append((name, "train", stats(train)))
        sets.append((name, "test", stats(rpnet_list(f"{d}/test_set.txt"))))
    for d in a.scene:
        name = d.rstrip("/").split("/")[-1]
        sets.append((name, "train", stats(rule_pairs(d, "dataset_train.txt"))))
        sets.append((name, "test", stats(rule_pairs(d, "dataset_test.txt"))))
    print("| scene | split | pairs | rotation median / p90 / max (°) | \\|t\\| median / p90 |")
    print("|---|---|---:|---|---|")
    for name, split, (rot, dist) in sets:
        print(row(name, split, rot, dist))
    print()
    histogram(sets, 0, BINS, [f"{lo}–{hi}°" for lo, hi in zip(BINS[:-1], BINS[1:])])
    print()
    histogram(sets, 1, DIST_BINS, [f"{lo:g}–{hi:g} m" for lo, hi in zip(DIST_BINS[:-2], DIST_BINS[1:-1])]
              + [f"≥ {DIST_BINS[-2]:g} m"])

if __name__ == "__main__":
    main()
