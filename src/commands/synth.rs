//! `relmobnet synth`: the built-in synthetic town-square scene (or a generated square) rendered
//! in the Cambridge Landmarks format.

use std::path::PathBuf;

use clap::Args;

use crate::data::synth::{self, Motion, Style, SynthConfig};

/// `relmobnet synth`'s options.
#[derive(Args, Clone, Debug)]
pub struct SynthArgs {
    /// Output scene folder (created; an existing non-empty folder is refused).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the trajectories (the scene itself is fixed).
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Image width in pixels.
    #[arg(long, default_value_t = 480)]
    pub width: usize,
    /// Image height in pixels.
    #[arg(long, default_value_t = 270)]
    pub height: usize,
    /// Frames per sequence.
    #[arg(long, default_value_t = synth::DEFAULT_FRAMES_PER_SEQUENCE)]
    pub frames: usize,
    /// Training sequences (seq1..).
    #[arg(long, default_value_t = synth::DEFAULT_TRAIN_SEQUENCES)]
    pub train_sequences: usize,
    /// Held-out test sequences (after the training ones).
    #[arg(long, default_value_t = synth::DEFAULT_TEST_SEQUENCES)]
    pub test_sequences: usize,
    /// Hand-held walks, or turning on the spot (pure rotations).
    #[arg(long, value_enum, default_value_t = Motion::Walk)]
    pub motion: Motion,
    /// Which square: 0 the built-in one, any other number a generated square of its own
    /// layout, colours, fountain and sun (for pretraining on other scenes).
    #[arg(long, default_value_t = 0)]
    pub world: u64,
    /// The look: the original, or one of the styles of the texture-invariance test (same
    /// geometry and poses).
    #[arg(long, value_enum, default_value_t = Style::Original)]
    pub style: Style,
    /// Render only the test split's images (a styled test set; both label files are written).
    #[arg(long)]
    pub test_only: bool,
}

/// Checks the options, renders, says what it wrote.
pub fn synth(a: &SynthArgs) -> anyhow::Result<()> {
    let (width, height) = (a.width, a.height);
    anyhow::ensure!(width >= 32 && height >= 32, "--width and --height must be at least 32 (got {width}×{height})");
    anyhow::ensure!(
        a.frames >= 2 && a.train_sequences >= 1 && a.test_sequences >= 1,
        "need at least 2 frames, 1 training and 1 test sequence"
    );
    crate::fs::require_empty_output(&a.out, "choose a new folder")?;
    let config = SynthConfig {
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
    let (train, test) = synth::write_scene(&a.out, &config)?;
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
