//! The command-line interface. Thin: it parses arguments and calls the library.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use relmobnet::{inference, Gpu, GpuOptions};

#[derive(Parser)]
#[command(name = "relmobnet", version, about = "Relative camera pose regression (RelMobNet) on a wgpu engine")]
struct Cli {
    /// Use the GPU adapter whose name contains this text (default: RELMOBNET_ADAPTER, then
    /// discrete > integrated > software).
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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
        img1: PathBuf,
        img2: PathBuf,
    },
    /// Render the built-in synthetic town-square scene in the Cambridge Landmarks format.
    Synth {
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
        #[arg(long, default_value_t = 60)]
        frames: usize,
        /// Training sequences (seq1..).
        #[arg(long, default_value_t = 4)]
        train_sequences: usize,
        /// Held-out test sequences (after the training ones).
        #[arg(long, default_value_t = 2)]
        test_sequences: usize,
    },
}

fn open_gpu(adapter: &Option<String>) -> anyhow::Result<Gpu> {
    Ok(Gpu::with_options(&GpuOptions { adapter_name: adapter.clone(), ..Default::default() })?)
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Predict { weights, height, json, img1, img2 } => {
            let gpu = open_gpu(&cli.adapter)?;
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
        Command::Synth { out, seed, width, height, frames, train_sequences, test_sequences } => {
            anyhow::ensure!(
                width >= 32 && height >= 32,
                "--width and --height must be at least 32 (got {width}×{height})"
            );
            anyhow::ensure!(
                frames >= 2 && train_sequences >= 1 && test_sequences >= 1,
                "need at least 2 frames, 1 training and 1 test sequence"
            );
            if out.exists() && std::fs::read_dir(&out).map(|mut d| d.next().is_some()).unwrap_or(true) {
                anyhow::bail!("{} exists and is not empty; choose a new folder", out.display());
            }
            let config = relmobnet::data::synth::SynthConfig {
                seed,
                width,
                height,
                train_sequences,
                test_sequences,
                frames_per_sequence: frames,
                ..Default::default()
            };
            let start = std::time::Instant::now();
            let (train, test) = relmobnet::data::synth::write_scene(&out, &config)?;
            println!(
                "wrote {} training and {} test frames ({width}×{height}) to {} in {:.1} s",
                train.len(),
                test.len(),
                out.display(),
                start.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}
