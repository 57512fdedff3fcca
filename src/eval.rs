//! Evaluation on the CPU: per-pair errors, per-scene medians, means and shares under
//! thresholds, the mean-pose baseline, and tables (Markdown, CSV) like the paper's
//! Tables 1 and 2. No wgpu here.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use glam::{DQuat, DVec3};

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::pose::{self, RelPose};

/// Translation thresholds (m) and rotation thresholds (°) for the "share under" columns.
pub const T_THRESHOLDS: [f64; 4] = [0.25, 0.5, 1.0, 2.0];
pub const R_THRESHOLDS: [f64; 3] = [2.0, 5.0, 10.0];

/// One evaluated pair.
/// One row of `metrics.csv`: a finished epoch's losses and held-out medians.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub stage: String,
    pub epoch: usize,
    pub train_loss: f64,
    pub test_loss: f64,
    pub median_t: f64,
    pub median_r: f64,
    pub seconds: f64,
}

/// One training step's loss, its two terms apart, per pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub stage: String,
    pub epoch: usize,
    /// The step within its epoch, from 1.
    pub step: usize,
    /// Mean of ‖t̂ − t‖ over the step's pairs (in the stage's translation units).
    pub translation: f64,
    /// Mean of ‖q̂ − q‖ over the step's pairs.
    pub rotation: f64,
}

/// A finished model's evaluation, for the report and the figures.
pub struct ModelReport {
    pub label: String,
    pub results: Vec<PairResult>,
    pub summaries: Vec<Summary>,
    pub history: Vec<EpochRecord>,
    /// Every training step's loss terms (empty for what was not trained here).
    pub steps: Vec<StepRecord>,
}

#[derive(Clone, Debug)]
pub struct PairResult {
    pub scene: String,
    pub name1: String,
    pub name2: String,
    pub t_true: [f64; 3],
    pub q_true: [f64; 4],
    pub t_pred: [f64; 3],
    /// Normalised prediction (w ≥ 0).
    pub q_pred: [f64; 4],
    pub t_error: f64,
    pub r_error_deg: f64,
    pub direction_error_deg: f64,
}

impl PairResult {
    pub fn new(
        scene: &str,
        name1: &str,
        name2: &str,
        truth: &RelPose,
        t_pred: [f64; 3],
        q_pred_raw: [f64; 4],
    ) -> PairResult {
        let t_true = truth.translation.to_array();
        let q_true = pose::wxyz(truth.rotation);
        let n = q_pred_raw.iter().map(|v| v * v).sum::<f64>().sqrt();
        let mut q_pred = if n > 0.0 { q_pred_raw.map(|v| v / n) } else { [1.0, 0.0, 0.0, 0.0] };
        if q_pred[0] < 0.0 {
            q_pred = q_pred.map(|v| -v);
        }
        PairResult {
            scene: scene.to_string(),
            name1: name1.to_string(),
            name2: name2.to_string(),
            t_true,
            q_true,
            t_pred,
            q_pred,
            t_error: pose::translation_error(t_pred, t_true),
            r_error_deg: pose::rotation_error_deg(q_pred_raw, q_true),
            direction_error_deg: pose::direction_error_deg(t_pred, t_true),
        }
    }
}

/// Summary of one scene (or "all").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub scene: String,
    pub pairs: usize,
    pub median_t: f64,
    pub median_r: f64,
    pub mean_t: f64,
    pub mean_r: f64,
    /// Over the pairs with a direction (see `no_direction`).
    pub median_direction: f64,
    /// Pairs left out of `median_direction`: no true or no predicted direction.
    pub no_direction: usize,
    pub t_under: Vec<f64>,
    pub r_under: Vec<f64>,
}

/// The median direction error over the pairs that have a direction (a NaN error: a pair that
/// does not move, or a zero prediction), and how many had none.
pub fn median_of_directions(errors: impl Iterator<Item = f64>) -> (f64, usize) {
    let (mut with, mut without) = (Vec::new(), 0);
    for e in errors {
        if e.is_nan() {
            without += 1;
        } else {
            with.push(e);
        }
    }
    (median(&mut with), without)
}

pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn summary_of(scene: &str, rs: &[&PairResult]) -> Summary {
    let mut t: Vec<f64> = rs.iter().map(|r| r.t_error).collect();
    let mut r: Vec<f64> = rs.iter().map(|r| r.r_error_deg).collect();
    let (median_direction, no_direction) = median_of_directions(rs.iter().map(|r| r.direction_error_deg));
    let n = rs.len().max(1) as f64;
    let share = |v: &[f64], thr: f64| v.iter().filter(|&&x| x <= thr).count() as f64 / n;
    Summary {
        scene: scene.to_string(),
        pairs: rs.len(),
        mean_t: t.iter().sum::<f64>() / n,
        mean_r: r.iter().sum::<f64>() / n,
        t_under: T_THRESHOLDS.iter().map(|&x| share(&t, x)).collect(),
        r_under: R_THRESHOLDS.iter().map(|&x| share(&r, x)).collect(),
        median_t: median(&mut t),
        median_r: median(&mut r),
        median_direction,
        no_direction,
    }
}

/// Per-scene summaries, then "all" when there are several scenes.
pub fn summarize(results: &[PairResult]) -> Vec<Summary> {
    per_scene(results, |r| r.scene.as_str(), summary_of)
}

/// `summary` of each scene's items in scene order, then of all items ("all") when there
/// are several scenes.
pub fn per_scene<T, S>(items: &[T], scene: impl Fn(&T) -> &str, summary: impl Fn(&str, &[&T]) -> S) -> Vec<S> {
    let mut by_scene: BTreeMap<&str, Vec<&T>> = BTreeMap::new();
    for item in items {
        by_scene.entry(scene(item)).or_default().push(item);
    }
    let mut out: Vec<S> = by_scene.iter().map(|(s, group)| summary(s, group)).collect();
    if by_scene.len() > 1 {
        out.push(summary("all", &items.iter().collect::<Vec<_>>()));
    }
    out
}

/// The baseline that predicts the training set's mean relative pose for every pair: the mean
/// translation and the normalised mean of the (hemisphere-aligned) quaternions.
pub fn mean_pose(train: &[RelPose]) -> RelPose {
    let n = train.len().max(1) as f64;
    let t = train.iter().map(|r| r.translation).sum::<DVec3>() / n;
    let mut acc = [0.0f64; 4];
    for r in train {
        let q = pose::wxyz(r.rotation);
        for i in 0..4 {
            acc[i] += q[i];
        }
    }
    let q = pose::quat_wxyz(acc[0], acc[1], acc[2], acc[3]);
    let q = if q.length() > 0.0 { q.normalize() } else { DQuat::IDENTITY };
    RelPose { translation: t, rotation: q }
}

/// Per-pair predictions and errors as CSV.
pub fn write_predictions_csv(path: &Path, results: &[PairResult]) -> Result<()> {
    crate::fs::write_atomically(path, predictions_csv(results).as_bytes())
}

/// The text of [`write_predictions_csv`].
pub fn predictions_csv(results: &[PairResult]) -> String {
    let mut s = String::from("scene,image1,image2,t_x,t_y,t_z,q_w,q_x,q_y,q_z,pred_t_x,pred_t_y,pred_t_z,pred_q_w,pred_q_x,pred_q_y,pred_q_z,t_error,r_error_deg,direction_error_deg\n");
    for r in results {
        let nums: Vec<String> = r
            .t_true
            .iter()
            .chain(&r.q_true)
            .chain(&r.t_pred)
            .chain(&r.q_pred)
            .chain(&[r.t_error, r.r_error_deg, r.direction_error_deg])
            .map(|v| format!("{v:.6}"))
            .collect();
        let _ = writeln!(s, "{},{},{},{}", r.scene, r.name1, r.name2, nums.join(","));
    }
    s
}

