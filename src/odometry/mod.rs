//! Visual odometry from chained relative poses: along each test sequence, the relative pose
//! of frames (i, i + K) from the model (and from SIFT + LMedS where that is built) composed
//! into camera poses from the first frame's true pose, against the ground truth, with the
//! TUM benchmark's figures ([`metrics`]) and trajectories in its file format ([`tum`]).

pub mod metrics;
pub mod report;
pub mod table;
pub mod tum;

use std::collections::BTreeMap;

use crate::classical::{self, ClassicalOptions};
use crate::data::cambridge::Scene;
use crate::data::dataset::{PairSet, Split};
use crate::data::pairs::Pair;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::RelMobNet;
use crate::pose::{self, CameraPose, LabelSet, RelPose};
use metrics::WorldPose;

/// The default step: the smallest frame gap of RPNet's pairs, the ones the models train on
/// (a model never shown neighbouring frames should not be judged on them).
pub const DEFAULT_STEP: usize = crate::data::pairs::MIN_GAP;

/// One sequence's frames taken every `step` frames, in name order (indices into the test split).
#[derive(Clone, Debug, PartialEq)]
pub struct Chain {
    pub sequence: String,
    pub frames: Vec<usize>,
    /// Each pose's position in the sequence (0, K, 2K, …): the TUM files' timestamps.
    pub positions: Vec<usize>,
}

impl Chain {
    /// The chain's steps as pairs of test frames.
    pub fn pairs(&self) -> Vec<Pair> {
        self.frames.windows(2).map(|w| Pair { first: w[0], second: w[1] }).collect()
    }
}

/// The chains of the test sequences named, in name order; when `wanted` is empty, of every
/// test sequence long enough for two poses at this step (the others are skipped, named in
/// [`Chains::skipped`]). Errors name a sequence that is unknown or, when named, too short.
pub fn chains(scene: &Scene, wanted: &[String], step: usize) -> Result<Chains> {
    if step == 0 {
        return Err(Error::InvalidArgument("the odometry step must be at least one frame".into()));
    }
    let mut by_seq: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, f) in scene.test.iter().enumerate() {
        by_seq.entry(f.sequence.as_str()).or_default().push(i);
    }
    for w in wanted {
        if !by_seq.contains_key(w.as_str()) {
            let known: Vec<&str> = by_seq.keys().copied().collect();
            return Err(Error::InvalidArgument(format!(
                "{}: no test sequence {w:?} (its test sequences: {})",
                scene.root.display(),
                known.join(", ")
            )));
        }
    }
    let (mut out, mut skipped) = (Vec::new(), Vec::new());
    for (seq, mut idx) in by_seq {
        if !wanted.is_empty() && !wanted.iter().any(|w| w == seq) {
            continue;
        }
        idx.sort_by(|&a, &b| scene.test[a].name.cmp(&scene.test[b].name));
        if idx.len() <= step && wanted.is_empty() {
            skipped.push(format!("{seq} ({} frames)", idx.len()));
            continue;
        }
        if idx.len() <= step {
            return Err(Error::InvalidArgument(format!(
                "{}: test sequence {seq} has {} frames, fewer than the two poses a step of {step} frames needs",
                scene.root.display(),
                idx.len()
            )));
        }
        let positions: Vec<usize> = (0..idx.len()).step_by(step).collect();
        out.push(Chain { sequence: seq.to_string(), frames: positions.iter().map(|&p| idx[p]).collect(), positions });
    }
    if out.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "{}: no test sequence has the two poses a step of {step} frames needs (skipped: {})",
            scene.root.display(),
            skipped.join(", ")
        )));
    }
    Ok(Chains { chains: out, skipped })
}

/// The chains of a scene's test sequences, and those too short to walk.
#[derive(Clone, Debug, PartialEq)]
pub struct Chains {
    pub chains: Vec<Chain>,
    /// "SEQUENCE (N frames)" for each sequence skipped as too short.
    pub skipped: Vec<String>,
}

/// Camera poses from `start` by applying each relative pose in turn ([`pose::compose`]).
pub fn compose_chain(start: CameraPose, steps: &[RelPose]) -> Vec<CameraPose> {
    let mut poses = vec![start];
    for s in steps {
        let next = pose::compose(poses.last().expect("starts with one pose"), s);
        poses.push(next);
    }
    poses
}

