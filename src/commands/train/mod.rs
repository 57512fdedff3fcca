//! Experiments as the command line and the main example run them: presets, the built-in
//! scene when no data is given, two-stage and one-stage training, the mean-pose baseline,
//! the results table and the figures.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, Parser, ValueEnum};

use crate::data::dataset::PairSet;
use crate::error::{Error, Result};
use crate::eval::ModelReport;
use crate::gpu::Gpu;
use crate::report;
use crate::train::{self, Progress, Schedule, TrainConfig};

mod recipe;
mod shipped;
pub use recipe::{
    default_recipe, HeadFitOption, RecipeOptions, SwitchOption, DEFAULT_FINAL_FIT, DEFAULT_FREEZE_BLOCKS,
    DEFAULT_WISE_ALPHA,
};
/// The pretrained backbone the default preset fine-tunes (weights/README.md says how it was
/// made and how to make it again with `relmobnet pretrain`), and where a run finds it.
pub use shipped::{shipped_backbone_from, SHIPPED_BACKBONE, SHIPPED_BACKBONE_IN_CHECKOUT};

/// Settings bundles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// Sized for a 2-core CPU with lavapipe, fine-tuning the shipped pretrained backbone as
    /// the paper fine-tunes ImageNet's: height 96, batch 8, 1 + 1 epochs of DEFAULT_TRAIN_PAIRS
    /// training pairs, DEFAULT_TEST_PAIRS test pairs from held-out walks, and the
    /// fine-tuning recipe of `default_recipe` (heads fitted on frozen features).
    Default,
    /// The default preset's recipe run 3× as long: 3 + 3 epochs of LONG_TRAIN_PAIRS pairs
    /// (384 steps a stage; about half an hour a model here, minutes on a GPU), to see where the curves go.
    Long,
    /// The paper's settings and procedure: height 270, batch 64, 30 + 20 epochs, every pair,
    /// new heads fine-tuned at lr 1e-3 in both stages, no departure (for real GPUs).
    Paper,
}

/// Which schedules an experiment trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Schedules {
    /// Two-stage and the one-stage ablation.
    Both,
    TwoStage,
    OneStage,
    /// No fine-tuning: heads fitted on the starting backbone's frozen features with the final
    /// fit's settings (the comparison a fine-tuned model must beat).
    Frozen,
}

impl Schedules {
    /// The schedules a `--schedules` list names, in its order, each once.
    pub fn expand(list: &[Schedules]) -> Vec<Schedule> {
        let mut out = Vec::new();
        for s in list {
            let named: &[Schedule] = match s {
                Schedules::Both => &[Schedule::TwoStage, Schedule::OneStage],
                Schedules::TwoStage => &[Schedule::TwoStage],
                Schedules::OneStage => &[Schedule::OneStage],
                Schedules::Frozen => &[Schedule::FrozenBackbone],
            };
            for &schedule in named {
                if !out.contains(&schedule) {
                    out.push(schedule);
                }
            }
        }
        out
    }
}

