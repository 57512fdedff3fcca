//! The odometry report, for `relmobnet odometry` and the main job alike: per test sequence the
//! TUM trajectories (truth, model, classical), the table (Markdown + CSV) and the figures,
//! written into a temporary folder renamed into place (`fs::write_folder_atomically`), so the
//! files always agree.

use std::path::{Path, PathBuf};

use super::{chains, table, tum, walks, world_poses, Chains, Walk, DEFAULT_STEP};
use crate::classical::ClassicalOptions;
use crate::data::cambridge::Scene;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::RelMobNet;
use crate::weights::CheckpointInfo;

/// The translation units of `scene` (`units.txt`, else metres), refusing a model whose
/// translations are unit vectors or in other units.
pub fn check_model_fits(weights: &Path, info: &CheckpointInfo, scene: &Scene) -> Result<String> {
    let units = crate::data::cambridge::units_of(&scene.root);
    if info.label_set.as_deref() == Some(crate::pose::LabelSet::UnitTranslation.name()) {
        return Err(Error::InvalidArgument(format!(
            "{} predicts unit translations (a stage-1 checkpoint); odometry needs a metric model (stage 2 or one-stage)",
            weights.display()
        )));
    }
    if let Some(u) = info.translation_units.as_deref().filter(|u| *u != units) {
        return Err(Error::InvalidArgument(format!(
            "{} predicts translations in {u:?}, the scene {} is in {units:?}",
            weights.display(),
            scene.root.display()
        )));
    }
    Ok(units)
}

/// What an odometry report walks, and how.
pub struct Walking<'a> {
    pub scene: &'a Scene,
    /// Test sequences to walk (all that are long enough when empty).
    pub sequences: &'a [String],
    /// Frames between consecutive poses.
    pub step: usize,
    /// The models' input height.
    pub height: usize,
    /// The classical chain's options, if it is walked too.
    pub classical: Option<&'a ClassicalOptions>,
    /// The translations' units, for the table.
    pub units: &'a str,
}

/// Walks the chains, writes the folder `out` (as one unit) and returns the Markdown table and
/// the rows.
pub fn odometry_report(
    gpu: &Gpu,
    models: &[(&str, &RelMobNet)],
    walking: &Walking,
    out: &Path,
) -> Result<(String, Vec<table::Row>)> {
    let Walking { scene, sequences, step, height, classical, units } = *walking;
    let Chains { chains, skipped } = chains(scene, sequences, step)?;
    let walks = walks(gpu, models, scene, &chains, height, classical)?;
    let rows = table::rows(&walks)?;
    let mut md = format!(
        "Odometry along {} test sequences of {}, a pose every {step} frames, each chain started at the true \
         first pose{}. ATE: camera centres after a similarity (sim.) or rigid alignment per sequence; RPE: \
         per step; final drift: the last centre's distance from the true one over the path length.\n\n",
        walks.len(),
        scene.name,
        if classical.is_some() {
            "; SIFT + LMedS's directions scaled by the true step lengths, a failed step taken as no motion"
        } else {
            ""
        }
    );
    if !skipped.is_empty() {
        md.push_str(&format!("Too short for two poses, not walked: {}.\n\n", skipped.join(", ")));
    }
    md.push_str(&table::markdown(&rows, units));
    crate::fs::write_folder_atomically(out, |dir| {
        for w in &walks {
            write_tum_files(dir, scene, w, step)?;
        }
        crate::fs::write_atomically(&dir.join("odometry.md"), md.as_bytes())?;
        crate::fs::write_atomically(&dir.join("odometry.csv"), table::csv(&rows).as_bytes())?;
        crate::plots::trajectory::top_down(&dir.join("trajectories.png"), &walks, units)?;
        crate::plots::trajectory::rotation_along_walk(&dir.join("rotation_error_along_walk.png"), &walks)
    })?;
    Ok((md, rows))
}

/// `SEQUENCE_truth.tum`, `SEQUENCE_model.tum`, …: timestamps are the poses' frame positions.
fn write_tum_files(dir: &Path, scene: &Scene, w: &Walk, step: usize) -> Result<()> {
    let names = super::frame_names(scene, &w.chain);
    let comment = |what: &str| {
        format!(
            "{what} of {}/{}, a pose every {step} frames ({} … {}); timestamp = frame position in the sequence",
            scene.name,
            w.chain.sequence,
            names.first().unwrap_or(&""),
            names.last().unwrap_or(&"")
        )
    };
    let stamped = |poses: &[crate::pose::CameraPose]| -> Vec<tum::Stamped> {
        world_poses(poses)
            .into_iter()
            .zip(&w.chain.positions)
            .map(|(pose, &p)| tum::Stamped { time: p as f64, pose })
            .collect()
    };
    let seq = &w.chain.sequence;
    crate::fs::write_atomically(
        &dir.join(format!("{seq}_truth.tum")),
        tum::format(&comment("ground truth"), &stamped(&w.truth)).as_bytes(),
    )?;
    for t in &w.tracks {
        let text = tum::format(&comment(&format!("{} estimate", t.estimator)), &stamped(&t.poses));
        crate::fs::write_atomically(&dir.join(format!("{seq}_{}.tum", t.estimator)), text.as_bytes())?;
    }
    Ok(())
}

/// The main job's odometry: every metric model of the run (and the classical baseline, given
/// its options) along the first scene's test walks, into `out`; the Markdown and the figures
/// (a line saying why there are none where no test sequence is long enough).
pub fn experiment_odometry(
    gpu: &Gpu,
    checkpoints: &[(String, PathBuf)],
    scene: &Path,
    height: usize,
    classical: Option<&ClassicalOptions>,
    out: &Path,
) -> Result<(String, Vec<PathBuf>)> {
    let scene = Scene::open(scene, Default::default())?;
    if let Err(e) = chains(&scene, &[], DEFAULT_STEP) {
        // A scene whose test sequences are all too short (a small COLMAP import) has no
        // odometry; the report says why instead of the run failing at its end.
        return Ok((format!("No odometry: {e}\n"), Vec::new()));
    }
    let mut models = Vec::new();
    for (label, path) in checkpoints {
        let (model, info) = crate::inference::load_model(gpu, path)?;
        if check_model_fits(path, &info, &scene).is_ok() {
            models.push((label.as_str(), model));
        }
    }
    if models.is_empty() {
        return Ok((String::new(), Vec::new()));
    }
    let named: Vec<(&str, &RelMobNet)> = models.iter().map(|(l, m)| (*l, m)).collect();
    let units = crate::data::cambridge::units_of(&scene.root);
    let walking = Walking { scene: &scene, sequences: &[], step: DEFAULT_STEP, height, classical, units: &units };
    let (md, _) = odometry_report(gpu, &named, &walking, out)?;
    Ok((md, vec![out.join("trajectories.png"), out.join("rotation_error_along_walk.png")]))
}
