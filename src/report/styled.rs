//! Texture invariance (the paper's Table 2 and Fig. 5): the built-in scene's held-out walks
//! rendered again in other styles — same geometry, same poses, same test pairs — and the
//! trained models and the mean-pose baseline evaluated on each styled test set.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::data::dataset::{open_scenes, PairSet, Split};
use crate::data::synth::{self, Style, SynthConfig};
use crate::error::Result;
use crate::eval::{self, ModelReport, PairResult};
use crate::gpu::Gpu;
use crate::pose::LabelSet;
use crate::train::TrainConfig;

/// The models and the baseline on one style's test set.
pub struct StyledBlock {
    pub style: Style,
    pub scene: PathBuf,
    pub reports: Vec<ModelReport>,
}

/// The built-in scene's test split at `height` in `style`, rendered once into
/// `data/synth-WxH-STYLE` (test images only).
pub fn styled_test_set(height: usize, style: Style) -> Result<PathBuf> {
    let dir = PathBuf::from(format!("{}-{}", synth::default_dir(height).display(), style.name()));
    let config = SynthConfig { style, render_train: false, ..SynthConfig::at_height(height) };
    synth::write_scene_once(&dir, &config)?;
    Ok(dir)
}

/// Evaluates each trained model (label, final checkpoint) and the mean-pose baseline's
/// constant prediction on every changed style's test set, on the run's test pairs.
pub fn evaluate_styles(
    gpu: &Gpu,
    models: &[(String, PathBuf)],
    baseline: &ModelReport,
    cfg: &TrainConfig,
    progress: &crate::train::Progress,
) -> Result<Vec<StyledBlock>> {
    let mut blocks = Vec::new();
    for style in Style::CHANGED {
        let t = std::time::Instant::now();
        let scene = styled_test_set(cfg.height, style)?;
        let scenes = open_scenes(std::slice::from_ref(&scene))?;
        let set = PairSet::load(&scenes, Split::Test, cfg.height, cfg.max_test_pairs, cfg.test_seed())?;
        same_pairs(baseline, &set.samples, &scene)?;
        let mut reports = Vec::new();
        for (label, checkpoint) in models {
            let (model, _) = crate::inference::load_model(gpu, checkpoint)?;
            let (results, _) = crate::train::evaluate(gpu, &model, &set, LabelSet::MetricTranslation)?;
            reports.push(ModelReport {
                label: label.clone(),
                summaries: eval::summarize(&results),
                results,
                history: vec![],
                steps: vec![],
            });
        }
        reports.push(constant_on(baseline, &set));
        progress.line(&format!(
            "style {}: {} test pairs in {:.1} s",
            style.name(),
            set.samples.len(),
            t.elapsed().as_secs_f64()
        ));
        blocks.push(StyledBlock { style, scene, reports });
    }
    Ok(blocks)
}

/// A styled set must hold the original test pairs, in order, with the same poses: the styles
/// change the look, and the comparison means something only on the same pairs. `original`
/// is the mean-pose baseline's report on the run's test pairs.
fn same_pairs(original: &ModelReport, samples: &[crate::data::dataset::Sample], scene: &Path) -> Result<()> {
    let differs = |what: String| {
        Err(crate::error::Error::InvalidArgument(format!(
            "{}: the styled test pairs are not the run's test pairs ({what})",
            scene.display()
        )))
    };
    if original.results.len() != samples.len() {
        return differs(format!("{} pairs against {}", samples.len(), original.results.len()));
    }
    // The labels went through the same f64 arithmetic from the same files: equal up to the
    // last bits, whatever a reordering of that arithmetic might change.
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-9 * (1.0 + x.abs()));
    for (i, (r, s)) in original.results.iter().zip(samples).enumerate() {
        let (t, q) = (s.rel.translation.to_array(), crate::pose::wxyz(s.rel.rotation));
        if r.name1 != s.name1 || r.name2 != s.name2 || !close(&r.t_true, &t) || !close(&r.q_true, &q) {
            return differs(format!("pair {i}: {} → {} against {} → {}", s.name1, s.name2, r.name1, r.name2));
        }
    }
    Ok(())
}

/// The baseline's constant prediction on another set of pairs.
fn constant_on(baseline: &ModelReport, set: &PairSet) -> ModelReport {
    let (t, q) = baseline.results.first().map_or(([0.0; 3], [1.0, 0.0, 0.0, 0.0]), |r| (r.t_pred, r.q_pred));
    let results: Vec<PairResult> = set
        .samples
        .iter()
        .map(|s| PairResult::new(&set.scene_names[s.scene], &s.name1, &s.name2, &s.rel, t, q))
        .collect();
    ModelReport {
        label: baseline.label.clone(),
        summaries: eval::summarize(&results),
        results,
        history: vec![],
        steps: vec![],
    }
}

