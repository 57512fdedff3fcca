//! The baseline's summaries and tables: medians over all pairs (a failure at 180°) and over
//! the solved ones, the share of failures, and the row it adds to the models' table.

use std::fmt::Write as _;
use std::path::Path;

use super::{ClassicalResult, Outcome};
use crate::error::Result;
use crate::eval::{self, median, Summary, R_THRESHOLDS};

/// The baseline on one scene (or "all").
#[derive(Clone, Debug)]
pub struct ClassicalSummary {
    pub scene: String,
    pub pairs: usize,
    pub solved: usize,
    /// Medians and mean over every pair, a failure counted at 180°.
    pub median_r_all: f64,
    pub median_direction_all: f64,
    pub mean_r_all: f64,
    /// Medians over the solved pairs only (NaN when none was solved).
    pub median_r_solved: f64,
    pub median_direction_solved: f64,
    /// Pairs whose cameras do not move apart: left out of the direction medians.
    pub no_direction: usize,
    pub median_inliers: f64,
    /// Shares of all pairs with a rotation error under [`R_THRESHOLDS`].
    pub r_under: Vec<f64>,
}

impl ClassicalSummary {
    pub fn failure_share(&self) -> f64 {
        1.0 - self.solved as f64 / self.pairs.max(1) as f64
    }

    /// The row of the models' table: rotation over all pairs; the metric translation is
    /// not observable (NaN, which the table prints as such).
    pub fn as_model_row(&self) -> Summary {
        Summary {
            scene: self.scene.clone(),
            pairs: self.pairs,
            median_t: f64::NAN,
            median_r: self.median_r_all,
            mean_t: f64::NAN,
            mean_r: self.mean_r_all,
            median_direction: self.median_direction_all,
            no_direction: self.no_direction,
            t_under: vec![f64::NAN; eval::T_THRESHOLDS.len()],
            r_under: self.r_under.clone(),
        }
    }
}

fn summary_of(scene: &str, rs: &[&ClassicalResult]) -> ClassicalSummary {
    let solved: Vec<&&ClassicalResult> = rs.iter().filter(|r| r.solved().is_some()).collect();
    let mut r_all: Vec<f64> = rs.iter().map(|r| r.r_error_deg).collect();
    let mut r_solved: Vec<f64> = solved.iter().map(|r| r.r_error_deg).collect();
    let mut inliers: Vec<f64> = solved.iter().filter_map(|r| r.solved()).map(|e| e.inliers as f64).collect();
    let (median_direction_all, no_direction) = eval::median_of_directions(rs.iter().map(|r| r.direction_error_deg));
    let n = rs.len().max(1) as f64;
    ClassicalSummary {
        scene: scene.into(),
        pairs: rs.len(),
        solved: solved.len(),
        mean_r_all: r_all.iter().sum::<f64>() / n,
        r_under: R_THRESHOLDS.iter().map(|&t| r_all.iter().filter(|&&x| x <= t).count() as f64 / n).collect(),
        median_r_all: median(&mut r_all),
        median_direction_all,
        median_r_solved: median(&mut r_solved),
        median_direction_solved: eval::median_of_directions(solved.iter().map(|r| r.direction_error_deg)).0,
        no_direction,
        median_inliers: median(&mut inliers),
    }
}

/// Per-scene summaries, then "all" when there are several scenes.
pub fn summarize(results: &[ClassicalResult]) -> Vec<ClassicalSummary> {
    eval::per_scene(results, |r| r.scene.as_str(), summary_of)
}

/// The baseline's own table (Markdown): solved share and both kinds of median.
pub fn table_markdown(label: &str, sums: &[ClassicalSummary]) -> String {
    let mut s = String::from(
        "| method | scene | pairs | failed | median R, all (°) | median R, solved (°) | median direction, all (°) | median direction, solved (°) | median inliers |\n\
         |---|---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for x in sums {
        let _ = writeln!(
            s,
            "| {label} | {} | {} | {} ({:.0}%) | {:.2} | {:.2} | {:.2} | {:.2} | {:.0} |",
            x.scene,
            x.pairs,
            x.pairs - x.solved,
            100.0 * x.failure_share(),
            x.median_r_all,
            x.median_r_solved,
            x.median_direction_all,
            x.median_direction_solved,
            x.median_inliers
        );
    }
    s.push_str(
        "\n\"all\": every pair, a failure at 180°; \"solved\": the pairs it solved. The translation's scale is \
         not observable from two images: the baseline gives a direction only.\n",
    );
    s
}

