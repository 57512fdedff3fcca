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
    /// No fine-tuning: the heads fitted on the starting backbone's frozen features of the
    /// metric labels with the final fit's settings (a linear probe; what fine-tuning must beat).
    FrozenBackbone,
}

/// When the heads are fitted on frozen features ([`super::head_fit`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum HeadFitPlan {
    /// Never: the paper's procedure (new heads at the label means, fine-tuned with the backbone).
    #[default]
    None,
    /// Before each stage fine-tunes (the LP of LP-FT).
    Before,
    /// Once, on the final features, before the final evaluation.
    After,
    /// Before each stage and once more at the end.
    Both,
    /// Before the first stage and after the last (not at the switch between two stages).
    FirstAndLast,
}

impl HeadFitPlan {
    /// Whether the heads are fitted before stage `index` (from 0) fine-tunes.
    pub fn before(self, index: usize) -> bool {
        matches!(self, HeadFitPlan::Before | HeadFitPlan::Both) || (self == HeadFitPlan::FirstAndLast && index == 0)
    }
    pub fn after(self) -> bool {
        matches!(self, HeadFitPlan::After | HeadFitPlan::Both | HeadFitPlan::FirstAndLast)
    }
}

/// What the translation head does at the switch from unit to metric labels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum StageSwitch {
    /// Its output is multiplied by the ratio of the labels' mean lengths.
    #[default]
    Rescale,
    /// It is fitted to the metric labels on frozen features (the rotation head is kept).
    Refit,
}

/// Fine-tuning departures from the paper's procedure; the default is the paper's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Departures {
    pub head_fit: HeadFitPlan,
    pub head_fit_config: super::head_fit::HeadFitConfig,
    /// The fit on the final features, where it differs from the others (`None`: the same as
    /// `head_fit_config`): the reported model's heads, so worth more pairs and steps.
    #[serde(default)]
    pub final_fit: Option<super::head_fit::HeadFitConfig>,
    pub switch: StageSwitch,
    /// The backbone's learning rate as a share of the heads' (discriminative rates).
    pub backbone_lr_scale: f64,
    /// Steps of linear learning-rate warm-up at each stage start (0: none).
    pub warmup_steps: usize,
    /// Before the final head fit, the backbone moved to w0 + α·(w − w0) toward the one the
    /// run started from (WiSE-FT, in `train::wise`); `None`: kept as fine-tuned.
    #[serde(default)]
    pub wise: Option<f64>,
    /// `features.0` to `features.{K-1}` (the stem, then blocks 1 to K − 1) frozen from the
    /// first fine-tuning step: no gradient, and batch norms normalising by the statistics they
    /// hold then (the run's first recalibration where the heads are fitted first), which later
    /// recalibrations keep (`MobileNetV3Large::fixed_prefix`). 0: none, the paper's.
    #[serde(default)]
    pub freeze_blocks: usize,
}

impl Default for Departures {
    fn default() -> Self {
        Departures {
            head_fit: HeadFitPlan::None,
            // 500 steps of 256 pairs: the same 128 000 pair-visits as 2 000 of 64 in a quarter of
            // the Adam steps, where Adam over the heads is a fit's largest cost (docs/TRAINING.md).
            head_fit_config: super::head_fit::HeadFitConfig { pairs: Some(4000), steps: 500, batch: 256, lr: 1e-3 },
            final_fit: None,
            switch: StageSwitch::Rescale,
            backbone_lr_scale: 1.0,
            warmup_steps: 0,
            wise: None,
            freeze_blocks: 0,
        }
    }
}

impl Departures {
    /// How the fit on the final features runs.
    pub fn final_fit_config(&self) -> super::head_fit::HeadFitConfig {
        self.final_fit.unwrap_or(self.head_fit_config)
    }

    /// The learning-rate factor of a stage's step `step` (from 0): linear from 1/warmup to 1.
    pub fn warmup_factor(&self, step: usize) -> f64 {
        if self.warmup_steps == 0 {
            1.0
        } else {
            ((step + 1) as f64 / self.warmup_steps as f64).min(1.0)
        }
    }

    /// Whether the run is the paper's procedure (no departure at all).
    pub fn is_paper(&self) -> bool {
        self.head_fit == HeadFitPlan::None
            && self.switch == StageSwitch::Rescale
            && self.backbone_lr_scale == 1.0
            && self.warmup_steps == 0
            && self.wise.is_none()
            && self.freeze_blocks == 0
    }

