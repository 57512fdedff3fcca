//! The command-line interface. Thin: it parses arguments and calls the library.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use relmobnet::{inference, Gpu, GpuOptions};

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
    Train(relmobnet::run::ExperimentArgs),
    /// Pretrain the backbone the default preset fine-tunes, on generated squares other than
    /// the built-in one (renders them once), and write it as f16 safetensors.
    Pretrain(relmobnet::pretrain::PretrainArgs),
    /// Evaluate a checkpoint on the test pairs of one or more scenes: table, per-pair CSV, figures.
    Eval(relmobnet::scene_eval::EvalArgs),
    /// Draw keypoints of a test pair's first image and their epipolar lines in the second,
    /// from the ground truth, from SIFT + LMedS and from the model's prediction.
    Epipolar(relmobnet::scene_eval::EpipolarArgs),
    /// The classical baseline alone: SIFT + LMedS (or RANSAC) relative pose on a scene's
    /// test pairs, through OpenCV (build with --features classical).
    Classical(relmobnet::scene_eval::ClassicalCommandArgs),
    /// Visual odometry along a scene's test sequences: a model's relative poses of frames
    /// K apart chained into trajectories (and SIFT + LMedS's with --classical), TUM files,
    /// ATE / RPE / drift table and figures.
    Odometry(relmobnet::odometry::command::OdometryArgs),
    /// Time a training step and a batched inference (pairs/s, GFLOP/s, dispatches, memory).
    Bench(relmobnet::bench::BenchArgs),
    /// List the GPU adapters wgpu finds (name, backend, type, driver), preferred first.
    Adapters {
        /// Print one JSON array.
        #[arg(long)]
        json: bool,
    },
    /// Predict the relative pose from IMG1 to IMG2 with a trained checkpoint.
    Predict {
        /// RelMobNet checkpoint (safetensors, PyTorch state_dict names).
        #[arg(long)]
        weights: PathBuf,
        /// Input height; images are resized to it keeping their aspect ratio.
        /// Default: the height the checkpoint was trained at, else 270.
        #[arg(long)]
        height: Option<usize>,
        /// Print one JSON object {"translation":[x,y,z],"rotation":[w,x,y,z]}.
        #[arg(long)]
        json: bool,
        /// GPU adapter name (substring); default RELMOBNET_ADAPTER, then the best available.
        #[arg(long)]
        adapter: Option<String>,
        img1: PathBuf,
        img2: PathBuf,
    },
    /// Import a COLMAP sparse model (text or binary) as a Cambridge-format scene with
    /// consecutive-frame pairs, re-referenced to the first frame and scaled.
    ImportColmap {
        /// The model folder, e.g. DIR/sparse/0 (cameras + images, .txt or .bin).
        #[arg(long)]
        model: PathBuf,
        /// The folder of the images the model was built from.
        #[arg(long)]
        images: PathBuf,
        /// Output scene folder (refused if it exists and is not empty).
        #[arg(long)]
        out: PathBuf,
        /// Multiply translations by this factor (COLMAP models have no metric scale).
        #[arg(long, conflicts_with = "known_distance")]
        scale: Option<f64>,
        /// IMG_A IMG_B METRES: the distance between two images' camera centres in metres.
        #[arg(long, num_args = 3, value_names = ["IMG_A", "IMG_B", "METRES"])]
        known_distance: Option<Vec<String>>,
        /// Fraction of the frames (the last ones, in name order) used as the test split.
        #[arg(long, default_value_t = 0.3)]
        test_fraction: f64,
    },
    /// Restyle a scene's test images with a fast-neural-style network (the paper's
    /// texture-invariance sets): labels and pair lists copied, so `eval` runs on the output.
    Stylize(relmobnet::stylize::StylizeArgs),
    /// Render the built-in synthetic town-square scene in the Cambridge Landmarks format.
    Synth(SynthArgs),
}

