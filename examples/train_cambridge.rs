//! The main job: two-stage and one-stage RelMobNet training and evaluation.
//!
//! `cargo run --release --example train_cambridge` with no arguments renders the built-in
//! synthetic scene (into data/synth, once), trains a two-stage and a one-stage model on it
//! with the default preset, evaluates both against the mean-pose baseline, writes the run
//! directories, tables and figures under runs/, and prints the results table.
//!
//! With arguments it takes the options of `relmobnet train`, e.g.
//! `-- --data /path/to/ShopFacade --preset paper --weights mobilenet_v3_large.safetensors`.

use clap::Parser;

fn main() -> anyhow::Result<()> {
    let args = relmobnet::commands::train::ExperimentArgs::parse();
    relmobnet::commands::train::experiment(&args)?;
    Ok(())
}