    /// Every departure in words, for reports ("none" for the paper's procedure).
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        let mut fit = self.head_fit_config.describe();
        if self.head_fit.after() && self.final_fit_config() != self.head_fit_config {
            fit = format!("{fit}; the final fit {}", self.final_fit_config().describe());
        }
        match self.head_fit {
            HeadFitPlan::None => {}
            HeadFitPlan::Before => parts.push(format!("heads fitted on frozen features before each stage ({fit})")),
            HeadFitPlan::After => parts.push(format!("heads fitted on the final frozen features ({fit})")),
            HeadFitPlan::Both => {
                parts.push(format!("heads fitted on frozen features before each stage and at the end ({fit})"))
            }
            HeadFitPlan::FirstAndLast => parts.push(format!(
                "heads fitted on frozen features before the first stage and on the final ones at the end ({fit})"
            )),
        }
        if self.switch == StageSwitch::Refit {
            parts.push("translation head refitted to the metric labels at the stage switch".into());
        }
        if self.backbone_lr_scale != 1.0 {
            parts.push(format!("backbone at {}× the heads' learning rate", self.backbone_lr_scale));
        }
        if self.warmup_steps > 0 {
            parts.push(format!("{}-step linear warm-up at each stage start", self.warmup_steps));
        }
        if let Some(alpha) = self.wise {
            parts.push(format!(
                "backbone moved back toward the pretrained one before the final fit, w0 + {alpha}·(w − w0) (WiSE-FT)"
            ));
        }
        if self.freeze_blocks > 0 {
            parts.push(format!(
                "{} frozen from the first step, on their statistics then",
                frozen_layers(self.freeze_blocks)
            ));
        }
        if parts.is_empty() {
            "none (the paper's procedure)".into()
        } else {
            parts.join("; ")
        }
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.backbone_lr_scale >= 0.0 && self.backbone_lr_scale.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "--backbone-lr-scale must be ≥ 0 (got {})",
                self.backbone_lr_scale
            )));
        }
        if let Some(alpha) = self.wise {
            if !(0.0..=1.0).contains(&alpha) {
                return Err(Error::InvalidArgument(format!("--wise must be within 0 and 1 (got {alpha})")));
            }
            if !self.head_fit.after() {
                return Err(Error::InvalidArgument(
                    "--wise moves the backbone before the final head fit: it needs one (--head-fit after, both or first-and-last)".into(),
                ));
            }
        }
        if self.freeze_blocks > crate::nn::FIXABLE {
            return Err(Error::InvalidArgument(format!(
                "--freeze-blocks {} is more than the stem and the {} blocks ({}; features.16 always trains)",
                self.freeze_blocks,
                crate::nn::FIXABLE - 1,
                crate::nn::FIXABLE
            )));
        }
        if self.head_fit != HeadFitPlan::None || self.switch == StageSwitch::Refit {
            self.head_fit_config.validate()?;
        }
        if self.head_fit.after() {
            self.final_fit_config().validate()?;
        }
        Ok(())
    }
}

/// `features.0..k` in words: "the stem", "the stem and block 1", "the stem and blocks 1–7".
fn frozen_layers(k: usize) -> String {
    match k {
        0 => "nothing".into(),
        1 => "the stem (features.0)".into(),
        2 => "the stem and block 1 (features.0–1)".into(),
        k => format!("the stem and blocks 1–{} (features.0–{})", k - 1, k - 1),
    }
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
    /// Recalibrate over this many training pairs, drawn uniformly at random over every
    /// scene and walk (seeded, `train::recalibration_sample`), instead of all of them.
    #[serde(default)]
    pub recalibrate_pairs: Option<usize>,
    /// Units of the metric translation labels (from the scenes).
    pub units: String,
    /// Departures from the paper's fine-tuning procedure (absent in older runs: none).
    #[serde(default)]
    pub departures: Departures,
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
        if self.schedule == Schedule::FrozenBackbone && !self.departures.head_fit.after() {
            return bad("the frozen-backbone schedule fits the heads on the final features: it needs a head-fit plan \
                 with a final fit (--head-fit both, after or first-and-last), not the paper's procedure"
                .into());
        }
        if (self.schedule != Schedule::FrozenBackbone && self.stage1_epochs + self.stage2_epochs == 0)
            || (self.schedule == Schedule::TwoStage && (self.stage1_epochs == 0 || self.stage2_epochs == 0))
            || (self.schedule == Schedule::FirstStageOnly && self.stage1_epochs == 0)
        {
            return bad(format!("epochs must be positive (got {} + {})", self.stage1_epochs, self.stage2_epochs));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad(format!("--lr must be positive (got {})", self.lr));
        }
        self.departures.validate()?;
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
