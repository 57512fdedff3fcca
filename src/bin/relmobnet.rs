//! The command-line interface: parses the arguments and dispatches to `relmobnet::commands`,
//! where each subcommand lives whole.

use clap::{Parser, Subcommand};
use relmobnet::commands::{
    adapters, bench, classical, epipolar, eval, import_colmap, odometry, predict, pretrain, stylize, synth, train,
};

#[derive(Parser)]
#[command(name = "relmobnet", version, about = "Relative camera pose regression (RelMobNet) on a wgpu engine")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train two-stage and/or one-stage models and evaluate them (the main job; without
    /// --data on the built-in synthetic scene).
    Train(Box<train::ExperimentArgs>),
    /// Pretrain the backbone the default preset fine-tunes, on generated squares other than
    /// the built-in one (renders them once), and write it as f16 safetensors.
    Pretrain(Box<pretrain::PretrainArgs>),
    /// Evaluate a checkpoint on the test pairs of one or more scenes: table, per-pair CSV, figures.
    Eval(eval::EvalArgs),
    /// Draw keypoints of a test pair's first image and their epipolar lines in the second,
    /// from the ground truth, from SIFT + LMedS and from the model's prediction.
    Epipolar(epipolar::EpipolarArgs),
    /// The classical baseline alone: SIFT + LMedS (or RANSAC) relative pose on a scene's
    /// test pairs, through OpenCV (build with --features classical).
    Classical(classical::ClassicalCommandArgs),
    /// Visual odometry along a scene's test sequences: a model's relative poses of frames
    /// K apart chained into trajectories (and SIFT + LMedS's with --classical), TUM files,
    /// ATE / RPE / drift table and figures.
    Odometry(odometry::OdometryArgs),
    /// Time a training step and a batched inference (pairs/s, GFLOP/s, dispatches, memory).
    Bench(bench::BenchArgs),
    /// List the GPU adapters wgpu finds (name, backend, type, driver), preferred first.
    Adapters(adapters::AdaptersArgs),
    /// Predict the relative pose from IMG1 to IMG2 with a trained checkpoint.
    Predict(predict::PredictArgs),
    /// Import a COLMAP sparse model (text or binary) as a Cambridge-format scene with
    /// consecutive-frame pairs, re-referenced to the first frame and scaled.
    ImportColmap(import_colmap::ImportColmapArgs),
    /// Restyle a scene's test images with a fast-neural-style network (the paper's
    /// texture-invariance sets): labels and pair lists copied, so `eval` runs on the output.
    Stylize(stylize::StylizeArgs),
    /// Render the built-in synthetic town-square scene in the Cambridge Landmarks format.
    Synth(synth::SynthArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // The kill tests' crash point (see relmobnet::train::fail).
    if let Ok(spec) = std::env::var(relmobnet::train::fail::FAIL_AT_ENV) {
        relmobnet::train::fail::arm(&spec)?;
    }
    match cli.command {
        Command::Train(a) => drop(train::experiment(&a)?),
        Command::Pretrain(a) => drop(pretrain::pretrain(&a)?),
        Command::Eval(a) => drop(eval::evaluate_checkpoint(&a)?),
        Command::Epipolar(a) => epipolar::epipolar_figure(&a)?,
        Command::Classical(a) => drop(classical::classical_command(&a)?),
        Command::Odometry(a) => drop(odometry::odometry_command(&a)?),
        Command::Bench(a) => bench::run(&a)?,
        Command::Adapters(a) => adapters::adapters(&a)?,
        Command::Predict(a) => predict::predict(&a)?,
        Command::ImportColmap(a) => import_colmap::import_colmap(&a)?,
        Command::Stylize(a) => stylize::run(&a)?,
        Command::Synth(a) => synth::synth(&a)?,
    }
    Ok(())
}
