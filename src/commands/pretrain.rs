//! `relmobnet pretrain`: the pretrained backbone the default preset fine-tunes, made by the
//! engine; the counterpart of the paper's ImageNet weights, from squares other than the
//! built-in one (generated worlds 1–4 by default), rendered at the training height. Two
//! phases (docs/TRAINING.md says why): turning on the spot, where the image content alone
//! fixes the rotation (stage 1); then, from that backbone with new heads, walks and turns
//! together (both stages). The backbone is written as f16 safetensors in torchvision's
//! names with the run in the file's metadata.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use clap::ValueEnum;

use crate::data::synth::{write_scene_once, Motion, SynthConfig};
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::train::{self, Progress, Schedule, TrainConfig};

/// `relmobnet pretrain`'s options. The defaults are the recipe of the shipped model.
#[derive(Args, Clone, Debug)]
pub struct PretrainArgs {
    /// Where the backbone is written (f16 safetensors).
    #[arg(long, default_value = "weights/relmobnet_backbone.safetensors")]
    pub out: PathBuf,
    /// Generated squares to pretrain in (never 0, the built-in square the main job tests on).
    #[arg(long, value_delimiter = ',', default_values_t = [1u64, 2, 3, 4])]
    pub worlds: Vec<u64>,
    /// Input height; scenes are rendered at it (16:9).
    #[arg(long, default_value_t = 96)]
    pub height: usize,
    /// Steps of the first phase: rotation, turning on the spot.
    #[arg(long, default_value_t = 1000)]
    pub turn_steps: usize,
    /// Steps of the second phase's stage 1 (unit translations); stage 2 (metric) takes half
    /// as many.
    #[arg(long, default_value_t = 1000)]
    pub walk_steps: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Held-out pairs each phase is evaluated on.
    #[arg(long, default_value_t = 250)]
    pub test_pairs: usize,
    /// Where the pretraining scenes are rendered (once).
    #[arg(long, default_value = "data/pretrain")]
    pub scenes: PathBuf,
    /// Folder for the run directories (`pretrain-turn`, `pretrain-walk`), which `--resume`
    /// continues.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    #[arg(long)]
    pub resume: bool,
    #[arg(long)]
    pub adapter: Option<String>,
}

/// A pretraining scene: its motion, training and test sequences, and seed offset.
const TURN_SCENE: (Motion, usize, usize, u64) = (Motion::Turn, 50, 2, 100);
const WALK_SCENE: (Motion, usize, usize, u64) = (Motion::Walk, 60, 3, 200);

/// The scenes of one kind, one per world, each with its own seed.
pub fn pretraining_scenes(args: &PretrainArgs, kind: (Motion, usize, usize, u64)) -> Vec<(PathBuf, SynthConfig)> {
    let (motion, train_sequences, test_sequences, seed) = kind;
    args.worlds
        .iter()
        .map(|&world| {
            let config = SynthConfig {
                seed: seed + world,
                train_sequences,
                test_sequences,
                motion,
                world,
                ..SynthConfig::at_height(args.height)
            };
            // The motion's name on the command line (`--motion turn`) names the folder.
            let motion_name = motion.to_possible_value().map(|v| v.get_name().to_string()).unwrap_or_default();
            let name = format!("{motion_name}{world}-{}x{}", config.width, config.height);
            (args.scenes.join(name), config)
        })
        .collect()
}

/// Renders the scenes that are not there yet.
fn render_missing(scenes: &[(PathBuf, SynthConfig)], progress: &Progress) -> Result<()> {
    for (dir, config) in scenes {
        let t = Instant::now();
        if let Some((train, test)) = write_scene_once(dir, config)? {
            progress.line(&format!(
                "rendered {} ({} + {} frames) in {:.1} s",
                dir.display(),
                train.len(),
                test.len(),
                t.elapsed().as_secs_f64()
            ));
        }
    }
    Ok(())
}

