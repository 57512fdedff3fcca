//! `relmobnet classical`: the SIFT + LMedS baseline alone on a scene's test pairs (no model,
//! no GPU), and the baseline's options that `eval`, `epipolar` and `train` share.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::classical::{self, ClassicalOptions, Gates, Robust};
use crate::data::dataset::{open_scenes, PairSet, Split};
use crate::error::{Error, Result};
use crate::report::{self, ClassicalReport};
use crate::train::test_sample_seed;

/// The classical baseline's options, shared by the commands.
#[derive(Args, Clone, Debug)]
pub struct ClassicalArgs {
    /// The robust estimator of the essential matrix.
    #[arg(long, value_enum, default_value_t = Robust::Lmeds)]
    pub method: Robust,
    /// Lowe's ratio test threshold for SIFT matches.
    #[arg(long, default_value_t = 0.75)]
    pub ratio: f64,
    /// RANSAC's inlier threshold in pixels (LMedS needs none).
    #[arg(long, default_value_t = 1.0)]
    pub ransac_threshold: f64,
    /// Fail pairs OpenCV would solve unless they have 12 matches and 12 inliers within 2 px
    /// Sampson distance (the earlier reports' gates; OpenCV has none).
    #[arg(long)]
    pub gated: bool,
}

impl ClassicalArgs {
    pub fn options(&self) -> Result<ClassicalOptions> {
        if !(self.ratio > 0.0 && self.ratio <= 1.0) {
            return Err(Error::InvalidArgument(format!("--ratio must be in (0, 1] (got {})", self.ratio)));
        }
        if !(self.ransac_threshold > 0.0 && self.ransac_threshold.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "--ransac-threshold must be a positive number of pixels (got {})",
                self.ransac_threshold
            )));
        }
        Ok(ClassicalOptions {
            method: self.method,
            ratio: self.ratio,
            ransac_threshold_px: self.ransac_threshold,
            gates: self.gated.then_some(Gates::STRICT),
        })
    }
}

/// `relmobnet classical`: the SIFT + LMedS baseline alone on a scene's test pairs.
#[derive(Args, Clone, Debug)]
pub struct ClassicalCommandArgs {
    /// Scene folder (repeatable).
    #[arg(long = "data", required = true)]
    pub data: Vec<PathBuf>,
    /// Output folder for the table and the per-pair CSV.
    #[arg(long, default_value = "runs/classical")]
    pub out: PathBuf,
    /// Use at most this many test pairs (a seeded subset).
    #[arg(long)]
    pub test_pairs: Option<usize>,
    /// The training run's seed: with the same --test-pairs, the subset is the one that run's
    /// report evaluated on.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub options: ClassicalArgs,
}

/// Runs the baseline; prints and writes its table; returns its summaries.
pub fn classical_command(args: &ClassicalCommandArgs) -> Result<Vec<classical::ClassicalSummary>> {
    let options = args.options.options()?;
    if !classical::AVAILABLE {
        return Err(Error::InvalidArgument(classical::HOW_TO_ENABLE.to_string()));
    }
    let scenes = open_scenes(&args.data)?;
    let samples = PairSet::list(&scenes, Split::Test, args.test_pairs, test_sample_seed(args.seed))?;
    let start = Instant::now();
    let ClassicalReport { label, results, summaries } = report::classical_report(&scenes, &samples, &options)?;
    std::fs::create_dir_all(&args.out).map_err(crate::fs::io_err(&args.out))?;
    let table = format!("{}.\n\n{}", options.describe(), classical::table_markdown(&label, &summaries));
    crate::fs::write_atomically(&args.out.join("classical.md"), table.as_bytes())?;
    crate::fs::write_atomically(&args.out.join("classical.csv"), classical::table_csv(&label, &summaries).as_bytes())?;
    classical::write_results_csv(&args.out.join("predictions_classical.csv"), &results)?;
    println!(
        "{label} on {} test pairs in {:.1} s\n\n{table}\nwritten to {}",
        results.len(),
        start.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(summaries)
}
