//! The run directory: its layout, the run state, the configuration, the per-epoch metrics,
//! and the training checkpoints — one file each holding the model, the optimizer's moments
//! and the run state, so a kill can never leave parts of two epochs side by side.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::config::TrainConfig;
use super::fail;
use super::schedule::{Stage, StageId};
use crate::error::{Error, Result};
use crate::eval::{EpochRecord, StepRecord, Summary};
use crate::fs::{io_err, write_atomically, write_atomically_then};
use crate::gpu::Gpu;
use crate::nn::{Module, RelMobNet};
use crate::optim::{Adam, AdamState};
use crate::tensor::Tensor;
use crate::weights::{self, CheckpointInfo, LoadScope, OPTIMIZER_PREFIX};

/// Where a run stands; written to `checkpoints/last.json` with the last checkpoint.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    pub stage_index: usize,
    /// Epochs completed in that stage.
    pub epochs_done: usize,
    pub adam_step: u64,
    pub history: Vec<EpochRecord>,
    /// Stages whose final (recalibrated) checkpoint and evaluation are written.
    pub stages_finished: usize,
    /// The number of the checkpoint that holds this state (`checkpoint-NNNN.safetensors`).
    #[serde(default)]
    pub checkpoint: usize,
    /// Every finished step's loss terms (absent in older runs).
    #[serde(default)]
    pub steps: Vec<StepRecord>,
    /// The test figures of the heads fitted before any fine-tuning (the run's first head fit).
    #[serde(default)]
    pub first_fit: Option<FirstFit>,
}

/// The test pairs under heads fitted on the starting backbone's frozen features, before any
/// fine-tuning: what the fine-tuning has to beat.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FirstFit {
    /// Over all the test pairs.
    pub summary: Summary,
    /// Whether the labels were metric (else unit translations: `median_t` is not in metres).
    pub metric: bool,
}

/// Paths inside a run directory.
pub struct RunDir {
    pub root: PathBuf,
}

impl RunDir {
    pub fn config(&self) -> PathBuf {
        self.root.join("config.json")
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }
    /// Training checkpoint number `n`: model, optimizer and run state in one file.
    pub fn checkpoint(&self, n: usize) -> PathBuf {
        self.checkpoints().join(format!("checkpoint-{n:04}.safetensors"))
    }
    /// The newest training checkpoint (every one present is complete: each is written to a
    /// temporary name and renamed).
    pub fn latest_checkpoint(&self) -> Result<Option<(usize, PathBuf)>> {
        let dir = self.checkpoints();
        if !dir.is_dir() {
            return Ok(None);
        }
        let mut newest = None;
        for entry in std::fs::read_dir(&dir).map_err(io_err(&dir))? {
            let name = entry.map_err(io_err(&dir))?.file_name().to_string_lossy().into_owned();
            if let Some(n) = checkpoint_number(&name) {
                if newest.as_ref().is_none_or(|(m, _)| n > *m) {
                    newest = Some((n, self.checkpoint(n)));
                }
            }
        }
        Ok(newest)
    }
    pub fn stage_checkpoint(&self, id: StageId) -> PathBuf {
        self.checkpoints().join(format!("stage{id}.safetensors"))
    }
    pub fn predictions(&self, id: StageId) -> PathBuf {
        self.root.join(format!("predictions_stage{id}.csv"))
    }
    pub fn metrics(&self) -> PathBuf {
        self.root.join("metrics.csv")
    }
    pub fn step_losses(&self) -> PathBuf {
        self.root.join("steps.csv")
    }
}

/// `n` of `checkpoint-NNNN.safetensors`.
fn checkpoint_number(file_name: &str) -> Option<usize> {
    file_name.strip_prefix("checkpoint-")?.strip_suffix(".safetensors")?.parse().ok()
}

/// Training checkpoints kept: the newest and the one before it.
pub const KEEP_CHECKPOINTS: usize = 2;

/// Writes the run's next training checkpoint as one file — the model (torchvision names),
/// the optimizer's moments under [`OPTIMIZER_PREFIX`] and the run state in the metadata —
/// then removes the ones older than the last [`KEEP_CHECKPOINTS`]. Returns its path.
pub fn save_checkpoint(
    dir: &RunDir,
    info: &CheckpointInfo,
    model: &mut RelMobNet,
    adam: &Adam,
    state: &mut RunState,
) -> Result<PathBuf> {
    state.checkpoint += 1;
    state.adam_step = adam.step;
    let mut tensors = weights::state_bytes(model)?;
    tensors.extend(optimizer_tensors(adam, &model.parameters())?);
    let mut meta = info.to_metadata();
    let run_state = serde_json::to_string(state).map_err(|e| Error::InvalidArgument(format!("run state: {e}")))?;
    meta.insert(KEY_RUN_STATE.to_string(), run_state);
    let path = dir.checkpoint(state.checkpoint);
    write_atomically_then(&path, &weights::serialize(&tensors, meta)?, || fail::point("checkpoint-temp"))?;
    fail::point("checkpoint-renamed");
    for old in 1..=state.checkpoint.saturating_sub(KEEP_CHECKPOINTS) {
        let p = dir.checkpoint(old);
        if p.exists() {
            std::fs::remove_file(&p).map_err(io_err(&p))?;
        }
    }
    fail::point("checkpoint-pruned");
    Ok(path)
}

