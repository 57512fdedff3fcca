//! Training (paper Sections 4.1–4.2): two-stage (stage 1 on the first label set, unit
//! translation; stage 2 fine-tunes on the second, metric translation) or the one-stage
//! ablation (the second set only, for E₁ + E₂ epochs), Adam with lr 1e-3, seeded shuffles,
//! batch-norm recalibration, a run directory with the configuration, per-epoch metrics,
//! atomic checkpoints after every epoch, and `resume` that continues with the same results.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::autograd::Grads;
use crate::data::dataset::{PairSet, Split};
use crate::error::{Error, Result};
use crate::eval::{self, PairResult, Summary};
use crate::gpu::Gpu;
use crate::nn::{Mode, Module, RelMobNet};
use crate::ops::loss;
use crate::optim::{Adam, AdamConfig, AdamState};
use crate::pose::LabelSet;
use crate::tensor::Tensor;
use crate::weights::{self, CheckpointInfo, LoadScope};

/// One-stage or two-stage training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Schedule {
    TwoStage,
    OneStage,
}

/// Everything a run needs; written to `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub name: String,
    pub scenes: Vec<PathBuf>,
    pub schedule: Schedule,
    pub height: usize,
    /// Pairs per optimizer step.
    pub batch: usize,
    /// Pairs per forward/backward pass (gradient accumulation when below `batch`).
    pub micro_batch: usize,
    pub stage1_epochs: usize,
    pub stage2_epochs: usize,
    pub lr: f64,
    pub seed: u64,
    /// torchvision MobileNetV3-Large backbone weights, or a full RelMobNet checkpoint.
    pub weights: Option<PathBuf>,
    pub max_train_pairs: Option<usize>,
    pub max_test_pairs: Option<usize>,
    /// Recompute the batch-norm running statistics over the training set (cumulative
    /// average) before each stage's final evaluation and save.
    pub recalibrate_bn: bool,
    /// Units of the metric translation labels (from the scenes).
    pub units: String,
}

/// One stage of a schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stage {
    /// "1", "2" (two-stage) or "one" (one-stage).
    pub id: &'static str,
    pub labels: LabelSetName,
    pub epochs: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LabelSetName {
    Unit,
    Metric,
}

impl LabelSetName {
    pub fn set(self) -> LabelSet {
        match self {
            LabelSetName::Unit => LabelSet::UnitTranslation,
            LabelSetName::Metric => LabelSet::MetricTranslation,
        }
    }
}

impl TrainConfig {
    pub fn stages(&self) -> Vec<Stage> {
        match self.schedule {
            Schedule::TwoStage => vec![
                Stage { id: "1", labels: LabelSetName::Unit, epochs: self.stage1_epochs },
                Stage { id: "2", labels: LabelSetName::Metric, epochs: self.stage2_epochs },
            ],
            Schedule::OneStage => {
                vec![Stage { id: "one", labels: LabelSetName::Metric, epochs: self.stage1_epochs + self.stage2_epochs }]
            }
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidArgument(m));
        if self.scenes.is_empty() {
            return bad("at least one --data scene folder is needed".into());
        }
        if self.height < crate::data::images::MIN_SIDE {
            return bad(format!(
                "--height {} is below the model's minimum of {}",
                self.height,
                crate::data::images::MIN_SIDE
            ));
        }
        if self.batch == 0 || self.micro_batch == 0 || self.micro_batch > self.batch {
            return bad(format!(
                "--batch must be ≥ 1 and --micro-batch between 1 and the batch (got {} and {})",
                self.batch, self.micro_batch
            ));
        }
        if self.stage1_epochs + self.stage2_epochs == 0
            || (self.schedule == Schedule::TwoStage && (self.stage1_epochs == 0 || self.stage2_epochs == 0))
        {
            return bad(format!("epochs must be positive (got {} + {})", self.stage1_epochs, self.stage2_epochs));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad(format!("--lr must be positive (got {})", self.lr));
        }
        if self.max_train_pairs == Some(0) || self.max_test_pairs == Some(0) {
            return bad("pair limits must be at least 1".into());
        }
        Ok(())
    }
}