/// The same as CSV.
pub fn table_csv(label: &str, sums: &[ClassicalSummary]) -> String {
    let mut s = String::from(
        "method,scene,pairs,solved,median_r_all_deg,median_r_solved_deg,median_direction_all_deg,median_direction_solved_deg,median_inliers\n",
    );
    for x in sums {
        let _ = writeln!(
            s,
            "{label},{},{},{},{:.6},{:.6},{:.6},{:.6},{}",
            x.scene,
            x.pairs,
            x.solved,
            x.median_r_all,
            x.median_r_solved,
            x.median_direction_all,
            x.median_direction_solved,
            x.median_inliers
        );
    }
    s
}

/// Per-pair outcomes as CSV.
pub fn write_results_csv(path: &Path, results: &[ClassicalResult]) -> Result<()> {
    let mut s = String::from(
        "scene,image1,image2,solved,matches,inliers,r_error_deg,direction_error_deg,q_w,q_x,q_y,q_z,dir_x,dir_y,dir_z,reason\n",
    );
    for r in results {
        let _ = write!(s, "{},{},{},", r.scene, r.name1, r.name2);
        match &r.outcome {
            Outcome::Solved(e) => {
                let q = crate::pose::wxyz(e.rotation);
                let d = e.direction;
                let _ = writeln!(
                    s,
                    "1,{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},",
                    e.matches, e.inliers, r.r_error_deg, r.direction_error_deg, q[0], q[1], q[2], q[3], d.x, d.y, d.z
                );
            }
            Outcome::Failed { reason, matches } => {
                let _ = writeln!(s, "0,{matches},0,180,180,,,,,,,,{reason}");
            }
        }
    }
    crate::fs::write_atomically(path, s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::super::Estimate;
    use super::*;
    use crate::pose::RelPose;
    use glam::{DQuat, DVec3};

    /// A pair that moves along x, solved with a rotation error of `r_deg` about y and a
    /// direction error of `d_deg` in the x–z plane, or failed.
    fn result(scene: &str, solved: Option<(f64, f64)>) -> ClassicalResult {
        let truth = RelPose { translation: DVec3::new(2.0, 0.0, 0.0), rotation: DQuat::IDENTITY };
        let outcome = match solved {
            Some((r, d)) => Outcome::Solved(Estimate {
                rotation: DQuat::from_rotation_y(r.to_radians()),
                direction: DVec3::new(d.to_radians().cos(), 0.0, d.to_radians().sin()),
                matches: 40,
                inliers: 20,
            }),
            None => Outcome::Failed { reason: "3 matches (fewer than 5)".into(), matches: 3 },
        };
        ClassicalResult::new(scene, "a", "b", truth, outcome)
    }

    #[test]
    fn medians_count_failures_at_180_over_all_pairs_and_leave_them_out_over_the_solved() {
        let rs = vec![
            result("S", Some((1.0, 10.0))),
            result("S", Some((4.0, 20.0))),
            result("S", Some((8.0, 30.0))),
            result("S", None),
            result("T", Some((3.0, 5.0))),
        ];
        let sums = summarize(&rs);
        assert_eq!(sums.iter().map(|s| s.scene.as_str()).collect::<Vec<_>>(), ["S", "T", "all"]);
        let s = &sums[0];
        assert_eq!((s.pairs, s.solved), (4, 3));
        assert!((s.failure_share() - 0.25).abs() < 1e-12);
        // All four: 1, 4, 8, 180 → 6; solved: 1, 4, 8 → 4.
        assert!((s.median_r_all - 6.0).abs() < 1e-9 && (s.median_r_solved - 4.0).abs() < 1e-9, "{s:?}");
        assert!((s.median_direction_all - 25.0).abs() < 1e-9 && (s.median_direction_solved - 20.0).abs() < 1e-9);
        assert!((s.mean_r_all - (1.0 + 4.0 + 8.0 + 180.0) / 4.0).abs() < 1e-9);
        // Shares of all pairs under 2°, 5°, 10°: 1 of 4, 2 of 4, 3 of 4.
        assert_eq!(s.r_under, vec![0.25, 0.5, 0.75]);
        assert_eq!(s.median_inliers, 20.0);
        let all = &sums[2];
        assert_eq!((all.pairs, all.solved), (5, 4));
        assert!((all.median_r_all - 4.0).abs() < 1e-9, "1, 3, 4, 8, 180");
        let row = all.as_model_row();
        assert!(row.median_t.is_nan() && row.median_r == all.median_r_all);
        let table = table_markdown("SIFT + LMedS", &sums);
        assert!(table.contains("| SIFT + LMedS | S | 4 | 1 (25%) | 6.00 | 4.00 | 25.00 | 20.00 | 20 |"), "{table}");
    }
}