/// One estimator's trajectory along a chain.
#[derive(Clone, Debug)]
pub struct Track {
    pub estimator: String,
    pub poses: Vec<CameraPose>,
    /// Steps the estimator could not solve (taken as no motion).
    pub failed_steps: usize,
}

/// A chain with its ground truth and every estimator's track.
#[derive(Clone, Debug)]
pub struct Walk {
    pub chain: Chain,
    pub truth: Vec<CameraPose>,
    pub tracks: Vec<Track>,
}

/// The name of the model's tracks and of the classical ones.
pub const MODEL: &str = "model";
pub const CLASSICAL: &str = "sift-lmeds";

/// Every chain's ground truth and each named model's track (and the classical baseline's,
/// given its options), the images at `height`.
pub fn walks(
    gpu: &Gpu,
    models: &[(&str, &RelMobNet)],
    scene: &Scene,
    chains: &[Chain],
    height: usize,
    classical: Option<&ClassicalOptions>,
) -> Result<Vec<Walk>> {
    let pairs: Vec<(usize, Pair)> = chains.iter().flat_map(|c| c.pairs()).map(|p| (0, p)).collect();
    let set = PairSet::of_pairs(std::slice::from_ref(scene), Split::Test, &pairs, height)?;
    let mut predicted: Vec<(&str, Vec<RelPose>)> = Vec::new();
    for &(name, model) in models {
        let (results, _) = crate::train::evaluate(gpu, model, &set, LabelSet::MetricTranslation)?;
        let rel = results.iter().map(|r| RelPose {
            translation: glam::DVec3::from(r.t_pred),
            rotation: pose::quat_wxyz(r.q_pred[0], r.q_pred[1], r.q_pred[2], r.q_pred[3]),
        });
        predicted.push((name, rel.collect()));
    }
    let classical_steps = match classical {
        Some(options) => Some(classical_steps(scene, &set, options)?),
        None => None,
    };
    let mut walks = Vec::new();
    let mut at = 0;
    for chain in chains {
        let truth: Vec<CameraPose> = chain.frames.iter().map(|&f| scene.test[f].pose).collect();
        let n = chain.frames.len() - 1;
        let mut tracks: Vec<Track> = predicted
            .iter()
            .map(|(name, p)| Track {
                estimator: name.to_string(),
                poses: compose_chain(truth[0], &p[at..at + n]),
                failed_steps: 0,
            })
            .collect();
        if let Some(steps) = &classical_steps {
            let chosen = &steps[at..at + n];
            let rel: Vec<RelPose> = chosen.iter().map(|s| s.unwrap_or(IDENTITY)).collect();
            let failed_steps = chosen.iter().filter(|s| s.is_none()).count();
            tracks.push(Track { estimator: CLASSICAL.into(), poses: compose_chain(truth[0], &rel), failed_steps });
        }
        walks.push(Walk { chain: chain.clone(), truth, tracks });
        at += n;
    }
    Ok(walks)
}

const IDENTITY: RelPose = RelPose { translation: glam::DVec3::ZERO, rotation: glam::DQuat::IDENTITY };

/// SIFT + LMedS on each step: a rotation and a direction, the direction scaled by the true
/// step length (the essential matrix has no scale); `None` where it failed.
fn classical_steps(scene: &Scene, set: &PairSet, options: &ClassicalOptions) -> Result<Vec<Option<RelPose>>> {
    let results = classical::evaluate(std::slice::from_ref(scene), &set.samples, options)?;
    Ok(results
        .iter()
        .map(|r| {
            r.solved()
                .map(|e| RelPose { translation: e.direction * r.truth.translation.length(), rotation: e.rotation })
        })
        .collect())
}

/// A walk's poses as camera-to-world transforms (the TUM files' and the metrics' convention).
pub fn world_poses(poses: &[CameraPose]) -> Vec<WorldPose> {
    poses.iter().map(WorldPose::of).collect()
}

/// The frames' names of a chain (for error messages and the files' comments).
pub fn frame_names<'a>(scene: &'a Scene, chain: &Chain) -> Vec<&'a str> {
    chain.frames.iter().map(|&f| scene.test[f].name.as_str()).collect()
}