/// One row of `metrics.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub stage: String,
    pub epoch: usize,
    pub train_loss: f64,
    pub test_loss: f64,
    pub median_t: f64,
    pub median_r: f64,
    pub seconds: f64,
}

/// Where a run stands; written to `checkpoints/last.json` with the last checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    pub stage_index: usize,
    /// Epochs completed in that stage.
    pub epochs_done: usize,
    pub adam_step: u64,
    pub history: Vec<EpochRecord>,
    /// Stages whose final (recalibrated) checkpoint and evaluation are written.
    pub stages_finished: usize,
    /// Σ|θ| over all parameters when each stage started (stage 2 must start from stage 1).
    #[serde(default)]
    pub stage_start_fingerprints: Vec<f64>,
}

/// Σ|θ| over the model's parameters: a cheap fingerprint of its weights.
pub fn fingerprint(model: &mut RelMobNet) -> Result<f64> {
    let mut total = 0.0;
    for (_, p) in model.parameters() {
        total += p.to_vec()?.iter().map(|v| v.abs() as f64).sum::<f64>();
    }
    Ok(total)
}

/// Progress output: a bar on a terminal, periodic plain lines otherwise.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    last_line: Instant,
    quiet: bool,
}

impl Progress {
    pub fn new(quiet: bool) -> Progress {
        Progress { bar: None, last_line: Instant::now(), quiet }
    }

    fn start_epoch(&mut self, label: &str, steps: u64) {
        if self.quiet {
            return;
        }
        if std::io::stderr().is_terminal() {
            let bar = indicatif::ProgressBar::new(steps);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ETA {eta}")
                    .unwrap()
                    .progress_chars("=> "),
            );
            bar.set_prefix(label.to_string());
            self.bar = Some(bar);
        } else {
            eprintln!("{label}: {steps} steps");
        }
        self.last_line = Instant::now();
    }

    fn step(&mut self, done: u64, total: u64, loss: f64, pairs_per_s: f64) {
        if self.quiet {
            return;
        }
        match &self.bar {
            Some(bar) => {
                bar.set_position(done);
                bar.set_message(format!("loss {loss:.4}  {pairs_per_s:.2} pairs/s"));
            }
            None if self.last_line.elapsed().as_secs_f64() > 20.0 || done == total => {
                eprintln!("  step {done}/{total}  loss {loss:.4}  {pairs_per_s:.2} pairs/s");
                self.last_line = Instant::now();
            }
            None => {}
        }
    }

    fn finish_epoch(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }

    pub fn line(&self, s: &str) {
        if !self.quiet {
            eprintln!("{s}");
        }
    }
}

/// The result of a finished run.
#[derive(Debug)]
pub struct TrainOutcome {
    pub run_dir: PathBuf,
    pub final_checkpoint: PathBuf,
    pub results: Vec<PairResult>,
    pub summaries: Vec<Summary>,
    pub history: Vec<EpochRecord>,
    pub seconds: f64,
}

/// Paths inside a run directory.
pub struct RunDir {
    pub root: PathBuf,
}

impl RunDir {
    pub fn config(&self) -> PathBuf {
        self.root.join("config.json")
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }
    pub fn last(&self) -> PathBuf {
        self.checkpoints().join("last.safetensors")
    }
    pub fn last_optimizer(&self) -> PathBuf {
        self.checkpoints().join("last.optimizer.safetensors")
    }
    pub fn last_state(&self) -> PathBuf {
        self.checkpoints().join("last.json")
    }
    pub fn stage_checkpoint(&self, id: &str) -> PathBuf {
        self.checkpoints().join(format!("stage{id}.safetensors"))
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { path: path.to_path_buf(), source }
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text =
        serde_json::to_string_pretty(value).map_err(|e| Error::InvalidArgument(format!("{}: {e}", path.display())))?;
    weights::write_atomically(path, text.as_bytes())
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| Error::Format { path: path.to_path_buf(), message: format!("{e}") })
}

