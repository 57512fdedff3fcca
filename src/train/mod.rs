//! Training (paper Sections 4.1–4.2): two-stage (stage 1 on the first label set, unit
//! translation; stage 2 fine-tunes on the second, metric translation) or the one-stage
//! ablation (the second set only, for E₁ + E₂ epochs), Adam with lr 1e-3, seeded shuffles,
//! batch-norm recalibration, a run directory with the configuration, per-epoch metrics,
//! atomic checkpoints after every epoch, and `resume` that continues with the same results.
//!
//! The loop is here; the step is `step.rs`, the run directory `checkpoint.rs`, the stages
//! `schedule.rs`, evaluation `evaluate.rs`, the terminal `progress.rs`.

pub mod checkpoint;
pub mod config;
pub mod evaluate;
pub mod fail;
pub mod head_fit;
pub mod head_fitter;
pub mod prefix_cache;
mod prepare;
pub mod progress;
mod reuse;
pub mod schedule;
pub mod step;
pub mod wise;

use std::path::{Path, PathBuf};
use std::time::Instant;

pub use checkpoint::{RunDir, RunState};
pub use config::{test_sample_seed, Departures, HeadFitPlan, Schedule, StageSwitch, TrainConfig};
pub use evaluate::{evaluate, recalibrate_batch_norm, recalibration_sample};
pub use progress::Progress;
pub use schedule::{Stage, StageId};
pub use step::{StepOutcome, Trainer};

use crate::data::dataset::PairSet;
use crate::error::{Error, Result};
use crate::eval::{self, EpochRecord, PairResult, StepRecord, Summary};
use crate::gpu::Gpu;
use crate::nn::RelMobNet;
use crate::weights::{self, LoadScope};
use checkpoint::{checkpoint_info, save_checkpoint, write_metrics, write_step_losses, FirstFit};
use head_fit::FitHeads;

/// The result of a finished run.
#[derive(Debug)]
pub struct TrainOutcome {
    pub run_dir: PathBuf,
    pub final_checkpoint: PathBuf,
    pub results: Vec<PairResult>,
    pub summaries: Vec<Summary>,
    pub history: Vec<EpochRecord>,
    /// Every step's loss terms.
    pub steps: Vec<StepRecord>,
    /// The heads fitted before any fine-tuning, on the test pairs (runs that fit heads first).
    pub first_fit: Option<FirstFit>,
    pub seconds: f64,
}

/// What a run tells an observer (see [`train_observed`]).
pub enum TrainEvent<'a> {
    /// A stage starts from this model (before its heads are set or rescaled).
    StageStarting { stage: StageId, model: &'a mut RelMobNet },
    /// A step was recorded and submitted (its loss not yet read); `steps` counts this call's.
    StepSubmitted { steps: usize },
}

/// Receives [`TrainEvent`]s; an error it returns stops the run there, as a kill would
/// (nothing is written for the unfinished epoch).
pub type Observer<'o> = dyn FnMut(TrainEvent<'_>) -> Result<()> + 'o;

/// Trains (or resumes) a run in `run_dir`.
pub fn train(
    gpu: &Gpu,
    cfg: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    progress: &mut Progress,
) -> Result<TrainOutcome> {
    train_observed(gpu, cfg, run_dir, resume, progress, &mut |_| Ok(()))
}

