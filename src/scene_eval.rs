//! The commands that evaluate on a scene's test pairs: `relmobnet eval` (a checkpoint,
//! optionally beside the classical baseline), `relmobnet epipolar` (the four-panel figure of
//! one pair) and `relmobnet classical` (SIFT + LMedS alone, no model, no GPU).

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::classical::{self, ClassicalOptions, Gates, Robust};
use crate::data::dataset::{open_scenes, PairSet, Split};
use crate::error::{Error, Result};
use crate::eval::{self, ModelReport, Summary};
use crate::gpu::{Gpu, GpuOptions};
use crate::report::{self, ClassicalReport};
use crate::train::{self, test_sample_seed};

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

/// `relmobnet eval`: a checkpoint on the test pairs of one or more scenes.
#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// RelMobNet checkpoint.
    #[arg(long)]
    pub weights: PathBuf,
    /// Scene folder (repeatable).
    #[arg(long = "data", required = true)]
    pub data: Vec<PathBuf>,
    /// Input height (default: the checkpoint's, else 270).
    #[arg(long)]
    pub height: Option<usize>,
    /// Use at most this many test pairs (a seeded subset).
    #[arg(long)]
    pub test_pairs: Option<usize>,
    /// The training run's seed: with the same --test-pairs, the subset is the one that run's
    /// report evaluated on.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder for the table, the per-pair CSV and the figures.
    #[arg(long, default_value = "runs/eval")]
    pub out: PathBuf,
    /// Evaluate against unit-length translations (a stage-1 model) instead of metric ones.
    #[arg(long)]
    pub unit_translation: bool,
    /// Add the classical SIFT + LMedS baseline's row on the same test pairs.
    #[arg(long)]
    pub classical: bool,
    #[command(flatten)]
    pub classical_options: ClassicalArgs,
    #[arg(long)]
    pub adapter: Option<String>,
}

/// Evaluates a checkpoint (and the classical baseline with `--classical`); prints and
/// writes the tables and figures; returns the model's summaries.
pub fn evaluate_checkpoint(args: &EvalArgs) -> Result<Vec<Summary>> {
    let classical_options = args.classical_options.options()?;
    if args.classical && !classical::AVAILABLE {
        return Err(Error::InvalidArgument(format!("--classical: {}", classical::HOW_TO_ENABLE)));
    }
    let gpu = Gpu::with_options(&GpuOptions::from_env(args.adapter.clone())?)?;
    let (model, info) = crate::inference::load_model(&gpu, &args.weights)?;
    let height = args.height.or(info.input_height).unwrap_or(crate::inference::DEFAULT_HEIGHT);
    let scenes = open_scenes(&args.data)?;
    let set = PairSet::load(&scenes, Split::Test, height, args.test_pairs, test_sample_seed(args.seed))?;
    let labels = if args.unit_translation {
        crate::pose::LabelSet::UnitTranslation
    } else {
        crate::pose::LabelSet::MetricTranslation
    };
    let (results, loss) = train::evaluate(&gpu, &model, &set, labels)?;
    let sums = eval::summarize(&results);
    let scene_units = info.translation_units.clone().unwrap_or_else(|| crate::pose::DEFAULT_UNITS.into());
    let units = labels.units(&scene_units).to_string();
    let label = args.weights.file_stem().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "model".into());
    let model_report = ModelReport { label, results, summaries: sums.clone(), history: Vec::new(), steps: Vec::new() };
    let classical = match args.classical {
        true => Some(report::classical_report(&scenes, &set.samples, &classical_options)?),
        false => None,
    };
    let (table, _) = report::write_report(&args.out, "", &[model_report], classical.as_ref(), &units, &args.data)?;
    println!(
        "{} test pairs at height {height}, mean loss {loss:.4}, on {}\n\n{table}\nwritten to {}",
        set.samples.len(),
        gpu.describe(),
        args.out.display()
    );
    Ok(sums)
}

/// `relmobnet epipolar`: the epipolar figure for one test pair of a scene.
#[derive(Args, Clone, Debug)]
pub struct EpipolarArgs {
    #[arg(long)]
    pub weights: PathBuf,
    /// Scene folder.
    #[arg(long)]
    pub data: PathBuf,
    /// Index of the test pair (in the scene's test pair list).
    #[arg(long, default_value_t = 0)]
    pub pair: usize,
    /// Keypoints to draw.
    #[arg(long, default_value_t = 10)]
    pub keypoints: usize,
    /// Output PNG.
    #[arg(long, default_value = "epipolar_lines.png")]
    pub out: PathBuf,
    #[command(flatten)]
    pub classical_options: ClassicalArgs,
    #[arg(long)]
    pub adapter: Option<String>,
}

/// The four-panel figure: the third panel is the classical estimate where this build has
/// the baseline and it solves the pair.
pub fn epipolar_figure(args: &EpipolarArgs) -> Result<()> {
    let classical_options = args.classical_options.options()?;
    let gpu = Gpu::with_options(&GpuOptions::from_env(args.adapter.clone())?)?;
    let (model, info) = crate::inference::load_model(&gpu, &args.weights)?;
    let height = info.input_height.unwrap_or(crate::inference::DEFAULT_HEIGHT);
    let scenes = open_scenes(std::slice::from_ref(&args.data))?;
    let set = PairSet::load(&scenes, Split::Test, height, None, 1)?;
    let s = set.samples.get(args.pair).ok_or_else(|| {
        Error::InvalidArgument(format!("--pair {} but the scene has {} test pairs", args.pair, set.samples.len()))
    })?;
    let pred =
        crate::inference::predict_files(&gpu, &model, &args.data.join(&s.name1), &args.data.join(&s.name2), height)?;
    let predicted = crate::pose::RelPose {
        translation: glam::DVec3::from(pred.translation),
        rotation: crate::pose::quat_wxyz(pred.rotation[0], pred.rotation[1], pred.rotation[2], pred.rotation[3]),
    };
    let estimate = classical_estimate(&args.data.join(&s.name1), &args.data.join(&s.name2), &classical_options)?;
    crate::epipolar::figure(
        &args.out,
        &args.data.join(&s.name1),
        &args.data.join(&s.name2),
        &s.rel,
        estimate.as_ref().map_err(String::as_str),
        &predicted,
        args.keypoints,
    )?;
    println!(
        "{} → {}: epipolar lines from the ground truth, SIFT + {} ({}) and the prediction written to {}",
        s.name1,
        s.name2,
        classical_options.method.name(),
        estimate.as_ref().map(|_| "solved").unwrap_or_else(|e| e.as_str()),
        args.out.display()
    );
    Ok(())
}

/// The classical pose of one pair for the figure, or why there is none.
fn classical_estimate(
    image1: &std::path::Path,
    image2: &std::path::Path,
    options: &ClassicalOptions,
) -> Result<std::result::Result<crate::pose::RelPose, String>> {
    if !classical::AVAILABLE {
        return Ok(Err("not in this build".into()));
    }
    let (a, b) = (classical::read_gray(image1)?, classical::read_gray(image2)?);
    Ok(match classical::estimate_pair(&a, &b, &classical::intrinsics_for(&a), options)? {
        classical::Outcome::Solved(e) => Ok(e.rel_pose()),
        classical::Outcome::Failed { reason, .. } => Err(format!("failed ({reason})")),
    })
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