/// `relmobnet synth`'s options.
#[derive(clap::Args, Debug)]
struct SynthArgs {
    /// Output scene folder (created; an existing non-empty folder is refused).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the trajectories (the scene itself is fixed).
    #[arg(long, default_value_t = 2022)]
    seed: u64,
    /// Image width in pixels.
    #[arg(long, default_value_t = 480)]
    width: usize,
    /// Image height in pixels.
    #[arg(long, default_value_t = 270)]
    height: usize,
    /// Frames per sequence.
    #[arg(long, default_value_t = relmobnet::data::synth::DEFAULT_FRAMES_PER_SEQUENCE)]
    frames: usize,
    /// Training sequences (seq1..).
    #[arg(long, default_value_t = relmobnet::data::synth::DEFAULT_TRAIN_SEQUENCES)]
    train_sequences: usize,
    /// Held-out test sequences (after the training ones).
    #[arg(long, default_value_t = relmobnet::data::synth::DEFAULT_TEST_SEQUENCES)]
    test_sequences: usize,
    /// Hand-held walks, or turning on the spot (pure rotations).
    #[arg(long, value_enum, default_value_t = relmobnet::data::synth::Motion::Walk)]
    motion: relmobnet::data::synth::Motion,
    /// Which square: 0 the built-in one, any other number a generated square of its own
    /// layout, colours, fountain and sun (for pretraining on other scenes).
    #[arg(long, default_value_t = 0)]
    world: u64,
    /// The look: the original, or one of the styles of the texture-invariance test (same
    /// geometry and poses).
    #[arg(long, value_enum, default_value_t = relmobnet::data::synth::Style::Original)]
    style: relmobnet::data::synth::Style,
    /// Render only the test split's images (a styled test set; both label files are written).
    #[arg(long)]
    test_only: bool,
}