/// Training options shared by `relmobnet train` and the train_cambridge example.
#[derive(Args, Clone, Debug)]
pub struct TrainOptions {
    /// Scene folder in the Cambridge Landmarks format (repeat for the shared model over
    /// several scenes). Default: the built-in synthetic scene in data/synth-WxH (rendered once).
    #[arg(long = "data")]
    pub data: Vec<PathBuf>,
    /// Settings bundle; the options below override it.
    #[arg(long, value_enum, default_value_t = Preset::Default)]
    pub preset: Preset,
    /// Input height (images are resized keeping their aspect ratio).
    #[arg(long)]
    pub height: Option<usize>,
    /// Pairs per optimizer step.
    #[arg(long)]
    pub batch: Option<usize>,
    /// Pairs per forward/backward pass (gradient accumulation below the batch).
    #[arg(long)]
    pub micro_batch: Option<usize>,
    /// Epochs of stage 1 (the one-stage ablation trains stage 1 + stage 2 epochs).
    #[arg(long)]
    pub stage1_epochs: Option<usize>,
    /// Epochs of stage 2.
    #[arg(long)]
    pub stage2_epochs: Option<usize>,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Seed of the initialisation and the shuffles.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Pretrained weights: a backbone (torchvision's MobileNetV3-Large names, see
    /// weights/README.md) or a RelMobNet checkpoint to fine-tune; `none` trains from a random
    /// initialisation. Default: the shipped backbone with the default preset, none with the
    /// paper's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Use at most this many training pairs (a seeded subset).
    #[arg(long)]
    pub train_pairs: Option<usize>,
    /// Use at most this many test pairs.
    #[arg(long)]
    pub test_pairs: Option<usize>,
    /// Skip the batch-norm recalibration before evaluation.
    #[arg(long)]
    pub no_recalibrate: bool,
    /// Recalibrate over this many training pairs (default preset: 400; paper: all).
    #[arg(long)]
    pub recalibrate_pairs: Option<usize>,
    /// Folder for run directories.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Run name (default: derived from the data and the schedule).
    #[arg(long)]
    pub name: Option<String>,
    /// Continue the runs of this name from their last complete epoch.
    #[arg(long)]
    pub resume: bool,
    /// GPU adapter name (substring); default RELMOBNET_ADAPTER, then the best available.
    #[arg(long)]
    pub adapter: Option<String>,
    /// Leave out the texture-invariance report (the built-in scene's test walks in other
    /// styles; only without --data).
    #[arg(long)]
    pub no_styles: bool,
    /// Leave the classical SIFT + LMedS row out of the report.
    #[arg(long)]
    pub no_classical: bool,
    /// The classical baseline's robust estimator of the essential matrix.
    #[arg(long, value_enum, default_value_t = crate::classical::Robust::Lmeds)]
    pub classical_method: crate::classical::Robust,
    /// The classical baseline with the earlier reports' failure gates (12 matches, 12
    /// inliers within 2 px) instead of OpenCV's own acceptance.
    #[arg(long)]
    pub classical_gated: bool,
    #[command(flatten)]
    pub recipe: RecipeOptions,
}

/// The example's and `relmobnet train`'s arguments.
#[derive(Parser, Clone, Debug)]
#[command(name = "train_cambridge", about = "Two-stage and one-stage RelMobNet training and evaluation")]
pub struct ExperimentArgs {
    #[command(flatten)]
    pub train: TrainOptions,
    /// Which schedules to train, comma-separated (e.g. `two-stage,frozen`).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "both")]
    pub schedules: Vec<Schedules>,
}

/// The default preset's training pairs: 1 + 1 epochs of this many pairs is
/// DEFAULT_TRAIN_PAIRS / 8 = 128 steps a stage (the frozen early blocks buy the steps).
pub const DEFAULT_TRAIN_PAIRS: usize = 1024;
/// The long preset's training pairs (3 + 3 epochs of them: 384 steps a stage).
pub const LONG_TRAIN_PAIRS: usize = 1024;
/// The default preset's test pairs (a seeded sample of the held-out walks' pairs).
pub const DEFAULT_TEST_PAIRS: usize = 500;
/// The default preset's batch-norm recalibration pairs (the twin's research setting; not
/// measured against all pairs).
pub const DEFAULT_RECALIBRATE_PAIRS: usize = 400;

/// Where the built-in scene lives at a training height: `data/synth-WxH`.
pub fn synth_dir(height: usize) -> PathBuf {
    crate::data::synth::default_dir(height)
}

fn default_scene(height: usize, progress: &Progress) -> Result<PathBuf> {
    let dir = synth_dir(height);
    let config = crate::data::synth::SynthConfig::at_height(height);
    if crate::data::synth::is_rendered(&dir, &config) {
        return Ok(dir);
    }
    let t = Instant::now();
    progress.line(&format!("rendering the built-in synthetic scene into {} (once)…", dir.display()));
    let Some((train, test)) = crate::data::synth::write_scene_once(&dir, &config)? else { return Ok(dir) };
    progress.line(&format!(
        "rendered {} training and {} test frames in {:.1} s",
        train.len(),
        test.len(),
        t.elapsed().as_secs_f64()
    ));
    Ok(dir)
}

/// A schedule's name in run folders and reports.
pub fn schedule_label(schedule: Schedule) -> &'static str {
    match schedule {
        Schedule::TwoStage => "two-stage",
        Schedule::OneStage => "one-stage",
        Schedule::FirstStageOnly => "stage-1",
        Schedule::FrozenBackbone => "frozen",
    }
}