/// [`train`] with an observer of its stages and steps (tests interrupt runs through it).
pub fn train_observed(
    gpu: &Gpu,
    cfg: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    progress: &mut Progress,
    observer: &mut Observer<'_>,
) -> Result<TrainOutcome> {
    let start = Instant::now();
    let mut run = prepare::prepare(gpu, cfg, run_dir, resume, progress)?;
    let stages = cfg.stages();
    let mut final_results = Vec::new();
    let mut steps = 0usize;
    for (si, stage) in stages.iter().enumerate() {
        if si < run.state.stages_finished {
            continue;
        }
        let first_epoch = if si == run.state.stage_index { run.state.epochs_done } else { 0 };
        if first_epoch == 0 {
            observer(TrainEvent::StageStarting { stage: stage.id, model: &mut run.trainer.model })?;
            run.start_stage(si, &stages, progress)?;
        }
        for epoch in first_epoch..stage.epochs {
            run.epoch(si, stage, epoch, progress, &mut || {
                steps += 1;
                observer(TrainEvent::StepSubmitted { steps })
            })?;
        }
        final_results = run.finish_stage(si, stage, progress)?;
    }
    let last = stages.last().expect("a schedule has stages");
    let final_checkpoint = run.dir.stage_checkpoint(last.id);
    if final_results.is_empty() {
        // Resumed a finished run: evaluate its final checkpoint.
        weights::load(gpu, &mut run.trainer.model, &final_checkpoint, LoadScope::Full)?;
        final_results = evaluate(gpu, &run.trainer.model, &run.test_set, last.labels)?.0;
    }
    let summaries = eval::summarize(&final_results);
    Ok(TrainOutcome {
        run_dir: run_dir.to_path_buf(),
        final_checkpoint,
        results: final_results,
        summaries,
        history: run.state.history,
        steps: run.state.steps,
        first_fit: run.state.first_fit,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// A run in progress: its data, model, optimizer and state.
pub(crate) struct Run<'g> {
    gpu: &'g Gpu,
    cfg: TrainConfig,
    dir: RunDir,
    train_set: PairSet,
    test_set: PairSet,
    /// The pairs the head fits see (None when the run fits no heads).
    fit_set: Option<PairSet>,
    /// The pairs the fit on the final features sees, where they are not `fit_set`'s.
    final_fit_set: Option<PairSet>,
    trainer: Trainer,
    state: RunState,
    /// Whether the heads came from a checkpoint (a full model), not from initialisation.
    head_loaded: bool,
    /// Whether the batch-norm statistics were recalibrated after the last step.
    stats_fresh: bool,
    /// The last epoch's test evaluation while no step has been taken since (the stage's
    /// final evaluation reuses it instead of running the same model over the same pairs).
    last_eval: Option<(Vec<PairResult>, f64)>,
}

impl Run<'_> {
    /// A stage's start: a fresh optimizer, then the heads: at the label means (first stage of
    /// a fresh model), or the translation head rescaled or refitted to the new labels (the
    /// switch); then, where the run fits heads before its stages, both fitted on frozen features.
    fn start_stage(&mut self, si: usize, stages: &[Stage], progress: &Progress) -> Result<()> {
        let stage = &stages[si];
        self.trainer.reset_optimizer()?;
        self.last_eval = None;
        let (t_mean, q_mean, t_len) = self.train_set.label_means(stage.labels);
        if si == 0 && !self.head_loaded {
            self.trainer.model.start_heads_at(t_mean, q_mean)?;
            progress.line(&format!(
                "stage {}: heads start at the training labels' mean pose (t {t_mean:.3?}, q {q_mean:.3?})",
                stage.id
            ));
        } else if si > 0 && self.cfg.departures.switch == StageSwitch::Refit {
            self.fit_heads(stage, FitHeads::Translation, false, progress)?;
        } else if si > 0 {
            let (_, _, prev_len) = self.train_set.label_means(stages[si - 1].labels);
            let scale = if prev_len > 1e-12 && t_len > 1e-12 { t_len / prev_len } else { 1.0 };
            if (scale - 1.0).abs() > 1e-6 {
                self.trainer.model.rescale_translation(scale as f32)?;
                progress.line(&format!(
                    "stage {}: translation head rescaled by {scale:.3} (mean label length {t_len:.3} vs {prev_len:.3})",
                    stage.id
                ));
            }
        }
        // A stage with no epochs leaves the backbone as it is: its heads are fitted once, at its end.
        if self.cfg.departures.head_fit.before(si) && stage.epochs > 0 {
            self.fit_heads(stage, FitHeads::Both, false, progress)?;
            if si == 0 {
                self.evaluate_first_fit(stage, progress)?;
            }
        }
        // From the first step on, on the statistics it holds now (the first fit's recalibration).
        if stage.epochs > 0 {
            self.trainer.model.features.fixed_prefix = self.cfg.departures.freeze_blocks;
        }
        Ok(())
    }

    /// The test figures of the heads fitted on the starting backbone, kept in the run's state.
    fn evaluate_first_fit(&mut self, stage: &Stage, progress: &Progress) -> Result<()> {
        let (results, _) = self.test_evaluation(stage)?;
        let summary = eval::summarize(&results).pop().expect("summaries end with the overall row");
        let metric = stage.labels == crate::pose::LabelSet::MetricTranslation;
        progress.line(&format!(
            "stage {}: before fine-tuning, the fitted heads give a test median of {:.3} {} / {:.2}°",
            stage.id,
            summary.median_t,
            stage.units(&self.cfg.units),
            summary.median_r
        ));
        self.state.first_fit = Some(FirstFit { summary, metric });
        Ok(())
    }

    /// Fits heads on the frozen features of the fit set (the final fit's where `last`), under
    /// the recalibrated statistics the evaluation uses.
    fn fit_heads(&mut self, stage: &Stage, which: FitHeads, last: bool, progress: &Progress) -> Result<()> {
        let t = Instant::now();
        self.recalibrate(stage, progress)?;
        let own = if last { self.final_fit_set.as_ref() } else { None };
        let set = own
            .or(self.fit_set.as_ref())
            .ok_or_else(|| Error::InvalidArgument("a head fit needs its pair set".into()))?;
        let model = &mut self.trainer.model;
        let (features, source) = head_fit::cached_image_features(self.gpu, model, set, self.cfg.height)?;
        let d = &self.cfg.departures;
        let cfg = &if last { d.final_fit_config() } else { d.head_fit_config };
        let loss = head_fit::fit_heads(self.gpu, model, set, (&features[..], stage.labels), which, cfg, self.cfg.seed)?;
        self.last_eval = None;
        let heads = if which == FitHeads::Both { "heads" } else { "translation head" };
        let reused = if source == head_fit::FeatureSource::Reused { ", features reused" } else { "" };
        progress.line(&format!(
            "stage {}: {heads} fitted on the frozen features of {} pairs ({} frames{reused}), {} steps: loss {loss:.4} a pair ({:.0} s)",
            stage.id,
            set.samples.len(),
            set.frames,
            cfg.steps,
            t.elapsed().as_secs_f64()
        ));
        Ok(())
    }

    /// One epoch: its steps, the test evaluation, the checkpoint and the metrics.
    fn epoch(
        &mut self,
        si: usize,
        stage: &Stage,
        epoch: usize,
        progress: &mut Progress,
        on_step: &mut dyn FnMut() -> Result<()>,
    ) -> Result<()> {
        let epoch_start = Instant::now();
        let order = schedule::epoch_order(self.train_set.samples.len(), self.cfg.seed, si, epoch);
        let steps = order.len().div_ceil(self.cfg.batch);
        progress.start_epoch(&format!("stage {} epoch {}/{}", stage.id, epoch + 1, stage.epochs), steps as u64);
        let mut loss_sum = 0.0;
        let mut step_records = Vec::with_capacity(steps);
        for (k, chunk) in order.chunks(self.cfg.batch).enumerate() {
            let micro: Vec<_> =
                chunk.chunks(self.cfg.micro_batch).map(|m| self.train_set.batch(m, stage.labels)).collect();
            self.trainer.lr_factor = self.cfg.departures.warmup_factor(epoch * steps + k);
            let pending = self.trainer.record_step(self.gpu, &micro)?;
            self.stats_fresh = false;
            self.last_eval = None;
            fail::point("step");
            on_step()?;
            let outcome = pending.wait()?;
            self.check_finite(&outcome, stage, epoch, k)?;
            loss_sum += outcome.loss_sum;
            step_records.push(StepRecord {
                stage: stage.id.to_string(),
                epoch: epoch + 1,
                step: k + 1,
                translation: outcome.translation_sum / chunk.len() as f64,
                rotation: outcome.rotation_sum / chunk.len() as f64,
            });
            let done = (k + 1) * self.cfg.batch.min(order.len());
            progress.step(
                (k + 1) as u64,
                steps as u64,
                outcome.loss_sum / chunk.len() as f64,
                done as f64 / epoch_start.elapsed().as_secs_f64(),
            );
        }
        progress.finish_epoch();
        // Per-epoch figures with recalibrated statistics, as the final table has: the running
        // averages of a few dozen steps (momentum 0.01) would misreport the model.
        self.recalibrate(stage, progress)?;
        let record = self.epoch_record(stage, epoch, loss_sum, epoch_start)?;
        progress.line(&format!(
            "stage {} epoch {}: train loss {:.4}, test loss {:.4}, median {:.3} {} / {:.2}° ({:.0} s)",
            stage.id,
            epoch + 1,
            record.train_loss,
            record.test_loss,
            record.median_t,
            stage.units(&self.cfg.units),
            record.median_r,
            record.seconds
        ));
        self.state.history.push(record);
        self.state.steps.extend(step_records);
        self.state.stage_index = si;
        self.state.epochs_done = epoch + 1;
        self.save_last(stage)?;
        write_step_losses(&self.dir.step_losses(), &self.state.steps)?;
        write_metrics(&self.dir.metrics(), &self.state.history)
    }

    /// The end-of-epoch evaluation on the test pairs.
    fn epoch_record(&mut self, stage: &Stage, epoch: usize, loss_sum: f64, start: Instant) -> Result<EpochRecord> {
        let (results, test_loss) = self.test_evaluation(stage)?;
        let sums = eval::summarize(&results);
        let all = sums.last().expect("summaries end with the overall row");
        Ok(EpochRecord {
            stage: stage.id.to_string(),
            epoch: epoch + 1,
            train_loss: loss_sum / self.train_set.samples.len() as f64,
            test_loss,
            median_t: all.median_t,
            median_r: all.median_r,
            seconds: start.elapsed().as_secs_f64(),
        })
    }

    /// The model on the test pairs, or the last epoch's figures when no step was taken since.
    fn test_evaluation(&mut self, stage: &Stage) -> Result<(Vec<PairResult>, f64)> {
        if let Some(done) = &self.last_eval {
            return Ok(done.clone());
        }
        // Through the kept feature passes: the one-stage run's first evaluation sees the
        // two-stage run's first backbone.
        let model = &mut self.trainer.model;
        let (features, _) = head_fit::cached_image_features(self.gpu, model, &self.test_set, self.cfg.height)?;
        let done = evaluate::evaluate_features(self.gpu, model, &self.test_set, &features, stage.labels)?;
        self.last_eval = Some(done.clone());
        Ok(done)
    }

    /// A non-finite loss or gradient stops the run, naming the step and the last good checkpoint.
    fn check_finite(&mut self, outcome: &StepOutcome, stage: &Stage, epoch: usize, k: usize) -> Result<()> {
        let at = format!("stage {} epoch {} step {}", stage.id, epoch + 1, k + 1);
        let last = match self.state.checkpoint {
            0 => "none yet".to_string(),
            n => self.dir.checkpoint(n).display().to_string(),
        };
        if !outcome.loss_sum.is_finite() {
            return Err(Error::NonFinite(format!(
                "non-finite loss {} at {at}; the last good checkpoint is {last}",
                outcome.loss_sum,
            )));
        }
        if let Some(&first) = outcome.nonfinite.first() {
            let params = self.trainer.parameters();
            return Err(Error::NonFinite(format!(
                "non-finite gradient of {} ({} tensors in all) at {at} (loss {}); \
                 the weights of this step are not saved, the last good checkpoint is {last}",
                params[first].0,
                outcome.nonfinite.len(),
                outcome.loss_sum,
            )));
        }
        Ok(())
    }

    /// The run's next training checkpoint: model, optimizer and state as one file.
    fn save_last(&mut self, stage: &Stage) -> Result<()> {
        let info = checkpoint_info(&self.cfg, stage);
        save_checkpoint(&self.dir, &info, &mut self.trainer.model, &self.trainer.adam, &mut self.state).map(|_| ())
    }

    /// Recomputes the batch-norm statistics over the training set (when the run does, and
    /// unless no step was taken since the last time). The result does not depend on the
    /// statistics before (a cumulative average from reset), so training is unchanged.
    fn recalibrate(&mut self, stage: &Stage, progress: &Progress) -> Result<()> {
        if !self.cfg.recalibrate_bn || self.stats_fresh {
            return Ok(());
        }
        let t = Instant::now();
        let (model, set) = (&mut self.trainer.model, &self.train_set);
        let (pairs, source) = evaluate::recalibrate_batch_norm_reusing(
            self.gpu,
            model,
            set,
            self.cfg.recalibrate_pairs,
            self.cfg.micro_batch,
            self.cfg.seed,
        )?;
        self.stats_fresh = true;
        let reused = if source == reuse::Source::Reused { ", statistics reused" } else { "" };
        progress.line(&format!(
            "stage {}: batch-norm statistics recalibrated over {pairs} training pairs ({:.0} s{reused})",
            stage.id,
            t.elapsed().as_secs_f64()
        ));
        Ok(())
    }

    /// A stage's end: recalibration, the final evaluation, the stage checkpoint and predictions.
    fn finish_stage(&mut self, si: usize, stage: &Stage, progress: &Progress) -> Result<Vec<PairResult>> {
        self.recalibrate(stage, progress)?;
        let last = si + 1 == self.cfg.stages().len();
        // WiSE-FT interpolates toward the start: nothing to do where no step was taken.
        let fine_tuned = stage.epochs > 0 || si > 0;
        if let (true, true, Some(alpha)) = (last, fine_tuned, self.cfg.departures.wise) {
            let mut start = wise::starting_model(self.gpu, &self.cfg)?;
            let moved = wise::interpolate_backbone(&mut self.trainer.model, &mut start, alpha)?;
            self.stats_fresh = false;
            self.last_eval = None;
            progress.line(&format!(
                "stage {}: backbone moved back toward its start (WiSE-FT, alpha {alpha}: {moved} tensors)",
                stage.id
            ));
        }
        if last && self.cfg.departures.head_fit.after() {
            self.fit_heads(stage, FitHeads::Both, true, progress)?;
        }
        let (results, test_loss) = self.test_evaluation(stage)?;
        let cfg = &self.cfg;
        let sums = eval::summarize(&results);
        let all = sums.last().expect("summaries end with the overall row");
        progress.line(&format!(
            "stage {} final: test loss {:.4}, median {:.3} / {:.2}°",
            stage.id, test_loss, all.median_t, all.median_r
        ));
        let info = checkpoint_info(cfg, stage);
        let model = &mut self.trainer.model;
        weights::save_then(model, &self.dir.stage_checkpoint(stage.id), &info, || {
            fail::point("stage-checkpoint-temp")
        })?;
        let predictions = eval::predictions_csv(&results);
        crate::fs::write_atomically_then(&self.dir.predictions(stage.id), predictions.as_bytes(), || {
            fail::point("predictions-temp")
        })?;
        // The next stage starts from this (recalibrated) model; record that in the state too.
        self.state.stages_finished = si + 1;
        self.state.stage_index = si + 1;
        self.state.epochs_done = 0;
        self.save_last(stage)?;
        Ok(results)
    }
}