/// Saves the optimizer state (exp_avg, exp_avg_sq per parameter, and the step count).
fn save_optimizer(path: &Path, adam: &Adam, params: &[(String, Tensor)]) -> Result<()> {
    let mut tensors = Vec::new();
    for (name, p) in params {
        if let Some(s) = adam.state(p) {
            for (suffix, t) in [("exp_avg", &s.exp_avg), ("exp_avg_sq", &s.exp_avg_sq)] {
                let v = t.to_vec()?;
                tensors.push((
                    format!("{name}.{suffix}"),
                    safetensors::Dtype::F32,
                    t.dims().to_vec(),
                    bytemuck::cast_slice(&v).to_vec(),
                ));
            }
        }
    }
    let mut meta = std::collections::HashMap::new();
    meta.insert("step".to_string(), adam.step.to_string());
    weights::write_atomically(path, &weights::serialize(&tensors, meta)?)
}

fn load_optimizer(gpu: &Gpu, path: &Path, adam: &mut Adam, params: &[(String, Tensor)]) -> Result<()> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| Error::Format { path: path.to_path_buf(), message: format!("{e}") })?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| Error::Format { path: path.to_path_buf(), message: format!("{e}") })?;
    adam.step = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("step"))
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| Error::Format { path: path.to_path_buf(), message: "no step count".into() })?;
    for (name, p) in params {
        let get = |suffix: &str| -> Result<Option<Tensor>> {
            match st.tensor(&format!("{name}.{suffix}")) {
                Ok(v) if v.shape() == p.dims() => Ok(Some(Tensor::from_slice(
                    gpu,
                    &bytemuck::pod_collect_to_vec::<u8, f32>(v.data()),
                    p.shape().clone(),
                )?)),
                Ok(v) => Err(Error::Format {
                    path: path.to_path_buf(),
                    message: format!("{name}.{suffix} has shape {:?}, expected {:?}", v.shape(), p.dims()),
                }),
                Err(_) => Ok(None),
            }
        };
        if let (Some(m), Some(v)) = (get("exp_avg")?, get("exp_avg_sq")?) {
            adam.set_state(p, AdamState { exp_avg: m, exp_avg_sq: v });
        }
    }
    Ok(())
}

/// Runs the model over a pair set in evaluation mode: per-pair results and the mean loss
/// against `labels`.
pub fn evaluate(
    gpu: &Gpu,
    model: &RelMobNet,
    set: &PairSet,
    labels: LabelSet,
    batch: usize,
) -> Result<(Vec<PairResult>, f64)> {
    let _g = crate::autograd::no_grad();
    let mut results = Vec::with_capacity(set.samples.len());
    let mut total_loss = 0.0;
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    for chunk in idx.chunks(batch.max(1)) {
        let b = set.batch(chunk, labels);
        let x = Tensor::from_slice(gpu, &b.images, b.dims)?;
        let out = model.forward_stacked(&x, Mode::Eval)?;
        // One readback per batch: both heads side by side; the loss is summed on the CPU.
        let both = crate::ops::layout::concat(&[&out.translation, &out.rotation])?.to_vec()?;
        let t: Vec<f32> = both.chunks(7).flat_map(|r| r[..3].to_vec()).collect();
        let q: Vec<f32> = both.chunks(7).flat_map(|r| r[3..].to_vec()).collect();
        total_loss += crate::ops::loss::reference::pose_loss(
            &t.iter().map(|&v| v as f64).collect::<Vec<_>>(),
            &q.iter().map(|&v| v as f64).collect::<Vec<_>>(),
            &b.t.iter().map(|&v| v as f64).collect::<Vec<_>>(),
            &b.q.iter().map(|&v| v as f64).collect::<Vec<_>>(),
            chunk.len(),
        );
        for (k, &i) in chunk.iter().enumerate() {
            let s = &set.samples[i];
            let tp = [t[3 * k] as f64, t[3 * k + 1] as f64, t[3 * k + 2] as f64];
            let qp = [q[4 * k] as f64, q[4 * k + 1] as f64, q[4 * k + 2] as f64, q[4 * k + 3] as f64];
            // Errors are against the label set's translation (unit vectors in stage 1).
            let mut truth = s.rel;
            if labels == LabelSet::UnitTranslation {
                let n = truth.translation.length();
                if n > 1e-12 {
                    truth.translation /= n;
                }
            }
            results.push(PairResult::new(&set.scene_names[s.scene], &s.name1, &s.name2, &truth, tp, qp));
        }
    }
    Ok((results, total_loss / set.samples.len().max(1) as f64))
}