/// One phase's run configuration: `pairs` training pairs, stage 1 for `epochs.0` epochs
/// and stage 2 for `epochs.1` (none: stage 1 alone).
fn phase_config(
    args: &PretrainArgs,
    name: &str,
    scenes: &[(PathBuf, SynthConfig)],
    pairs: usize,
    epochs: (usize, usize),
    weights: Option<PathBuf>,
) -> TrainConfig {
    TrainConfig {
        name: name.into(),
        scenes: scenes.iter().map(|(d, _)| d.clone()).collect(),
        schedule: if epochs.1 > 0 { Schedule::TwoStage } else { Schedule::FirstStageOnly },
        height: args.height,
        batch: BATCH,
        micro_batch: BATCH,
        stage1_epochs: epochs.0,
        stage2_epochs: epochs.1,
        lr: 1e-3,
        seed: args.seed,
        weights,
        max_train_pairs: Some(pairs),
        max_test_pairs: Some(args.test_pairs),
        recalibrate_bn: true,
        recalibrate_pairs: Some(super::train::DEFAULT_RECALIBRATE_PAIRS),
        units: crate::pose::DEFAULT_UNITS.into(),
        departures: crate::train::Departures::default(),
    }
}

const BATCH: usize = 8;

/// The two phases' configurations: turning (stage 1 for `turn_steps`), then walks and turns
/// from the turning backbone with new heads (stage 1 for `walk_steps`, stage 2 for half as
/// many: `walk_steps / 2 · 8` pairs, two epochs, then one). Walking alone does not keep the
/// rotation: its pairs' translation term outweighs it (docs/TRAINING.md).
pub fn pretrain_configs(args: &PretrainArgs) -> [(TrainConfig, Vec<(PathBuf, SynthConfig)>); 2] {
    let turn = pretraining_scenes(args, TURN_SCENE);
    let walk = pretraining_scenes(args, WALK_SCENE);
    let turn_cfg = phase_config(args, "pretrain-turn", &turn, args.turn_steps * BATCH, (1, 0), None);
    let backbone = turn_backbone(args);
    let both: Vec<_> = walk.into_iter().chain(turn.iter().cloned()).collect();
    let walk_cfg = phase_config(args, "pretrain-walk", &both, args.walk_steps * BATCH / 2, (2, 1), Some(backbone));
    [(turn_cfg, turn), (walk_cfg, both)]
}

/// Where the turning phase's backbone is written for the walking phase.
fn turn_backbone(args: &PretrainArgs) -> PathBuf {
    args.runs.join("pretrain-turn").join("backbone.safetensors")
}

/// Renders the scenes, runs both phases, and writes the model. Returns the file written.
pub fn pretrain(args: &PretrainArgs) -> Result<PathBuf> {
    if args.worlds.is_empty() || args.worlds.contains(&0) {
        return Err(Error::InvalidArgument(
            "--worlds: give generated squares (1, 2, …); world 0 is the built-in square the main job is tested on"
                .into(),
        ));
    }
    let start = Instant::now();
    let progress = Progress::new(false);
    let [(turn_cfg, turn), (walk_cfg, walk)] = pretrain_configs(args);
    turn_cfg.validate()?;
    walk_cfg.validate()?;
    let gpu = super::open_gpu(&args.adapter)?;
    progress.line(&format!("adapter: {}", gpu.describe()));
    render_missing(&turn, &progress)?;
    render_missing(&walk, &progress)?;
    let turned = run_phase(&gpu, &turn_cfg, args, &progress)?;
    let (mut model, _) = crate::inference::load_model(&gpu, &turned.final_checkpoint)?;
    crate::weights::save_backbone_f16(&mut model, &turn_backbone(args), HashMap::new())?;
    let walked = run_phase(&gpu, &walk_cfg, args, &progress)?;
    let (mut model, _) = crate::inference::load_model(&gpu, &walked.final_checkpoint)?;
    let meta = metadata(args, &turned, &walked, start);
    let n = crate::weights::save_backbone_f16(&mut model, &args.out, meta)?;
    progress.line(&format!(
        "backbone ({n} tensors) written to {} after {:.0} s",
        args.out.display(),
        start.elapsed().as_secs_f64()
    ));
    Ok(args.out.clone())
}

