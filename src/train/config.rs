//! What a run needs, written to `config.json`, and its validation.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// One-stage or two-stage training, or the first stage alone (pretraining on directions).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Schedule {
    TwoStage,
    OneStage,
    /// Stage 1 (unit translations) for `stage1_epochs`, no stage 2.
    FirstStageOnly,
}

/// Everything a run needs; written to `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub name: String,
    pub scenes: Vec<PathBuf>,
    pub schedule: Schedule,
    pub height: usize,
    /// Pairs per optimizer step.
    pub batch: usize,
    /// Pairs per forward/backward pass (gradient accumulation when below `batch`).
    pub micro_batch: usize,
    pub stage1_epochs: usize,
    pub stage2_epochs: usize,
    pub lr: f64,
    pub seed: u64,
    /// torchvision MobileNetV3-Large backbone weights, or a full RelMobNet checkpoint.
    pub weights: Option<PathBuf>,
    pub max_train_pairs: Option<usize>,
    pub max_test_pairs: Option<usize>,
    /// Recompute the batch-norm running statistics over the training set (cumulative
    /// average) before every evaluation: each epoch's and each stage's final one.
    pub recalibrate_bn: bool,
    /// Recalibrate over the first this many training pairs (a seeded random subset, since
    /// the training set is one) instead of all of them.
    #[serde(default)]
    pub recalibrate_pairs: Option<usize>,
    /// Units of the metric translation labels (from the scenes).
    pub units: String,
}

impl TrainConfig {
    /// The seed of the test split's pair sampling (the baseline and `eval` use the same).
    pub fn test_seed(&self) -> u64 {
        test_sample_seed(self.seed)
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidArgument(m));
        if self.scenes.is_empty() {
            return bad("at least one --data scene folder is needed".into());
        }
        if self.height < crate::preprocess::MIN_SIDE {
            return bad(format!(
                "--height {} is below the model's minimum of {}",
                self.height,
                crate::preprocess::MIN_SIDE
            ));
        }
        if self.batch == 0 || self.micro_batch == 0 || self.micro_batch > self.batch {
            return bad(format!(
                "--batch must be ≥ 1 and --micro-batch between 1 and the batch (got {} and {})",
                self.batch, self.micro_batch
            ));
        }
        if self.stage1_epochs + self.stage2_epochs == 0
            || (self.schedule == Schedule::TwoStage && (self.stage1_epochs == 0 || self.stage2_epochs == 0))
            || (self.schedule == Schedule::FirstStageOnly && self.stage1_epochs == 0)
        {
            return bad(format!("epochs must be positive (got {} + {})", self.stage1_epochs, self.stage2_epochs));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad(format!("--lr must be positive (got {})", self.lr));
        }
        if self.max_train_pairs == Some(0) || self.max_test_pairs == Some(0) || self.recalibrate_pairs == Some(0) {
            return bad("pair limits must be at least 1".into());
        }
        Ok(())
    }
}

/// The seed of the test-pair sample a run of seed `seed` evaluates on (so `relmobnet eval`
/// and `relmobnet classical` with the same `--seed` and `--test-pairs` take the same pairs).
pub fn test_sample_seed(seed: u64) -> u64 {
    seed ^ 1
}
