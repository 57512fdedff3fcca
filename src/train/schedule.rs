//! The stages of a schedule and the order in which an epoch visits the training pairs.

use serde::{Deserialize, Serialize};

use super::config::{Schedule, TrainConfig};
use crate::pose::LabelSet;

/// Which stage: the paper's first (unit translations) or second (metric), or the one-stage
/// ablation. Its text form names files (`stage1.safetensors`) and rows (`metrics.csv`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StageId {
    First,
    Second,
    Only,
    /// The frozen-backbone schedule's one stage: no epochs, the heads fitted at its end.
    Frozen,
}

impl StageId {
    pub fn as_str(self) -> &'static str {
        match self {
            StageId::First => "1",
            StageId::Second => "2",
            StageId::Only => "one",
            StageId::Frozen => "frozen",
        }
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One stage of a schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stage {
    pub id: StageId,
    pub labels: LabelSet,
    pub epochs: usize,
}

impl Stage {
    /// Units of the translation labels in this stage.
    pub fn units(&self, metric_units: &str) -> String {
        self.labels.units(metric_units).to_string()
    }
}

impl TrainConfig {
    pub fn stages(&self) -> Vec<Stage> {
        match self.schedule {
            Schedule::TwoStage => vec![
                Stage { id: StageId::First, labels: LabelSet::UnitTranslation, epochs: self.stage1_epochs },
                Stage { id: StageId::Second, labels: LabelSet::MetricTranslation, epochs: self.stage2_epochs },
            ],
            Schedule::FirstStageOnly => {
                vec![Stage { id: StageId::First, labels: LabelSet::UnitTranslation, epochs: self.stage1_epochs }]
            }
            Schedule::OneStage => vec![Stage {
                id: StageId::Only,
                labels: LabelSet::MetricTranslation,
                epochs: self.stage1_epochs + self.stage2_epochs,
            }],
            Schedule::FrozenBackbone => {
                vec![Stage { id: StageId::Frozen, labels: LabelSet::MetricTranslation, epochs: 0 }]
            }
        }
    }
}

/// The pair order of one epoch: a seeded shuffle, the same on resume.
pub fn epoch_order(n: usize, seed: u64, stage: usize, epoch: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n).collect();
    crate::rng::Rng::new(seed ^ ((stage as u64 + 1) << 40) ^ ((epoch as u64 + 1) << 20)).shuffle(&mut v);
    v
}
