#!/usr/bin/env python3
"""Recomputes an odometry folder's figures with the `evo` package (pip install evo) from its
TUM files and compares them with odometry.csv: an independent implementation of the same
definitions (ATE after a Sim(3) and an SE(3) Umeyama alignment, RPE per step with a delta of
one pose, translation and rotation angle). Not a dependency of the crate: a check.

    python3 tools/check_odometry_evo.py runs/synth-170x96-report/odometry

Prints one line per sequence and estimator, and exits 1 if any figure differs by more than
1e-6 relative (plus 1e-9 absolute).
"""

import csv
import os
import sys

from evo.core import metrics, sync  # noqa: F401  (sync: evo's association, not needed: same stamps)
from evo.core.metrics import PoseRelation, Unit
from evo.tools import file_interface


def ape_rmse(truth, estimate, scale):
    est = estimate.__class__(poses_se3=estimate.poses_se3, timestamps=estimate.timestamps)
    est.align(truth, correct_scale=scale)
    m = metrics.APE(PoseRelation.translation_part)
    m.process_data((truth, est))
    return m.get_statistic(metrics.StatisticsType.rmse)


def rpe(truth, estimate, relation):
    m = metrics.RPE(relation, delta=1, delta_unit=Unit.frames, all_pairs=False)
    m.process_data((truth, estimate))
    return m.get_statistic(metrics.StatisticsType.rmse), m.get_statistic(metrics.StatisticsType.median)


def main():
    folder = sys.argv[1]
    rows = list(csv.DictReader(open(os.path.join(folder, "odometry.csv"))))
    bad = 0
    for row in rows:
        if row["sequence"] == "all":
            continue
        seq, who = row["sequence"], row["estimator"]
        truth = file_interface.read_tum_trajectory_file(os.path.join(folder, f"{seq}_truth.tum"))
        est = file_interface.read_tum_trajectory_file(os.path.join(folder, f"{seq}_{who}.tum"))
        t_rmse, t_median = rpe(truth, est, PoseRelation.translation_part)
        r_rmse, r_median = rpe(truth, est, PoseRelation.rotation_angle_deg)
        ours_vs_evo = [
            ("ate_sim_rmse", ape_rmse(truth, est, True)),
            ("ate_rigid_rmse", ape_rmse(truth, est, False)),
            ("rpe_t_rmse", t_rmse),
            ("rpe_t_median", t_median),
            ("rpe_r_rmse_deg", r_rmse),
            ("rpe_r_median_deg", r_median),
        ]
        diffs = []
        for name, theirs in ours_vs_evo:
            ours = float(row[name])
            ok = abs(ours - theirs) <= 1e-6 * abs(theirs) + 1e-9
            bad += not ok
            diffs.append(f"{name} {ours:.6g}{'' if ok else ' != evo ' + format(theirs, '.6g')}")
        print(f"{seq} {who}: " + ", ".join(diffs))
    print("all figures agree with evo" if bad == 0 else f"{bad} figures differ from evo")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
