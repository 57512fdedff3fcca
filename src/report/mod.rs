//! A report folder: the models' table with the mean-pose baseline and the classical SIFT +
//! LMedS row, the baseline's own table, per-pair CSVs, the figures and the four-panel
//! epipolar figure (no wgpu in this file); [`styled`], the texture-invariance block, which
//! evaluates the models on the styled test sets before it writes.

pub mod styled;

use std::path::{Path, PathBuf};

use crate::classical::{self, ClassicalOptions, ClassicalResult, ClassicalSummary};
use crate::data::cambridge::Scene;
use crate::data::dataset::{PairSet, Sample, Split};
use crate::error::{Error, Result};
use crate::eval::{self, ModelReport, PairResult, Summary};
use crate::pose::{self, RelPose};
use crate::train::TrainConfig;

/// The classical baseline's outcome on a report's test pairs.
pub struct ClassicalReport {
    pub label: String,
    pub results: Vec<ClassicalResult>,
    pub summaries: Vec<ClassicalSummary>,
}

/// Runs the baseline on test pairs.
pub fn classical_report(scenes: &[Scene], samples: &[Sample], options: &ClassicalOptions) -> Result<ClassicalReport> {
    let results = classical::evaluate(scenes, samples, options)?;
    Ok(ClassicalReport { label: options.label(), summaries: classical::summarize(&results), results })
}

/// The mean-pose baseline on the run's test pairs (the same sample the models saw), with
/// those pairs and the scenes they come from.
pub fn mean_pose_report(cfg: &TrainConfig) -> Result<(ModelReport, PairSet, Vec<Scene>)> {
    let scene_data = crate::data::dataset::open_scenes(&cfg.scenes)?;
    let train_set = PairSet::load(&scene_data, Split::Train, cfg.height, cfg.max_train_pairs, cfg.seed)?;
    let test_set = PairSet::load(&scene_data, Split::Test, cfg.height, cfg.max_test_pairs, cfg.test_seed())?;
    let mean = eval::mean_pose(&train_set.samples.iter().map(|s| s.rel).collect::<Vec<_>>());
    let q = pose::wxyz(mean.rotation);
    let baseline: Vec<PairResult> = test_set
        .samples
        .iter()
        .map(|s| {
            PairResult::new(&test_set.scene_names[s.scene], &s.name1, &s.name2, &s.rel, mean.translation.to_array(), q)
        })
        .collect();
    let report = ModelReport {
        label: "mean-pose baseline".into(),
        summaries: eval::summarize(&baseline),
        results: baseline,
        history: Vec::new(),
        steps: Vec::new(),
    };
    Ok((report, test_set, scene_data))
}

/// The report folder: tables (Markdown, CSV), predictions, figures. `heading` (a paragraph,
/// or empty) goes above the tables in results.md. Returns the Markdown and the figures written.
pub fn write_report(
    out: &Path,
    heading: &str,
    reports: &[ModelReport],
    classical: Option<&ClassicalReport>,
    units: &str,
    scenes: &[PathBuf],
) -> Result<(String, Vec<PathBuf>)> {
    std::fs::create_dir_all(out).map_err(crate::fs::io_err(out))?;
    let mut rows: Vec<(String, Vec<Summary>)> =
        reports.iter().map(|r| (r.label.clone(), r.summaries.clone())).collect();
    let mut extra_rotation = Vec::new();
    if let Some(c) = classical {
        rows.push((format!("{} (all pairs)", c.label), c.summaries.iter().map(|s| s.as_model_row()).collect()));
        extra_rotation.push((c.label.clone(), c.results.iter().map(|r| r.r_error_deg).collect::<Vec<f64>>()));
    }
    let mut table = if heading.is_empty() { String::new() } else { format!("{heading}\n\n") };
    table.push_str(&eval::table_markdown(&rows, units));
    if let Some(c) = classical {
        table.push('\n');
        table.push_str(&classical::table_markdown(&c.label, &c.summaries));
        crate::fs::write_atomically(
            &out.join("classical.csv"),
            classical::table_csv(&c.label, &c.summaries).as_bytes(),
        )?;
        classical::write_results_csv(&out.join("predictions_classical.csv"), &c.results)?;
    }
    crate::fs::write_atomically(&out.join("results.md"), table.as_bytes())?;
    crate::fs::write_atomically(&out.join("results.csv"), eval::table_csv(&rows).as_bytes())?;
    for r in reports {
        eval::write_predictions_csv(&out.join(format!("predictions_{}.csv", r.label.replace(' ', "_"))), &r.results)?;
    }
    let mut figures = crate::plots::experiment_figures(out, reports, &extra_rotation, units)?;
    if let Some(first) = reports.first() {
        let path = out.join("epipolar_lines.png");
        if epipolar_for(first, classical, scenes, &path)? {
            figures.push(path);
        }
    }
    Ok((table, figures))
}

/// The epipolar figure of one evaluated pair (images at their stored resolution): the
/// first pair the classical baseline solved, else the first pair. False when there is none.
fn epipolar_for(
    model: &ModelReport,
    classical: Option<&ClassicalReport>,
    scenes: &[PathBuf],
    path: &Path,
) -> Result<bool> {
    let classical_of =
        |r: &PairResult| classical.and_then(|c| c.results.iter().find(|x| x.name1 == r.name1 && x.name2 == r.name2));
    let solved = |r: &&PairResult| classical_of(r).is_some_and(|x| x.solved().is_some());
    let Some(r) = model.results.iter().find(solved).or(model.results.first()) else { return Ok(false) };
    let root = scenes
        .iter()
        .find(|s| s.file_name().map(|n| n.to_string_lossy() == r.scene).unwrap_or(false))
        .or(scenes.first())
        .ok_or_else(|| Error::InvalidArgument("no scene".into()))?;
    let truth = RelPose {
        translation: glam::DVec3::from(r.t_true),
        rotation: pose::quat_wxyz(r.q_true[0], r.q_true[1], r.q_true[2], r.q_true[3]),
    };
    let predicted = RelPose {
        translation: glam::DVec3::from(r.t_pred),
        rotation: pose::quat_wxyz(r.q_pred[0], r.q_pred[1], r.q_pred[2], r.q_pred[3]),
    };
    let missing = if classical::AVAILABLE { "not run" } else { "not in this build" };
    let estimate = classical_of(r).map_or(Err(missing), |x| x.outcome.pose().ok_or("failed"));
    crate::epipolar::figure(
        path,
        &root.join(&r.name1),
        &root.join(&r.name2),
        &truth,
        estimate.as_ref().map_err(|e| *e),
        &predicted,
        10,
    )?;
    Ok(true)
}
