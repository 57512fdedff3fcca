#!/usr/bin/env python3
"""Independent relative-pose labels for a sample of pairs (numpy only), for the data tests.

    python3 tools/relative_labels.py SCENE_DIR PAIR_LIST SPLIT_LABELS [N]

Reads a Cambridge label file and an RPNet pair list and prints, for the first N pairs,
`name1 name2 tx ty tz qw qx qy qz`, with q_rel = q2 ⊗ q1⁻¹ and t_rel = R2 (c1 − c2)
(RPNet's formulas), the quaternion in the w ≥ 0 hemisphere. Written without the project's
code so the two implementations check each other.
"""

import sys

import numpy as np


def quat_to_matrix(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def main():
    scene_dir, pair_list, labels = sys.argv[1:4]
    n = int(sys.argv[4]) if len(sys.argv) > 4 else 10
    poses = {}
    for line in open(f"{scene_dir}/{labels}").read().splitlines()[3:]:
        f = line.split()
        if len(f) == 8:
            poses[f[0]] = (np.array(list(map(float, f[1:4]))), np.array(list(map(float, f[4:8]))))
    count = 0
    for line in open(f"{scene_dir}/{pair_list}").read().splitlines()[3:]:
        f = line.split()
        if len(f) != 16:
            continue
        a = "/".join(f[0].split("/")[-2:])
        b = "/".join(f[8].split("/")[-2:])
        (c1, q1), (c2, q2) = poses[a], poses[b]
        q1, q2 = q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2)
        q1_inv = np.array([q1[0], -q1[1], -q1[2], -q1[3]])
        q = quat_mul(q2, q1_inv)
        q = q / np.linalg.norm(q)
        if q[0] < 0:
            q = -q
        t = quat_to_matrix(q2) @ (c1 - c2)
        print(a, b, *[f"{v:.9f}" for v in (*t, *q)])
        count += 1
        if count == n:
            break


if __name__ == "__main__":
    main()