/// Recomputes every batch-norm running statistic over the training set as a cumulative
/// average (PyTorch's momentum = None), then restores the layers' momentum.
pub fn recalibrate_batch_norm(gpu: &Gpu, model: &mut RelMobNet, train: &PairSet, batch: usize) -> Result<()> {
    let mut saved = Vec::new();
    for bn in model.features.batch_norms_mut() {
        let c = bn.running_mean.numel();
        bn.running_mean = Tensor::from_slice(gpu, &vec![0.0; c], [c])?;
        bn.running_var = Tensor::from_slice(gpu, &vec![1.0; c], [c])?;
        bn.num_batches_tracked.store(0, std::sync::atomic::Ordering::Relaxed);
        saved.push(bn.momentum.take());
    }
    {
        let _g = crate::autograd::no_grad();
        let idx: Vec<usize> = (0..train.samples.len()).collect();
        for chunk in idx.chunks(batch.max(1)) {
            let b = train.batch(chunk, LabelSet::MetricTranslation);
            let x = Tensor::from_slice(gpu, &b.images, b.dims)?;
            model.features.forward(&x, Mode::Train)?;
            gpu.submit()?;
        }
    }
    for (bn, m) in model.features.batch_norms_mut().into_iter().zip(saved) {
        bn.momentum = m;
    }
    Ok(())
}

fn shuffled(n: usize, seed: u64, stage: usize, epoch: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n).collect();
    crate::rng::Rng::new(seed ^ ((stage as u64 + 1) << 40) ^ ((epoch as u64 + 1) << 20)).shuffle(&mut v);
    v
}

fn checkpoint_info(cfg: &TrainConfig, stage: &Stage) -> CheckpointInfo {
    CheckpointInfo {
        input_height: Some(cfg.height),
        stage: Some(stage.id.to_string()),
        label_set: Some(stage.labels.set().name().to_string()),
        translation_units: Some(if stage.labels == LabelSetName::Unit {
            "unit".to_string()
        } else {
            cfg.units.clone()
        }),
        scenes: Some(
            cfg.scenes
                .iter()
                .map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
                .collect::<Vec<_>>()
                .join(","),
        ),
        engine_version: None,
    }
}

fn write_metrics(path: &Path, history: &[EpochRecord]) -> Result<()> {
    let mut s = String::from("stage,epoch,train_loss,test_loss,median_t,median_r_deg,seconds\n");
    for r in history {
        s.push_str(&format!(
            "{},{},{:.6},{:.6},{:.6},{:.6},{:.2}\n",
            r.stage, r.epoch, r.train_loss, r.test_loss, r.median_t, r.median_r, r.seconds
        ));
    }
    weights::write_atomically(path, s.as_bytes())
}

/// Trains (or resumes) a run in `run_dir`.
pub fn train(
    gpu: &Gpu,
    cfg: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    progress: &mut Progress,
) -> Result<TrainOutcome> {
    train_until(gpu, cfg, run_dir, resume, progress, None)
}