/// Median translation / rotation of one model in one block, as "t / R°".
fn medians(reports: &[ModelReport], label: &str) -> String {
    reports
        .iter()
        .find(|r| r.label == label)
        .and_then(|r| r.summaries.last())
        .map_or("—".into(), |s| format!("{:.3} / {:.2}°", s.median_t, s.median_r))
}

/// The styled report: `styled.md` (a compact table of medians per style, then the full
/// table per style), `styled.csv`, a rotation box plot per style and a picture of the first
/// test frame in every style. Returns the compact table and the figures.
pub fn write_styled(
    out: &Path,
    original_scene: &Path,
    original: &[ModelReport],
    blocks: &[StyledBlock],
    units: &str,
) -> Result<(String, Vec<PathBuf>)> {
    let labels: Vec<String> = original.iter().map(|r| r.label.clone()).collect();
    let mut compact = format!("| test images | {} |\n|---|{}\n", labels.join(" | "), "---:|".repeat(labels.len()));
    let _ = writeln!(
        compact,
        "| original | {} |",
        labels.iter().map(|l| medians(original, l)).collect::<Vec<_>>().join(" | ")
    );
    let mut full = String::new();
    let mut rows = Vec::new();
    let mut figures = Vec::new();
    for b in blocks {
        let name = b.style.name();
        let _ = writeln!(
            compact,
            "| {name} | {} |",
            labels.iter().map(|l| medians(&b.reports, l)).collect::<Vec<_>>().join(" | ")
        );
        let block_rows: Vec<_> = b.reports.iter().map(|r| (r.label.clone(), r.summaries.clone())).collect();
        let _ = write!(full, "\n### {name} ({})\n\n{}", b.scene.display(), eval::table_markdown(&block_rows, units));
        rows.extend(block_rows.into_iter().map(|(l, s)| (format!("{name}: {l}"), s)));
        let path = out.join(format!("rotation_boxplot_{name}.png"));
        let groups: Vec<(String, Vec<f64>)> =
            b.reports.iter().map(|r| (r.label.clone(), r.results.iter().map(|x| x.r_error_deg).collect())).collect();
        crate::plots::box_plot(&path, &format!("Rotation error, {name} test images"), "rotation error (°)", &groups)?;
        figures.push(path);
    }
    let heading = format!(
        "Median translation ({units}) / rotation error on the same test pairs, per style of the test images\n\n"
    );
    let text = format!("{heading}{compact}{full}");
    crate::fs::write_atomically(&out.join("styled.md"), text.as_bytes())?;
    crate::fs::write_atomically(&out.join("styled.csv"), eval::table_csv(&rows).as_bytes())?;
    if let Some(p) = style_examples(out, original_scene, blocks)? {
        figures.push(p);
    }
    Ok((format!("{heading}{compact}"), figures))
}

/// The first test frame in the original look and in every style, side by side.
fn style_examples(out: &Path, original_scene: &Path, blocks: &[StyledBlock]) -> Result<Option<PathBuf>> {
    let Some(first) = blocks.first() else { return Ok(None) };
    let scene = &open_scenes(std::slice::from_ref(&first.scene))?[0];
    let Some(frame) = scene.test.first() else { return Ok(None) };
    let mut panels = vec![("original".to_string(), crate::classical::read_rgb(&original_scene.join(&frame.name))?)];
    for b in blocks {
        panels.push((b.style.name().to_string(), crate::classical::read_rgb(&b.scene.join(&frame.name))?));
    }
    let path = out.join("style_examples.png");
    crate::plots::save_png(&path, &crate::plots::side_by_side(&panels)?)?;
    Ok(Some(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Sample;
    use crate::pose::RelPose;

    fn set(pairs: &[(&str, &str, f64)]) -> Vec<Sample> {
        pairs
            .iter()
            .map(|&(a, b, x)| Sample {
                scene: 0,
                image1: 0,
                image2: 1,
                name1: a.into(),
                name2: b.into(),
                rel: RelPose { translation: glam::DVec3::new(x, 0.0, 0.0), rotation: glam::DQuat::IDENTITY },
            })
            .collect()
    }

    #[test]
    fn a_styled_set_with_other_pairs_or_poses_is_refused() {
        let original = [("a", "b", 1.0), ("a", "c", 2.0)];
        let baseline = ModelReport {
            label: "mean".into(),
            results: set(&original)
                .iter()
                .map(|s| PairResult::new("S", &s.name1, &s.name2, &s.rel, [0.0; 3], [1.0, 0.0, 0.0, 0.0]))
                .collect(),
            summaries: vec![],
            history: vec![],
            steps: vec![],
        };
        let here = Path::new("styled");
        assert!(same_pairs(&baseline, &set(&original), here).is_ok());
        for other in
            [vec![("a", "b", 1.0)], vec![("a", "c", 2.0), ("a", "b", 1.0)], vec![("a", "b", 1.0), ("a", "c", 2.5)]]
        {
            let e = same_pairs(&baseline, &set(&other), here).unwrap_err().to_string();
            assert!(e.contains("styled") && e.contains("not the run's test pairs"), "{e}");
        }
    }
}
