//! Experiments as the command line and the main example run them: presets, the built-in
//! scene when no data is given, two-stage and one-stage training, the mean-pose baseline,
//! the results table and the figures.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, Parser, ValueEnum};

use crate::data::dataset::{PairSet, Split};
use crate::error::{Error, Result};
use crate::eval::{self, ModelReport, PairResult, Summary};
use crate::gpu::{Gpu, GpuOptions};
use crate::train::{self, Progress, Schedule, TrainConfig};

/// Settings bundles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// Sized for a 2-core CPU with lavapipe, fine-tuning the shipped pretrained backbone as
    /// the paper fine-tunes ImageNet's: height 96, batch 8, 1 + 1 epochs of DEFAULT_TRAIN_PAIRS
    /// training pairs, 250 test pairs from held-out walks.
    Default,
    /// The paper's settings: height 270, batch 64, 30 + 20 epochs, every pair (for real GPUs).
    Paper,
}

/// Which schedules an experiment trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Schedules {
    /// Two-stage and the one-stage ablation.
    Both,
    TwoStage,
    OneStage,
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
}

/// The example's and `relmobnet train`'s arguments.
#[derive(Parser, Clone, Debug)]
#[command(name = "train_cambridge", about = "Two-stage and one-stage RelMobNet training and evaluation")]
pub struct ExperimentArgs {
    #[command(flatten)]
    pub train: TrainOptions,
    /// Which schedules to train.
    #[arg(long, value_enum, default_value_t = Schedules::Both)]
    pub schedules: Schedules,
}

/// The default preset's training pairs: 1 + 1 epochs of this many pairs is
/// DEFAULT_TRAIN_PAIRS / 8 steps a stage.
pub const DEFAULT_TRAIN_PAIRS: usize = 512;
/// The default preset's test pairs (a seeded sample of the held-out walks' pairs).
pub const DEFAULT_TEST_PAIRS: usize = 250;
/// The default preset's batch-norm recalibration pairs (the twin's research setting; not
/// measured against all pairs).
pub const DEFAULT_RECALIBRATE_PAIRS: usize = 400;

/// The pretrained backbone the default preset fine-tunes (weights/README.md says how it was
/// made and how to make it again with `relmobnet pretrain`).
pub const SHIPPED_BACKBONE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/relmobnet_backbone.safetensors");

/// Where the built-in scene lives at a training height: `data/synth-WxH`.
pub fn synth_dir(height: usize) -> PathBuf {
    let c = crate::data::synth::SynthConfig::at_height(height);
    PathBuf::from(format!("data/synth-{}x{}", c.width, c.height))
}

fn default_scene(height: usize, progress: &Progress) -> Result<PathBuf> {
    let dir = synth_dir(height);
    if dir.join("dataset_test.txt").is_file() {
        return Ok(dir);
    }
    let t = Instant::now();
    progress.line(&format!("rendering the built-in synthetic scene into {} (once)…", dir.display()));
    let config = crate::data::synth::SynthConfig::at_height(height);
    let Some((train, test)) = crate::data::synth::write_scene_once(&dir, &config)? else { return Ok(dir) };
    progress.line(&format!(
        "rendered {} training and {} test frames in {:.1} s",
        train.len(),
        test.len(),
        t.elapsed().as_secs_f64()
    ));
    Ok(dir)
}

/// Units of a scene's metric labels (`units.txt` beside the labels, else metres).
fn scene_units(scenes: &[PathBuf]) -> String {
    scenes
        .iter()
        .find_map(|s| std::fs::read_to_string(s.join("units.txt")).ok().map(|u| u.trim().to_string()))
        .unwrap_or_else(|| crate::pose::DEFAULT_UNITS.into())
}

/// A schedule's name in run folders and reports.
pub fn schedule_label(schedule: Schedule) -> &'static str {
    match schedule {
        Schedule::TwoStage => "two-stage",
        Schedule::OneStage => "one-stage",
        Schedule::FirstStageOnly => "stage-1",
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
        let batch = self.batch.unwrap_or(if paper { 64 } else { 8 });
        let weights = match &self.weights {
            Some(p) if p.as_os_str() == "none" => None,
            Some(p) => Some(p.clone()),
            None if paper => None,
            None => Some(PathBuf::from(SHIPPED_BACKBONE)),
        };
        TrainConfig {
            name: format!("{}-{}", self.base_name(scenes), schedule_label(schedule)),
            scenes: scenes.to_vec(),
            schedule,
            height: self.height(),
            batch,
            micro_batch: self.micro_batch.unwrap_or(batch),
            stage1_epochs: self.stage1_epochs.unwrap_or(if paper { 30 } else { 1 }),
            stage2_epochs: self.stage2_epochs.unwrap_or(if paper { 20 } else { 1 }),
            lr: self.lr,
            seed: self.seed,
            weights,
            max_train_pairs: self.train_pairs.or(if paper { None } else { Some(DEFAULT_TRAIN_PAIRS) }),
            max_test_pairs: self.test_pairs.or(if paper { None } else { Some(DEFAULT_TEST_PAIRS) }),
            recalibrate_bn: !self.no_recalibrate,
            recalibrate_pairs: self.recalibrate_pairs.or(if paper { None } else { Some(DEFAULT_RECALIBRATE_PAIRS) }),
            units: scene_units(scenes),
        }
    }
}

