//! The run directory: its layout, the run state, the configuration, the per-epoch metrics,
//! and the model + optimizer files of a checkpoint (tensors through `weights`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::config::TrainConfig;
use super::schedule::{Stage, StageId};
use crate::error::{Error, Result};
use crate::eval::EpochRecord;
use crate::fs::{io_err, write_atomically};
use crate::gpu::Gpu;
use crate::optim::{Adam, AdamState};
use crate::tensor::Tensor;
use crate::weights::{self, CheckpointInfo};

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
    pub fn last(&self) -> PathBuf {
        self.checkpoints().join("last.safetensors")
    }
    pub fn last_optimizer(&self) -> PathBuf {
        self.checkpoints().join("last.optimizer.safetensors")
    }
    pub fn last_state(&self) -> PathBuf {
        self.checkpoints().join("last.json")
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
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text =
        serde_json::to_string_pretty(value).map_err(|e| Error::InvalidArgument(format!("{}: {e}", path.display())))?;
    write_atomically(path, text.as_bytes())
}

pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| Error::Format { path: path.to_path_buf(), message: format!("{e}") })
}

/// Saves the optimizer state (exp_avg, exp_avg_sq per parameter, and the step count).
pub fn save_optimizer(path: &Path, adam: &Adam, params: &[(String, Tensor)]) -> Result<()> {
    let mut tensors = Vec::new();
    for (name, p) in params {
        if let Some(s) = adam.state(p) {
            for (suffix, t) in [("exp_avg", &s.exp_avg), ("exp_avg_sq", &s.exp_avg_sq)] {
                let v = t.to_vec()?;
                tensors.push((
                    format!("{name}.{suffix}"),
                    safetensors::Dtype::F32,
                    t.dims().to_vec(),
                    bytemuck::cast_slice(&v).to_vec(),
                ));
            }
        }
    }
    let mut meta = HashMap::new();
    meta.insert("step".to_string(), adam.step.to_string());
    write_atomically(path, &weights::serialize(&tensors, meta)?)
}

/// Loads what [`save_optimizer`] wrote into `adam` for `params`.
pub fn load_optimizer(gpu: &Gpu, path: &Path, adam: &mut Adam, params: &[(String, Tensor)]) -> Result<()> {
    let format = |message: String| Error::Format { path: path.to_path_buf(), message };
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| format(e.to_string()))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| format(e.to_string()))?;
    adam.step = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("step"))
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| format("no step count".into()))?;
    for (name, p) in params {
        let get = |suffix: &str| -> Result<Option<Tensor>> {
            match st.tensor(&format!("{name}.{suffix}")) {
                Ok(v) if v.shape() == p.dims() => Ok(Some(Tensor::from_slice(
                    gpu,
                    &bytemuck::pod_collect_to_vec::<u8, f32>(v.data()),
                    p.shape().clone(),
                )?)),
                Ok(v) => Err(format(format!("{name}.{suffix} has shape {:?}, expected {:?}", v.shape(), p.dims()))),
                Err(_) => Ok(None),
            }
        };
        if let (Some(m), Some(v)) = (get("exp_avg")?, get("exp_avg_sq")?) {
            adam.set_state(p, AdamState { exp_avg: m, exp_avg_sq: v });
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
