//! The odometry figures of every walk and estimator, and over all walks: tables in Markdown
//! and CSV. Each walk is aligned on its own; the overall row pools the per-pose and per-step
//! errors of all walks (an RMSE over all of them) and averages the drifts.

use super::metrics::{self, AlignmentKind, Spread, WorldPose};
use super::{world_poses, Walk};
use crate::error::Result;

/// One estimator on one walk (or on all of them: `sequence` = "all").
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub sequence: String,
    pub estimator: String,
    pub poses: usize,
    pub failed_steps: usize,
    pub ate_similarity: Spread,
    pub ate_rigid: Spread,
    pub rpe_translation: Spread,
    pub rpe_rotation_deg: Spread,
    /// Final drift as a share of the path length.
    pub drift: f64,
}

/// The per-pose and per-step errors behind a row.
struct Errors {
    ate_similarity: Vec<f64>,
    ate_rigid: Vec<f64>,
    rpe_t: Vec<f64>,
    rpe_r: Vec<f64>,
    drift: f64,
}

fn errors(estimate: &[WorldPose], truth: &[WorldPose]) -> Result<Errors> {
    let (rpe_t, rpe_r) = metrics::rpe(estimate, truth)?;
    Ok(Errors {
        ate_similarity: metrics::ate(estimate, truth, AlignmentKind::Similarity)?,
        ate_rigid: metrics::ate(estimate, truth, AlignmentKind::Rigid)?,
        rpe_t,
        rpe_r,
        drift: metrics::final_drift(estimate, truth),
    })
}

/// A row per walk and estimator, then one per estimator over all walks.
pub fn rows(walks: &[Walk]) -> Result<Vec<Row>> {
    let mut out = Vec::new();
    let mut pooled: Vec<(String, usize, usize, Vec<Errors>)> = Vec::new();
    for w in walks {
        let truth = world_poses(&w.truth);
        for t in &w.tracks {
            let e = errors(&world_poses(&t.poses), &truth)?;
            out.push(row(&w.chain.sequence, &t.estimator, t.poses.len(), t.failed_steps, std::slice::from_ref(&e)));
            match pooled.iter_mut().find(|p| p.0 == t.estimator) {
                Some(p) => {
                    p.1 += t.poses.len();
                    p.2 += t.failed_steps;
                    p.3.push(e);
                }
                None => pooled.push((t.estimator.clone(), t.poses.len(), t.failed_steps, vec![e])),
            }
        }
    }
    for (estimator, poses, failed, all) in &pooled {
        out.push(row("all", estimator, *poses, *failed, all));
    }
    Ok(out)
}

fn row(sequence: &str, estimator: &str, poses: usize, failed_steps: usize, errors: &[Errors]) -> Row {
    let pool =
        |f: fn(&Errors) -> &Vec<f64>| Spread::of(&errors.iter().flat_map(|e| f(e).iter().copied()).collect::<Vec<_>>());
    Row {
        sequence: sequence.into(),
        estimator: estimator.into(),
        poses,
        failed_steps,
        ate_similarity: pool(|e| &e.ate_similarity),
        ate_rigid: pool(|e| &e.ate_rigid),
        rpe_translation: pool(|e| &e.rpe_t),
        rpe_rotation_deg: pool(|e| &e.rpe_r),
        drift: errors.iter().map(|e| e.drift).sum::<f64>() / errors.len() as f64,
    }
}

/// The Markdown table (`units`: the translations' units).
pub fn markdown(rows: &[Row], units: &str) -> String {
    let mut s = format!(
        "| sequence | estimator | poses | failed steps | ATE sim. RMSE ({units}) | ATE rigid RMSE ({units}) | \
         RPE t RMSE ({units}) | RPE t median ({units}) | RPE R RMSE (°) | RPE R median (°) | final drift |\n\
         |---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {:.2} | {:.1} % |\n",
            r.sequence,
            r.estimator,
            r.poses,
            r.failed_steps,
            r.ate_similarity.rmse,
            r.ate_rigid.rmse,
            r.rpe_translation.rmse,
            r.rpe_translation.median,
            r.rpe_rotation_deg.rmse,
            r.rpe_rotation_deg.median,
            100.0 * r.drift
        ));
    }
    s
}

/// The same figures as CSV, at full precision.
pub fn csv(rows: &[Row]) -> String {
    let mut s = String::from(
        "sequence,estimator,poses,failed_steps,ate_sim_rmse,ate_sim_median,ate_rigid_rmse,ate_rigid_median,\
         rpe_t_rmse,rpe_t_median,rpe_r_rmse_deg,rpe_r_median_deg,final_drift\n",
    );
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.sequence,
            r.estimator,
            r.poses,
            r.failed_steps,
            r.ate_similarity.rmse,
            r.ate_similarity.median,
            r.ate_rigid.rmse,
            r.ate_rigid.median,
            r.rpe_translation.rmse,
            r.rpe_translation.median,
            r.rpe_rotation_deg.rmse,
            r.rpe_rotation_deg.median,
            r.drift
        ));
    }
    s
}