/// `relmobnet synth`: checks the options, renders, says what it wrote.
fn synth(a: SynthArgs) -> anyhow::Result<()> {
    let (width, height) = (a.width, a.height);
    anyhow::ensure!(width >= 32 && height >= 32, "--width and --height must be at least 32 (got {width}×{height})");
    anyhow::ensure!(
        a.frames >= 2 && a.train_sequences >= 1 && a.test_sequences >= 1,
        "need at least 2 frames, 1 training and 1 test sequence"
    );
    relmobnet::fs::require_empty_output(&a.out, "choose a new folder")?;
    let config = relmobnet::data::synth::SynthConfig {
        seed: a.seed,
        width,
        height,
        train_sequences: a.train_sequences,
        test_sequences: a.test_sequences,
        frames_per_sequence: a.frames,
        motion: a.motion,
        world: a.world,
        style: a.style,
        render_train: !a.test_only,
        ..Default::default()
    };
    let start = std::time::Instant::now();
    let (train, test) = relmobnet::data::synth::write_scene(&a.out, &config)?;
    println!(
        "wrote {} training and {} test frames ({width}×{height}, style {}) to {} in {:.1} s",
        if a.test_only { 0 } else { train.len() },
        test.len(),
        a.style.name(),
        a.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn open_gpu(adapter: &Option<String>) -> anyhow::Result<Gpu> {
    Ok(Gpu::with_options(&GpuOptions::from_env(adapter.clone())?)?)
}

/// `relmobnet adapters`: one line per adapter, or one JSON array.
fn print_adapters(json: bool) -> anyhow::Result<()> {
    let adapters = relmobnet::gpu::list_adapters();
    if json {
        println!("{}", serde_json::to_string(&adapters)?);
    } else if adapters.is_empty() {
        anyhow::bail!("{}", relmobnet::gpu::INSTALL_HINT);
    } else {
        for a in &adapters {
            let kind = if a.software { "software" } else { "GPU" };
            println!("{} ({}, {}, {kind}; {})", a.name, a.backend, a.device_type, a.driver);
        }
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // The kill tests' crash point (see relmobnet::train::fail).
    if let Ok(spec) = std::env::var(relmobnet::train::fail::FAIL_AT_ENV) {
        relmobnet::train::fail::arm(&spec)?;
    }
    match cli.command {
        Command::Train(args) => {
            relmobnet::run::experiment(&args)?;
        }
        Command::Pretrain(args) => {
            relmobnet::pretrain::pretrain(&args)?;
        }
        Command::Classical(args) => {
            relmobnet::scene_eval::classical_command(&args)?;
        }
        Command::Bench(args) => {
            relmobnet::bench::run(&args)?;
        }
        Command::Adapters { json } => print_adapters(json)?,
        Command::Odometry(args) => {
            relmobnet::odometry::command::odometry_command(&args)?;
        }
        Command::Eval(args) => {
            relmobnet::scene_eval::evaluate_checkpoint(&args)?;
        }
        Command::Epipolar(args) => {
            relmobnet::scene_eval::epipolar_figure(&args)?;
        }
        Command::Predict { weights, height, json, adapter, img1, img2 } => {
            let gpu = open_gpu(&adapter)?;
            let (model, info) = inference::load_model(&gpu, &weights)
                .with_context(|| format!("loading weights {}", weights.display()))?;
            let height = height.or(info.input_height).unwrap_or(inference::DEFAULT_HEIGHT);
            let pose = inference::predict_files(&gpu, &model, &img1, &img2, height)?;
            if json {
                let t = pose.translation;
                let q = pose.rotation;
                println!(
                    "{{\"translation\":[{},{},{}],\"rotation\":[{},{},{},{}]}}",
                    t[0], t[1], t[2], q[0], q[1], q[2], q[3]
                );
            } else {
                let units = info.translation_units.as_deref().unwrap_or("label units");
                println!("adapter:     {}", gpu.describe());
                println!("input:       height {height}");
                println!(
                    "translation: [{:.4}, {:.4}, {:.4}] ({units})",
                    pose.translation[0], pose.translation[1], pose.translation[2]
                );
                println!(
                    "rotation:    [{:.5}, {:.5}, {:.5}, {:.5}] (unit quaternion w, x, y, z)",
                    pose.rotation[0], pose.rotation[1], pose.rotation[2], pose.rotation[3]
                );
            }
        }
        Command::ImportColmap { model, images, out, scale, known_distance, test_fraction } => {
            use relmobnet::data::colmap;
            anyhow::ensure!(
                test_fraction > 0.0 && test_fraction < 1.0,
                "--test-fraction must be between 0 and 1 (got {test_fraction})"
            );
            relmobnet::fs::require_empty_output(&out, "choose a new folder")?;
            let scale = match (scale, known_distance) {
                (Some(f), _) => colmap::Scale::Factor { factor: f, units: "m".into() },
                (None, Some(v)) => colmap::Scale::KnownDistance {
                    first: v[0].clone(),
                    second: v[1].clone(),
                    metres: v[2]
                        .parse()
                        .with_context(|| format!("--known-distance: {:?} is not a number of metres", v[2]))?,
                },
                (None, None) => {
                    eprintln!("no --scale or --known-distance: translations stay in COLMAP's arbitrary units");
                    colmap::Scale::Factor { factor: 1.0, units: "colmap".into() }
                }
            };
            let (_, imgs) = colmap::read_model(&model)?;
            let (imgs, units) = colmap::rereference(imgs, &scale)?;
            let test_start = colmap::test_split_start(imgs.len(), test_fraction)
                .map_err(|e| anyhow::anyhow!("{}: {e}", model.display()))?;
            let s = colmap::write_scene(&imgs, &images, &out, test_start, &units)?;
            println!(
                "wrote {} training and {} test frames (translations in {}) to {}",
                s.train_frames,
                s.test_frames,
                s.units,
                out.display()
            );
        }
        Command::Synth(args) => synth(args)?,
        Command::Stylize(args) => {
            let s = relmobnet::stylize::stylize(&args)?;
            let resumed = if s.resumed > 0 {
                format!(" ({} already there from an interrupted run)", s.resumed)
            } else {
                String::new()
            };
            println!("wrote {} restyled test images{resumed} to {}", s.written, args.out.display());
        }
    }
    Ok(())
}