impl TrainOptions {
    /// `--name`, else the scenes' folder names joined by `+`.
    pub fn base_name(&self, scenes: &[PathBuf]) -> String {
        self.name.clone().unwrap_or_else(|| {
            scenes
                .iter()
                .map(|s| s.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
                .collect::<Vec<_>>()
                .join("+")
        })
    }

    /// The input height: `--height`, else the preset's.
    pub fn height(&self) -> usize {
        self.height.unwrap_or(if self.preset == Preset::Paper { 270 } else { 96 })
    }

    /// The configuration of one schedule.
    pub fn config(&self, scenes: &[PathBuf], schedule: Schedule) -> TrainConfig {
        let paper = self.preset == Preset::Paper;
        let long = self.preset == Preset::Long;
        let batch = self.batch.unwrap_or(if paper { 64 } else { 8 });
        let epochs = if paper {
            (30, 20)
        } else if long {
            (3, 3)
        } else {
            (1, 1)
        };
        let train_pairs = if long { LONG_TRAIN_PAIRS } else { DEFAULT_TRAIN_PAIRS };
        let weights = match &self.weights {
            Some(p) if p.as_os_str() == "none" => None,
            Some(p) => Some(p.clone()),
            None if paper => None,
            None => Some(working_dir().and_then(|d| shipped_backbone_from(&d)).unwrap_or(SHIPPED_BACKBONE.into())),
        };
        TrainConfig {
            name: format!("{}-{}", self.base_name(scenes), schedule_label(schedule)),
            scenes: scenes.to_vec(),
            schedule,
            height: self.height(),
            batch,
            micro_batch: self.micro_batch.unwrap_or(batch),
            stage1_epochs: self.stage1_epochs.unwrap_or(epochs.0),
            stage2_epochs: self.stage2_epochs.unwrap_or(epochs.1),
            lr: self.lr,
            seed: self.seed,
            weights,
            max_train_pairs: self.train_pairs.or(if paper { None } else { Some(train_pairs) }),
            max_test_pairs: self.test_pairs.or(if paper { None } else { Some(DEFAULT_TEST_PAIRS) }),
            recalibrate_bn: !self.no_recalibrate,
            recalibrate_pairs: self.recalibrate_pairs.or(if paper { None } else { Some(DEFAULT_RECALIBRATE_PAIRS) }),
            units: scenes
                .first()
                .map_or_else(|| crate::pose::DEFAULT_UNITS.into(), |s| crate::data::cambridge::units_of(s)),
            departures: self.recipe.departures(self.preset),
        }
    }
}

/// Runs the experiment: the schedules asked for, the baseline, the report and the figures.
pub fn experiment(args: &ExperimentArgs) -> Result<Vec<ModelReport>> {
    let start = Instant::now();
    let o = &args.train;
    let progress = Progress::new(false);
    let schedules = Schedules::expand(&args.schedules);
    check_options(o, &schedules)?;
    let gpu = crate::commands::open_gpu(&o.adapter)?;
    progress.line(&format!("adapter: {}", gpu.describe()));
    let scenes = if o.data.is_empty() { vec![default_scene(o.height(), &progress)?] } else { o.data.clone() };
    let (mut reports, mut checkpoints, mut first_fits) = (Vec::new(), Vec::new(), Vec::new());
    for &schedule in &schedules {
        let (report, checkpoint, first_fit) = train_schedule(&gpu, o, &scenes, schedule, &progress)?;
        checkpoints.push((report.label.clone(), checkpoint));
        first_fits.extend(first_fit.filter(|f| f.metric).map(|f| (report.label.clone(), f.summary)));
        reports.push(report);
    }
    let cfg = o.config(&scenes, *schedules.last().expect("at least one schedule"));
    let (baseline, test_set, scene_data) = report::mean_pose_report(&cfg)?;
    reports.push(baseline);
    let classical = classical_row(o, &scene_data, &test_set, &progress)?;
    let out = o.runs.join(format!("{}-report", o.base_name(&scenes)));
    // The recipe heads the table: a reader must know which departures from the paper made it.
    let mut heading = format!("Fine-tuning departures from the paper's procedure: {}.", cfg.departures.describe());
    if schedules.contains(&Schedule::FrozenBackbone) {
        heading.push_str(&format!(
            "\n\nThe frozen row is not fine-tuned: its heads are fitted on the starting backbone's frozen features \
             ({}), under batch-norm statistics recalibrated as the others'.",
            cfg.departures.final_fit_config().describe()
        ));
    }
    for (label, s) in &first_fits {
        // What the fine-tuning has to beat: heads alone on the starting backbone's features.
        heading.push_str(&format!(
            "\n\nBefore any fine-tuning, the {label} run's heads fitted on the starting backbone's frozen \
             features gave a median {:.3} {} / {:.2}° on the same test pairs.",
            s.median_t, cfg.units, s.median_r
        ));
    }
    let (table, mut figures) =
        report::write_report(&out, &heading, &reports, classical.as_ref(), &cfg.units, &cfg.scenes)?;
    let styled = match o.data.is_empty() && !o.no_styles {
        true => {
            let blocks = crate::report::styled::evaluate_styles(
                &gpu,
                &checkpoints,
                &reports[reports.len() - 1],
                &cfg,
                &progress,
            )?;
            let (styled, styled_figures) =
                crate::report::styled::write_styled(&out, &scenes[0], &reports, &blocks, &cfg.units)?;
            figures.extend(styled_figures);
            format!("\nTexture invariance (styled.md):\n\n{styled}")
        }
        false => String::new(),
    };
    let (odometry, odometry_figures) = crate::odometry::report::experiment_odometry(
        &gpu,
        &checkpoints,
        &cfg.scenes[0],
        cfg.height,
        classical_options(o).as_ref(),
        &out.join("odometry"),
    )?;
    figures.extend(odometry_figures);
    println!(
        "\nResults on the test pairs ({} test pairs, images {}×{}), adapter {}:\n\n{table}{styled}\n{odometry}",
        test_set.samples.len(),
        test_set.image_size().0,
        test_set.image_size().1,
        gpu.describe()
    );
    println!("report: {}", out.display());
    for f in figures {
        println!("figure: {}", f.display());
    }
    println!("total run time {:.1} s", start.elapsed().as_secs_f64());
    Ok(reports)
}

/// The classical baseline on the models' test pairs, unless asked not to or not built.
fn classical_row(
    o: &TrainOptions,
    scenes: &[crate::data::cambridge::Scene],
    test_set: &PairSet,
    progress: &Progress,
) -> Result<Option<report::ClassicalReport>> {
    if !o.no_classical && !crate::classical::AVAILABLE {
        progress.line(&format!("the report has no SIFT + LMedS row: {}", crate::classical::HOW_TO_ENABLE));
    }
    let Some(options) = classical_options(o) else { return Ok(None) };
    let t = Instant::now();
    let c = report::classical_report(scenes, &test_set.samples, &options)?;
    progress.line(&format!("{} on {} test pairs in {:.1} s", c.label, c.results.len(), t.elapsed().as_secs_f64()));
    Ok(Some(c))
}

/// The classical baseline's options, unless asked not to run it or not built.
fn classical_options(o: &TrainOptions) -> Option<crate::classical::ClassicalOptions> {
    (!o.no_classical && crate::classical::AVAILABLE).then(|| crate::classical::ClassicalOptions {
        method: o.classical_method,
        gates: o.classical_gated.then_some(crate::classical::Gates::STRICT),
        ..Default::default()
    })
}

/// Every option and folder, before any work (rendering, opening the GPU).
fn check_options(o: &TrainOptions, schedules: &[Schedule]) -> Result<()> {
    for scene in &o.data {
        if !scene.join("dataset_train.txt").is_file() || !scene.join("dataset_test.txt").is_file() {
            return Err(Error::Format {
                path: scene.clone(),
                message: "is not a scene folder (expected dataset_train.txt and dataset_test.txt)".into(),
            });
        }
    }
    let placeholder = if o.data.is_empty() { vec![synth_dir(o.height())] } else { o.data.clone() };
    for &schedule in schedules {
        let cfg = o.config(&placeholder, schedule);
        cfg.validate()?;
        if let Some(w) = cfg.weights.as_ref().filter(|w| !w.is_file()) {
            if o.weights.is_none() {
                let cwd = working_dir().unwrap_or_default();
                return Err(Error::InvalidArgument(shipped::missing_shipped_backbone(&cwd)));
            }
            return Err(Error::InvalidArgument(format!(
                "--weights {}: no such file (pass another file, or `--weights none` to train from a random initialisation)",
                w.display()
            )));
        }
        let dir = o.runs.join(&cfg.name);
        if o.resume && !dir.join("config.json").is_file() {
            return Err(Error::InvalidArgument(format!(
                "--resume: {} is not a run directory (no config.json)",
                dir.display()
            )));
        }
    }
    Ok(())
}

/// Trains one schedule and returns its report and final checkpoint.
fn train_schedule(
    gpu: &Gpu,
    o: &TrainOptions,
    scenes: &[PathBuf],
    schedule: Schedule,
    progress: &Progress,
) -> Result<(ModelReport, PathBuf, Option<crate::train::checkpoint::FirstFit>)> {
    let cfg = o.config(scenes, schedule);
    let run_dir = o.runs.join(&cfg.name);
    progress.line(&format!("\n== {} → {}", cfg.name, run_dir.display()));
    let outcome = train::train(gpu, &cfg, &run_dir, o.resume, &mut Progress::new(false))?;
    progress.line(&format!(
        "{} finished in {:.0} s; final checkpoint {}",
        cfg.name,
        outcome.seconds,
        outcome.final_checkpoint.display()
    ));
    let report = ModelReport {
        label: schedule_label(schedule).into(),
        results: outcome.results,
        summaries: outcome.summaries,
        history: outcome.history,
        steps: outcome.steps,
    };
    Ok((report, outcome.final_checkpoint, outcome.first_fit))
}

/// The working directory, where the shipped backbone is looked for first.
fn working_dir() -> Option<PathBuf> {
    std::env::current_dir().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `--schedules` list names each schedule once, in the order first named.
    #[test]
    fn a_schedule_list_expands_in_order_without_repeats() {
        let list = [Schedules::Frozen, Schedules::Both, Schedules::TwoStage];
        let want = vec![Schedule::FrozenBackbone, Schedule::TwoStage, Schedule::OneStage];
        assert_eq!(Schedules::expand(&list), want);
        let parsed = ExperimentArgs::try_parse_from(["train_cambridge", "--schedules", "two-stage,frozen"]).unwrap();
        assert_eq!(Schedules::expand(&parsed.schedules), vec![Schedule::TwoStage, Schedule::FrozenBackbone]);
        let default = ExperimentArgs::try_parse_from(["train_cambridge"]).unwrap();
        assert_eq!(Schedules::expand(&default.schedules), vec![Schedule::TwoStage, Schedule::OneStage]);
    }
}