/// [`train`], stopping with [`Error::Interrupted`] after `stop_after_steps` optimizer steps
/// of this call (as a kill would, with nothing written for the unfinished epoch): tests use
/// it to prove that resuming gives the results of an uninterrupted run.
pub fn train_until(
    gpu: &Gpu,
    cfg: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    progress: &mut Progress,
    stop_after_steps: Option<usize>,
) -> Result<TrainOutcome> {
    let mut steps_taken = 0usize;
    cfg.validate()?;
    let start = Instant::now();
    let dir = RunDir { root: run_dir.to_path_buf() };
    if resume {
        let saved: TrainConfig = read_json(&dir.config())?;
        if &saved != cfg {
            return Err(Error::InvalidArgument(format!(
                "{} was started with another configuration; resume it with the same options",
                dir.config().display()
            )));
        }
    } else {
        if run_dir.exists() && std::fs::read_dir(run_dir).map(|mut d| d.next().is_some()).unwrap_or(true) {
            return Err(Error::InvalidArgument(format!(
                "{} exists and is not empty; choose another --name or pass --resume",
                run_dir.display()
            )));
        }
    }

    let scenes = crate::data::dataset::open_scenes(&cfg.scenes)?;
    for s in &scenes {
        for w in s.warnings() {
            progress.line(&format!("warning: {w}"));
        }
    }
    let train_set = PairSet::load(&scenes, Split::Train, cfg.height, cfg.max_train_pairs, cfg.seed)?;
    let test_set = PairSet::load(&scenes, Split::Test, cfg.height, cfg.max_test_pairs, cfg.seed ^ 1)?;
    let (w, h) = train_set.image_size();
    progress.line(&format!(
        "data: {} training pairs ({} frames), {} test pairs ({} frames) from {}; images {w}×{h}; pairs from {:?}",
        train_set.samples.len(),
        train_set.frames,
        test_set.samples.len(),
        test_set.frames,
        train_set.scene_names.join(", "),
        train_set.sources
    ));

    let mut model = RelMobNet::new(gpu, cfg.seed)?;
    // A resumed run with no finished epoch yet starts like a fresh one.
    let fresh = !(resume && dir.last_state().is_file());
    // Whether the heads came from a checkpoint (a full model), not from initialisation.
    let mut head_loaded = !fresh;
    let param_floats: usize = model.parameters().iter().map(|(_, t)| t.numel()).sum();
    crate::memory::check_training_fits(crate::memory::memory_budget(gpu)?, h, w, cfg.micro_batch, param_floats)?;
    if !resume {
        // Only now, with the data read and the run known to fit, does the run directory appear.
        std::fs::create_dir_all(dir.checkpoints()).map_err(io_err(&dir.checkpoints()))?;
        write_json(&dir.config(), cfg)?;
    }
    match &cfg.weights {
        Some(path) if fresh => {
            let full = weights::load(gpu, &mut model, path, LoadScope::Full);
            let report = match full {
                Ok(r) => {
                    head_loaded = true;
                    r
                }
                Err(_) => weights::load(gpu, &mut model, path, LoadScope::Backbone)?,
            };
            let ignored = if report.ignored.is_empty() {
                String::new()
            } else {
                format!(", ignored {} keys ({}…)", report.ignored.len(), report.ignored[0])
            };
            progress.line(&format!("weights: {} tensors from {}{ignored}", report.loaded, path.display()));
        }
        None if fresh => {
            progress.line(&format!("weights: torchvision's initialisation from seed {} (no --weights given)", cfg.seed))
        }
        _ => {}
    }
    let mut adam = Adam::new(AdamConfig { lr: cfg.lr, ..AdamConfig::default() })?;
    let mut state = RunState {
        stage_index: 0,
        epochs_done: 0,
        adam_step: 0,
        history: Vec::new(),
        stages_finished: 0,
        stage_start_fingerprints: Vec::new(),
    };
    if !fresh {
        state = read_json(&dir.last_state())?;
        weights::load(gpu, &mut model, &dir.last(), LoadScope::Full)?;
        let params = model.parameters();
        load_optimizer(gpu, &dir.last_optimizer(), &mut adam, &params)?;
        progress.line(&format!(
            "resuming {} at stage {} after {} epochs",
            run_dir.display(),
            state.stage_index + 1,
            state.epochs_done
        ));
    }
    if cfg.micro_batch < cfg.batch {
        progress.line(&format!("batch {} split into micro-batches of {} with gradient accumulation (batch-norm statistics per micro-batch)", cfg.batch, cfg.micro_batch));
    }

    let stages = cfg.stages();
    let mut final_results = Vec::new();
    let mut final_checkpoint = dir.last();
    for (si, stage) in stages.iter().enumerate() {
        if si < state.stages_finished {
            final_checkpoint = dir.stage_checkpoint(stage.id);
            continue;
        }
        let labels = stage.labels.set();
        let first_epoch = if si == state.stage_index { state.epochs_done } else { 0 };
        if first_epoch == 0 {
            // Each stage fine-tunes the previous stage's model with a fresh optimizer.
            adam = Adam::new(AdamConfig { lr: cfg.lr, ..AdamConfig::default() })?;
            state.stage_start_fingerprints.truncate(si);
            state.stage_start_fingerprints.push(fingerprint(&mut model)?);
            let (t_mean, q_mean, t_len) = train_set.label_means(labels);
            if si == 0 && !head_loaded {
                model.start_heads_at(t_mean, q_mean)?;
                progress.line(&format!(
                    "stage {}: heads start at the training labels' mean pose (t {t_mean:.3?}, q {q_mean:.3?})",
                    stage.id
                ));
            } else if si > 0 {
                let (_, _, prev_len) = train_set.label_means(stages[si - 1].labels.set());
                let scale = if prev_len > 1e-12 && t_len > 1e-12 { t_len / prev_len } else { 1.0 };
                if (scale - 1.0).abs() > 1e-6 {
                    model.rescale_translation(scale as f32)?;
                    progress.line(&format!(
                        "stage {}: translation head rescaled by {scale:.3} (mean label length {t_len:.3} vs {prev_len:.3})",
                        stage.id
                    ));
                }
            }
        }
        for epoch in first_epoch..stage.epochs {
            let epoch_start = Instant::now();
            let params = model.parameters();
            let param_refs: Vec<&Tensor> = params.iter().map(|(_, t)| t).collect();
            let order = shuffled(train_set.samples.len(), cfg.seed, si, epoch);
            let steps = order.len().div_ceil(cfg.batch);
            progress.start_epoch(&format!("stage {} epoch {}/{}", stage.id, epoch + 1, stage.epochs), steps as u64);
            let mut loss_sum = 0.0;
            for (k, chunk) in order.chunks(cfg.batch).enumerate() {
                let mut grads = Grads::new();
                let mut step_loss = 0.0;
                let mut losses = Vec::new();
                for micro in chunk.chunks(cfg.micro_batch) {
                    let b = train_set.batch(micro, labels);
                    let x = Tensor::from_slice(gpu, &b.images, b.dims)?;
                    let tt = Tensor::from_slice(gpu, &b.t, [micro.len(), 3])?;
                    let tq = Tensor::from_slice(gpu, &b.q, [micro.len(), 4])?;
                    let out = model.forward_stacked(&x, Mode::Train)?;
                    let l = loss::pose_loss(&out.translation, &out.rotation, &tt, &tq)?;
                    l.backward_into(&mut grads)?;
                    losses.push(l);
                }
                adam.step(&param_refs, &grads)?;
                gpu.submit()?;
                steps_taken += 1;
                if stop_after_steps == Some(steps_taken) {
                    return Err(Error::Interrupted(format!(
                        "stopped after {steps_taken} steps, at stage {} epoch {} step {}",
                        stage.id,
                        epoch + 1,
                        k + 1
                    )));
                }
                // The losses and the gradient flags are read back together: one wait per step.
                let flags = adam.nonfinite_flags().map(|f| f.read_async()).transpose()?;
                let pending = losses.iter().map(|l| l.read_async()).collect::<Result<Vec<_>>>()?;
                for read in pending {
                    let bytes = read.wait()?;
                    step_loss += f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as f64;
                }
                let bad_grads = match flags {
                    Some(pending) => Adam::nonfinite_indices(&pending.wait()?),
                    None => Vec::new(),
                };
                if !step_loss.is_finite() {
                    return Err(Error::NonFinite(format!(
                        "non-finite loss {step_loss} at stage {} epoch {} step {}; the last good checkpoint is {}",
                        stage.id,
                        epoch + 1,
                        k + 1,
                        dir.last().display()
                    )));
                }
                if let Some(&first) = bad_grads.first() {
                    return Err(Error::NonFinite(format!(
                        "non-finite gradient of {} ({} tensors in all) at stage {} epoch {} step {} (loss {step_loss}); \
                         the weights of this step are not saved, the last good checkpoint is {}",
                        params[first].0,
                        bad_grads.len(),
                        stage.id,
                        epoch + 1,
                        k + 1,
                        dir.last().display()
                    )));
                }
                loss_sum += step_loss;
                let done = (k + 1) * cfg.batch.min(order.len());
                progress.step(
                    (k + 1) as u64,
                    steps as u64,
                    step_loss / chunk.len() as f64,
                    done as f64 / epoch_start.elapsed().as_secs_f64(),
                );
            }
            progress.finish_epoch();
            let (results, test_loss) = evaluate(gpu, &model, &test_set, labels, cfg.micro_batch)?;
            let sums = eval::summarize(&results);
            let all = sums.last().unwrap();
            let record = EpochRecord {
                stage: stage.id.to_string(),
                epoch: epoch + 1,
                train_loss: loss_sum / train_set.samples.len() as f64,
                test_loss,
                median_t: all.median_t,
                median_r: all.median_r,
                seconds: epoch_start.elapsed().as_secs_f64(),
            };
            progress.line(&format!(
                "stage {} epoch {}: train loss {:.4}, test loss {:.4}, median {:.3} {} / {:.2}° ({:.0} s)",
                stage.id,
                epoch + 1,
                record.train_loss,
                record.test_loss,
                record.median_t,
                if labels == LabelSet::UnitTranslation { "unit" } else { cfg.units.as_str() },
                record.median_r,
                record.seconds
            ));
            state.history.push(record);
            state.stage_index = si;
            state.epochs_done = epoch + 1;
            state.adam_step = adam.step;
            // Model and optimizer first, then the state that points at them: a kill between
            // the writes leaves a state that resumes from the previous epoch's files.
            weights::save(&mut model, &dir.last(), &checkpoint_info(cfg, stage))?;
            save_optimizer(&dir.last_optimizer(), &adam, &model.parameters())?;
            write_json(&dir.last_state(), &state)?;
            write_metrics(&dir.root.join("metrics.csv"), &state.history)?;
        }
        if cfg.recalibrate_bn {
            let t = Instant::now();
            recalibrate_batch_norm(gpu, &mut model, &train_set, cfg.micro_batch)?;
            progress.line(&format!(
                "stage {}: batch-norm statistics recalibrated over {} training pairs ({:.0} s)",
                stage.id,
                train_set.samples.len(),
                t.elapsed().as_secs_f64()
            ));
        }
        let (results, test_loss) = evaluate(gpu, &model, &test_set, labels, cfg.micro_batch)?;
        let sums = eval::summarize(&results);
        let all = sums.last().unwrap();
        progress.line(&format!(
            "stage {} final: test loss {:.4}, median {:.3} / {:.2}°",
            stage.id, test_loss, all.median_t, all.median_r
        ));
        final_checkpoint = dir.stage_checkpoint(stage.id);
        weights::save(&mut model, &final_checkpoint, &checkpoint_info(cfg, stage))?;
        eval::write_predictions_csv(&dir.root.join(format!("predictions_stage{}.csv", stage.id)), &results)?;
        final_results = results;
        // The next stage starts from this (recalibrated) model; record that in the state too.
        weights::save(&mut model, &dir.last(), &checkpoint_info(cfg, stage))?;
        save_optimizer(&dir.last_optimizer(), &adam, &model.parameters())?;
        state.stages_finished = si + 1;
        state.stage_index = si + 1;
        state.epochs_done = 0;
        write_json(&dir.last_state(), &state)?;
    }
    if final_results.is_empty() {
        // Resumed a finished run: evaluate its final checkpoint.
        weights::load(gpu, &mut model, &final_checkpoint, LoadScope::Full)?;
        final_results = evaluate(gpu, &model, &test_set, stages.last().unwrap().labels.set(), cfg.micro_batch)?.0;
    }
    let summaries = eval::summarize(&final_results);
    Ok(TrainOutcome {
        run_dir: run_dir.to_path_buf(),
        final_checkpoint,
        results: final_results,
        summaries,
        history: state.history,
        seconds: start.elapsed().as_secs_f64(),
    })
}