fn run_phase(gpu: &Gpu, cfg: &TrainConfig, args: &PretrainArgs, progress: &Progress) -> Result<train::TrainOutcome> {
    let run_dir = args.runs.join(&cfg.name);
    let resume = args.resume && run_dir.join("config.json").is_file();
    progress.line(&format!("\n== {} → {}", cfg.name, run_dir.display()));
    train::train(gpu, cfg, &run_dir, resume, &mut Progress::new(false))
}

/// How the model was made, as `relmobnet.pretraining.*` metadata.
fn metadata(
    args: &PretrainArgs,
    turned: &train::TrainOutcome,
    walked: &train::TrainOutcome,
    start: Instant,
) -> HashMap<String, String> {
    let worlds: Vec<String> = args.worlds.iter().map(|w| w.to_string()).collect();
    let median_r = |o: &train::TrainOutcome| o.summaries.last().map(|s| s.median_r).unwrap_or(f64::NAN);
    let median_t = |o: &train::TrainOutcome| o.summaries.last().map(|s| s.median_t).unwrap_or(f64::NAN);
    let mut m = HashMap::new();
    let mut put = |k: &str, v: String| {
        m.insert(format!("relmobnet.pretraining.{k}"), v);
    };
    put("source", "relmobnet pretrain (this engine)".into());
    put(
        "command",
        format!(
            "relmobnet pretrain --worlds {} --height {} --turn-steps {} --walk-steps {} --seed {}",
            worlds.join(","),
            args.height,
            args.turn_steps,
            args.walk_steps,
            args.seed
        ),
    );
    put(
        "data",
        format!(
            "worlds {}: turning on the spot, then walks and turns (never the built-in square, world 0)",
            worlds_label(&args.worlds)
        ),
    );
    put("commit", source_commit());
    put(
        "steps",
        format!("{} turning + {} + {} walks and turns", args.turn_steps, args.walk_steps, args.walk_steps / 2),
    );
    put("seconds", format!("{:.0}", start.elapsed().as_secs_f64()));
    put(
        "heldout",
        format!(
            "turning: median R {:.2} deg; walks and turns: median t {:.2} m, R {:.2} deg ({} held-out pairs each)",
            median_r(turned),
            median_t(walked),
            median_r(walked),
            args.test_pairs
        ),
    );
    m
}

/// Worlds as ranges: [1, 2, 3, 4, 7] → "1-4, 7".
pub fn worlds_label(worlds: &[u64]) -> String {
    let mut sorted = worlds.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < sorted.len() {
        let mut j = i;
        while j + 1 < sorted.len() && sorted[j + 1] == sorted[j] + 1 {
            j += 1;
        }
        parts.push(if j > i { format!("{}-{}", sorted[i], sorted[j]) } else { sorted[i].to_string() });
        i = j + 1;
    }
    parts.join(", ")
}

/// The commit the source tree this binary was built from is at when it runs (its git HEAD,
/// "+dirty" with uncommitted changes to tracked files); "unknown" outside a git checkout.
fn source_commit() -> String {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(env!("CARGO_MANIFEST_DIR"))
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match git(&["rev-parse", "--short", "HEAD"]) {
        Some(commit) if !commit.is_empty() => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{commit}+dirty")
            } else {
                commit
            }
        }
        _ => "unknown (not built from a git checkout)".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worlds_read_as_ranges() {
        assert_eq!(worlds_label(&[1, 2, 3, 4]), "1-4");
        assert_eq!(worlds_label(&[4, 1, 2, 7, 9, 8]), "1-2, 4, 7-9");
        assert_eq!(worlds_label(&[3]), "3");
    }
}