/// Runs the experiment: the schedules asked for, the baseline, the report and the figures.
pub fn experiment(args: &ExperimentArgs) -> Result<Vec<ModelReport>> {
    let start = Instant::now();
    let o = &args.train;
    let progress = Progress::new(false);
    let schedules: Vec<Schedule> = match args.schedules {
        Schedules::Both => vec![Schedule::TwoStage, Schedule::OneStage],
        Schedules::TwoStage => vec![Schedule::TwoStage],
        Schedules::OneStage => vec![Schedule::OneStage],
    };
    check_options(o, &schedules)?;
    let gpu = Gpu::with_options(&GpuOptions { adapter_name: o.adapter.clone(), ..Default::default() })?;
    progress.line(&format!("adapter: {}", gpu.describe()));
    let scenes = if o.data.is_empty() { vec![default_scene(o.height(), &progress)?] } else { o.data.clone() };
    let mut reports = Vec::new();
    for &schedule in &schedules {
        reports.push(train_schedule(&gpu, o, &scenes, schedule, &progress)?);
    }
    let cfg = o.config(&scenes, *schedules.last().expect("at least one schedule"));
    let (baseline, test_set) = baseline_report(&cfg)?;
    reports.push(baseline);
    let out = o.runs.join(format!("{}-report", o.base_name(&scenes)));
    let (table, figures) = write_report(&out, &reports, &cfg)?;
    println!(
        "\nResults on the test pairs ({} test pairs, images {}×{}), adapter {}:\n\n{table}",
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

/// Trains one schedule and returns its report.
fn train_schedule(
    gpu: &Gpu,
    o: &TrainOptions,
    scenes: &[PathBuf],
    schedule: Schedule,
    progress: &Progress,
) -> Result<ModelReport> {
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
    Ok(ModelReport {
        label: schedule_label(schedule).into(),
        results: outcome.results,
        summaries: outcome.summaries,
        history: outcome.history,
    })
}

/// The mean-pose baseline on the run's test pairs (the same sample the models saw).
fn baseline_report(cfg: &TrainConfig) -> Result<(ModelReport, PairSet)> {
    let scene_data = crate::data::dataset::open_scenes(&cfg.scenes)?;
    let train_set = PairSet::load(&scene_data, Split::Train, cfg.height, cfg.max_train_pairs, cfg.seed)?;
    let test_set = PairSet::load(&scene_data, Split::Test, cfg.height, cfg.max_test_pairs, cfg.test_seed())?;
    let mean = eval::mean_pose(&train_set.samples.iter().map(|s| s.rel).collect::<Vec<_>>());
    let q = crate::pose::wxyz(mean.rotation);
    let baseline: Vec<PairResult> = test_set
        .samples
        .iter()
        .map(|s| {
            PairResult::new(&test_set.scene_names[s.scene], &s.name1, &s.name2, &s.rel, mean.translation.to_array(), q)
        })
        .collect();
    let report = ModelReport {
        label: "mean-pose baseline".into(),
        summaries: eval::summarize(&baseline),
        results: baseline,
        history: Vec::new(),
    };
    Ok((report, test_set))
}

/// The report folder: table (Markdown, CSV), predictions, figures. Returns the table and
/// the figures written.
fn write_report(out: &Path, reports: &[ModelReport], cfg: &TrainConfig) -> Result<(String, Vec<PathBuf>)> {
    std::fs::create_dir_all(out).map_err(crate::fs::io_err(out))?;
    let rows: Vec<(String, Vec<Summary>)> = reports.iter().map(|r| (r.label.clone(), r.summaries.clone())).collect();
    let table = eval::table_markdown(&rows, &cfg.units);
    crate::fs::write_atomically(&out.join("results.md"), table.as_bytes())?;
    crate::fs::write_atomically(&out.join("results.csv"), eval::table_csv(&rows).as_bytes())?;
    for r in reports {
        eval::write_predictions_csv(&out.join(format!("predictions_{}.csv", r.label.replace(' ', "_"))), &r.results)?;
    }
    let mut figures = crate::plots::experiment_figures(out, reports, &cfg.units)?;
    if let Some(first) = reports.first().and_then(|r| r.results.first()) {
        let path = out.join("epipolar_lines.png");
        epipolar_for(first, &cfg.scenes, &path)?;
        figures.push(path);
    }
    Ok((table, figures))
}

/// The epipolar figure of one evaluated pair (images at their stored resolution).
fn epipolar_for(r: &PairResult, scenes: &[PathBuf], path: &std::path::Path) -> Result<()> {
    let root = scenes
        .iter()
        .find(|s| s.file_name().map(|n| n.to_string_lossy() == r.scene).unwrap_or(false))
        .or(scenes.first())
        .ok_or_else(|| Error::InvalidArgument("no scene".into()))?;
    let truth = crate::pose::RelPose {
        translation: glam::DVec3::from(r.t_true),
        rotation: crate::pose::quat_wxyz(r.q_true[0], r.q_true[1], r.q_true[2], r.q_true[3]),
    };
    let predicted = crate::pose::RelPose {
        translation: glam::DVec3::from(r.t_pred),
        rotation: crate::pose::quat_wxyz(r.q_pred[0], r.q_pred[1], r.q_pred[2], r.q_pred[3]),
    };
    crate::epipolar::figure(path, &root.join(&r.name1), &root.join(&r.name2), &truth, &predicted, 10)?;
    Ok(())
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
    /// Output folder for the table, the per-pair CSV and the figures.
    #[arg(long, default_value = "runs/eval")]
    pub out: PathBuf,
    /// Evaluate against unit-length translations (a stage-1 model) instead of metric ones.
    #[arg(long)]
    pub unit_translation: bool,
    #[arg(long)]
    pub adapter: Option<String>,
}

/// Evaluates a checkpoint; prints and writes the table; returns the summaries.
pub fn evaluate_checkpoint(args: &EvalArgs) -> Result<Vec<Summary>> {
    let gpu = Gpu::with_options(&GpuOptions { adapter_name: args.adapter.clone(), ..Default::default() })?;
    let (model, info) = crate::inference::load_model(&gpu, &args.weights)?;
    let height = args.height.or(info.input_height).unwrap_or(crate::inference::DEFAULT_HEIGHT);
    let scenes = crate::data::dataset::open_scenes(&args.data)?;
    let set =
        crate::data::dataset::PairSet::load(&scenes, crate::data::dataset::Split::Test, height, args.test_pairs, 1)?;
    let labels = if args.unit_translation {
        crate::pose::LabelSet::UnitTranslation
    } else {
        crate::pose::LabelSet::MetricTranslation
    };
    let (results, loss) = train::evaluate(&gpu, &model, &set, labels, 8)?;
    let sums = eval::summarize(&results);
    std::fs::create_dir_all(&args.out).map_err(|source| Error::Io { path: args.out.clone(), source })?;
    let scene_units = info.translation_units.clone().unwrap_or_else(|| crate::pose::DEFAULT_UNITS.into());
    let units = labels.units(&scene_units).to_string();
    let rows =
        vec![(args.weights.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), sums.clone())];
    let table = eval::table_markdown(&rows, &units);
    crate::fs::write_atomically(&args.out.join("results.md"), table.as_bytes())?;
    crate::fs::write_atomically(&args.out.join("results.csv"), eval::table_csv(&rows).as_bytes())?;
    eval::write_predictions_csv(&args.out.join("predictions.csv"), &results)?;
    let report =
        ModelReport { label: "model".into(), results: results.clone(), summaries: sums.clone(), history: Vec::new() };
    crate::plots::experiment_figures(&args.out, &[report], &units)?;
    if let Some(first) = results.first() {
        epipolar_for(first, &args.data, &args.out.join("epipolar_lines.png"))?;
    }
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
    #[arg(long)]
    pub adapter: Option<String>,
}

pub fn epipolar_figure(args: &EpipolarArgs) -> Result<()> {
    let gpu = Gpu::with_options(&GpuOptions { adapter_name: args.adapter.clone(), ..Default::default() })?;
    let (model, info) = crate::inference::load_model(&gpu, &args.weights)?;
    let height = info.input_height.unwrap_or(crate::inference::DEFAULT_HEIGHT);
    let scenes = crate::data::dataset::open_scenes(std::slice::from_ref(&args.data))?;
    let set = crate::data::dataset::PairSet::load(&scenes, crate::data::dataset::Split::Test, height, None, 1)?;
    let s = set.samples.get(args.pair).ok_or_else(|| {
        Error::InvalidArgument(format!("--pair {} but the scene has {} test pairs", args.pair, set.samples.len()))
    })?;
    let pred =
        crate::inference::predict_files(&gpu, &model, &args.data.join(&s.name1), &args.data.join(&s.name2), height)?;
    let predicted = crate::pose::RelPose {
        translation: glam::DVec3::from(pred.translation),
        rotation: crate::pose::quat_wxyz(pred.rotation[0], pred.rotation[1], pred.rotation[2], pred.rotation[3]),
    };
    crate::epipolar::figure(
        &args.out,
        &args.data.join(&s.name1),
        &args.data.join(&s.name2),
        &s.rel,
        &predicted,
        args.keypoints,
    )?;
    println!(
        "{} → {}: epipolar lines from the ground truth and the prediction written to {}",
        s.name1,
        s.name2,
        args.out.display()
    );
    Ok(())
}
