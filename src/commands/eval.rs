//! `relmobnet eval`: a checkpoint on the test pairs of one or more scenes, optionally beside
//! the classical baseline: table, per-pair CSV, figures.

use std::path::PathBuf;

use clap::Args;

use super::classical::ClassicalArgs;
use crate::classical;
use crate::data::dataset::{open_scenes, PairSet, Split};
use crate::error::{Error, Result};
use crate::eval::{self, ModelReport, Summary};
use crate::report;
use crate::train::{self, test_sample_seed};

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
    let gpu = super::open_gpu(&args.adapter)?;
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
