//! `relmobnet odometry`: a model's relative poses of frames K apart chained along a scene's test
//! sequences (and SIFT + LMedS's with --classical); the report of [`crate::odometry::report`].

use std::path::PathBuf;

use clap::Args;

use super::classical::ClassicalArgs;
use crate::classical;
use crate::data::cambridge::Scene;
use crate::error::{Error, Result};
use crate::odometry::report::{check_model_fits, odometry_report, Walking};
use crate::odometry::{table, DEFAULT_STEP, MODEL};

/// `relmobnet odometry`'s options.
#[derive(Args, Clone, Debug)]
pub struct OdometryArgs {
    /// The scene folder (Cambridge format) whose test sequences are walked.
    #[arg(long)]
    pub data: PathBuf,
    /// A metric RelMobNet checkpoint (stage 2 or one-stage).
    #[arg(long)]
    pub weights: PathBuf,
    /// Test sequences to walk, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    pub sequences: Vec<String>,
    /// Frames between consecutive poses; the default is the smallest gap of the pairs the
    /// models train on (RPNet's rule pairs frames 6–20 apart).
    #[arg(long, default_value_t = DEFAULT_STEP)]
    pub step: usize,
    /// Input height; default: the checkpoint's training height, else 270.
    #[arg(long)]
    pub height: Option<usize>,
    /// Output folder (refused if it exists and is not empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Also chain SIFT + LMedS (build with --features classical); its translation direction is
    /// scaled by the true step length.
    #[arg(long)]
    pub classical: bool,
    #[command(flatten)]
    pub classical_options: ClassicalArgs,
    /// GPU adapter name (substring).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// Runs the command: prints the table and where the files went; returns the rows.
pub fn odometry_command(args: &OdometryArgs) -> Result<Vec<table::Row>> {
    crate::fs::require_empty_output(&args.out, "choose another --out")?;
    let options = args.classical_options.options()?;
    if args.classical && !classical::AVAILABLE {
        return Err(Error::InvalidArgument(format!("--classical: {}", classical::HOW_TO_ENABLE)));
    }
    let scene = Scene::open(&args.data, Default::default())?;
    let gpu = super::open_gpu(&args.adapter)?;
    let (model, info) = crate::inference::load_model(&gpu, &args.weights)?;
    let units = check_model_fits(&args.weights, &info, &scene)?;
    let height = args.height.or(info.input_height).unwrap_or(crate::inference::DEFAULT_HEIGHT);
    let walking = Walking {
        scene: &scene,
        sequences: &args.sequences,
        step: args.step,
        height,
        classical: args.classical.then_some(&options),
        units: &units,
    };
    let (md, rows) = odometry_report(&gpu, &[(MODEL, &model)], &walking, &args.out)?;
    println!("{md}\nwritten to {}", args.out.display());
    Ok(rows)
}