/// A results table with one row per (model, scene): Markdown. A NaN translation figure
/// (the classical baseline's: a scale two images cannot show) prints as "not observable".
pub fn table_markdown(rows: &[(String, Vec<Summary>)], units: &str) -> String {
    let mut s = format!(
        "| model | scene | pairs | median t ({units}) | median R (°) | median direction (°) | mean t ({units}) | mean R (°) | t ≤ {} / {} / {} / {} {units} | R ≤ {} / {} / {}° |\n|---|---|---:|---:|---:|---:|---:|---:|---|---|\n",
        T_THRESHOLDS[0], T_THRESHOLDS[1], T_THRESHOLDS[2], T_THRESHOLDS[3], R_THRESHOLDS[0], R_THRESHOLDS[1], R_THRESHOLDS[2]
    );
    let metric =
        |v: f64, digits: usize| if v.is_nan() { "not observable".to_string() } else { format!("{v:.digits$}") };
    let pct = |v: &[f64]| {
        if v.iter().any(|p| p.is_nan()) {
            return "not observable".to_string();
        }
        v.iter().map(|p| format!("{:.0}%", 100.0 * p)).collect::<Vec<_>>().join(" / ")
    };
    for (model, sums) in rows {
        for x in sums {
            let _ = writeln!(
                s,
                "| {model} | {} | {} | {} | {:.2} | {:.2} | {} | {:.2} | {} | {} |",
                x.scene,
                x.pairs,
                metric(x.median_t, 3),
                x.median_r,
                x.median_direction,
                metric(x.mean_t, 3),
                x.mean_r,
                pct(&x.t_under),
                pct(&x.r_under)
            );
        }
    }
    let without: usize = rows.iter().flat_map(|(_, sums)| sums.iter().map(|x| x.no_direction)).max().unwrap_or(0);
    if without > 0 {
        let _ = writeln!(
            s,
            "\nThe median direction leaves out pairs without a direction (cameras that do not move apart, \
             or a zero prediction): up to {without} a row."
        );
    }
    s
}

/// The same table as CSV.
pub fn table_csv(rows: &[(String, Vec<Summary>)]) -> String {
    let mut s = String::from("model,scene,pairs,median_t,median_r_deg,mean_t,mean_r_deg,median_direction_deg");
    for t in T_THRESHOLDS {
        let _ = write!(s, ",share_t_le_{t}");
    }
    for r in R_THRESHOLDS {
        let _ = write!(s, ",share_r_le_{r}");
    }
    s.push('\n');
    for (model, sums) in rows {
        for x in sums {
            let _ = write!(
                s,
                "{model},{},{},{:.6},{:.6},{:.6},{:.6},{:.6}",
                x.scene, x.pairs, x.median_t, x.median_r, x.mean_t, x.mean_r, x.median_direction
            );
            for v in x.t_under.iter().chain(&x.r_under) {
                let _ = write!(s, ",{v:.4}");
            }
            s.push('\n');
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_and_shares() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        let truth = RelPose { translation: DVec3::new(1.0, 0.0, 0.0), rotation: DQuat::IDENTITY };
        let results: Vec<PairResult> = (0..4)
            .map(|i| PairResult::new("S", "a", "b", &truth, [1.0 + 0.3 * i as f64, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]))
            .collect();
        let s = &summarize(&results)[0];
        assert!((s.median_t - 0.45).abs() < 1e-12);
        assert_eq!(s.t_under[0], 0.25); // 0.0 only (0.3 > 0.25)
        assert_eq!(s.r_under, vec![1.0, 1.0, 1.0]);
        let m = mean_pose(&[truth, RelPose { translation: DVec3::new(3.0, 0.0, 0.0), rotation: -DQuat::IDENTITY }]);
        assert!((m.translation.x - 2.0).abs() < 1e-12 && (m.rotation.w - 1.0).abs() < 1e-12, "hemisphere-aligned mean");
    }

    #[test]
    fn pairs_that_do_not_move_are_left_out_of_the_direction_not_counted_perfect() {
        let moving = RelPose { translation: DVec3::new(1.0, 0.0, 0.0), rotation: DQuat::IDENTITY };
        let still = RelPose { translation: DVec3::ZERO, rotation: DQuat::IDENTITY };
        let results = vec![
            PairResult::new("S", "a", "b", &moving, [0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0]), // 90°
            PairResult::new("S", "a", "c", &moving, [1.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0]), // 45°
            PairResult::new("S", "a", "d", &still, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]),
        ];
        let s = &summarize(&results)[0];
        assert_eq!(s.no_direction, 1);
        assert!((s.median_direction - 67.5).abs() < 1e-9, "{}", s.median_direction);
        let table = table_markdown(&[("m".into(), summarize(&results))], "m");
        assert!(table.contains("up to 1 a row"), "{table}");
    }
}