/// Loads a training checkpoint into `model` and `adam` and returns its run state, after
/// checking that its parts belong together: the file is written whole, so its model, moments
/// and state are of one moment in the run; the state's checkpoint number must be the file's
/// (a copied or renamed file is refused), and each parameter has both moments or neither.
pub fn load_checkpoint(gpu: &Gpu, path: &Path, model: &mut RelMobNet, adam: &mut Adam) -> Result<RunState> {
    let format = |message: String| Error::Format { path: path.to_path_buf(), message };
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| format(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let state: RunState = serde_json::from_str(
        meta.get(KEY_RUN_STATE).ok_or_else(|| format("is not a training checkpoint (no run state)".into()))?,
    )
    .map_err(|e| format(format!("run state: {e}")))?;
    let number = path.file_name().and_then(|n| checkpoint_number(&n.to_string_lossy()));
    if number != Some(state.checkpoint) {
        return Err(format(format!(
            "its parts disagree: it holds the run state of checkpoint {}, its name says {number:?}",
            state.checkpoint
        )));
    }
    weights::load(gpu, model, path, LoadScope::Full)?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| format(e.to_string()))?;
    load_moments(gpu, path, &st, adam, &model.parameters())?;
    adam.step = state.adam_step;
    Ok(state)
}

const KEY_RUN_STATE: &str = "relmobnet.run_state";

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text =
        serde_json::to_string_pretty(value).map_err(|e| Error::InvalidArgument(format!("{}: {e}", path.display())))?;
    write_atomically(path, text.as_bytes())
}

pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| Error::Format { path: path.to_path_buf(), message: format!("{e}") })
}

/// The optimizer's moments as named f32 tensors (`optimizer.<parameter>.exp_avg`, `…exp_avg_sq`).
fn optimizer_tensors(adam: &Adam, params: &[(String, Tensor)]) -> Result<Vec<weights::NamedBytes>> {
    let mut tensors = Vec::new();
    for (name, p) in params {
        if let Some(s) = adam.state(p) {
            for (suffix, t) in [("exp_avg", &s.exp_avg), ("exp_avg_sq", &s.exp_avg_sq)] {
                let v = t.to_vec()?;
                tensors.push((
                    format!("{OPTIMIZER_PREFIX}{name}.{suffix}"),
                    safetensors::Dtype::F32,
                    t.dims().to_vec(),
                    bytemuck::cast_slice(&v).to_vec(),
                ));
            }
        }
    }
    Ok(tensors)
}

/// Restores the moments of every parameter; a checkpoint after a step must have both for
/// each parameter with the parameter's shape.
fn load_moments(
    gpu: &Gpu,
    path: &Path,
    st: &safetensors::SafeTensors<'_>,
    adam: &mut Adam,
    params: &[(String, Tensor)],
) -> Result<()> {
    let format = |message: String| Error::Format { path: path.to_path_buf(), message };
    for (name, p) in params {
        let mut missing = Vec::new();
        let mut get = |suffix: &str| -> Result<Option<Tensor>> {
            let key = format!("{OPTIMIZER_PREFIX}{name}.{suffix}");
            match st.tensor(&key) {
                Ok(v) if v.shape() == p.dims() && v.dtype() == safetensors::Dtype::F32 => Ok(Some(Tensor::from_slice(
                    gpu,
                    &bytemuck::pod_collect_to_vec::<u8, f32>(v.data()),
                    p.shape().clone(),
                )?)),
                Ok(v) => Err(format(format!("{key} is {:?} {:?}, expected F32 {:?}", v.dtype(), v.shape(), p.dims()))),
                Err(_) => {
                    missing.push(key);
                    Ok(None)
                }
            }
        };
        // A parameter Adam never stepped (no gradient yet) has neither moment; one with only
        // one of the two is a broken file.
        match (get("exp_avg")?, get("exp_avg_sq")?) {
            (Some(m), Some(v)) => adam.set_state(p, AdamState { exp_avg: m, exp_avg_sq: v }),
            (None, None) => {}
            _ => return Err(format(format!("{name} has one of its two optimizer moments: {}", missing.join(", ")))),
        }
    }
    Ok(())
}

/// The metadata a checkpoint of `stage` carries.
pub fn checkpoint_info(cfg: &TrainConfig, stage: &Stage) -> CheckpointInfo {
    CheckpointInfo {
        input_height: Some(cfg.height),
        stage: Some(stage.id.to_string()),
        label_set: Some(stage.labels.name().to_string()),
        translation_units: Some(stage.units(&cfg.units)),
        scenes: Some(
            cfg.scenes
                .iter()
                .map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
                .collect::<Vec<_>>()
                .join(","),
        ),
        engine_version: None,
    }
}

/// `steps.csv`: one row per finished step of the finished epochs.
pub fn write_step_losses(path: &Path, steps: &[StepRecord]) -> Result<()> {
    let mut s = String::from("stage,epoch,step,translation_loss,rotation_loss\n");
    for r in steps {
        s.push_str(&format!("{},{},{},{:.6},{:.6}\n", r.stage, r.epoch, r.step, r.translation, r.rotation));
    }
    write_atomically(path, s.as_bytes())
}

/// `metrics.csv`: one row per finished epoch.
pub fn write_metrics(path: &Path, history: &[EpochRecord]) -> Result<()> {
    let mut s = String::from("stage,epoch,train_loss,test_loss,median_t,median_r_deg,seconds\n");
    for r in history {
        s.push_str(&format!(
            "{},{},{:.6},{:.6},{:.6},{:.6},{:.2}\n",
            r.stage, r.epoch, r.train_loss, r.test_loss, r.median_t, r.median_r, r.seconds
        ));
    }
    write_atomically(path, s.as_bytes())
}
