//! Before the first step: the run directory checked (or the saved configuration compared on
//! resume), the data read, the memory estimate checked, the run directory created, and the
//! model and optimizer from `--weights` or the last checkpoint.

use std::path::Path;

use super::checkpoint::{load_checkpoint, read_json, write_json, RunDir, RunState};
use super::config::TrainConfig;
use super::head_fit::HeadFitConfig;
use super::step::Trainer;
use super::{Progress, Run};
use crate::data::dataset::{PairSet, Split};
use crate::error::{Error, Result};
use crate::fs::{io_err, require_empty_output};
use crate::gpu::Gpu;
use crate::nn::RelMobNet;
use crate::weights;

pub(super) fn prepare<'g>(
    gpu: &'g Gpu,
    cfg: &TrainConfig,
    run_dir: &Path,
    resume: bool,
    progress: &Progress,
) -> Result<Run<'g>> {
    cfg.validate()?;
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
        require_empty_output(run_dir, "choose another --name or pass --resume")?;
    }
    let (train_set, test_set) = load_data(cfg, progress)?;
    let fit_set = load_fit_set(cfg, &cfg.departures.head_fit_config, "head fits", progress)?;
    let d = &cfg.departures;
    let final_fit_set = match d.head_fit.after() && d.final_fit_config().pairs != d.head_fit_config.pairs {
        true => load_fit_set(cfg, &d.final_fit_config(), "the final fit", progress)?,
        false => None,
    };
    let (w, h) = train_set.image_size();
    let model = RelMobNet::new(gpu, cfg.seed)?;
    let mut trainer = Trainer::new(model, cfg.lr)?;
    trainer.backbone_lr_scale = cfg.departures.backbone_lr_scale;
    // A resumed run with no finished epoch yet starts like a fresh one.
    let latest = if resume { dir.latest_checkpoint()? } else { None };
    let fresh = latest.is_none();
    let param_floats: usize = trainer.parameters().iter().map(|(_, t)| t.numel()).sum();
    crate::memory::check_training_fits(crate::memory::memory_budget(gpu)?, h, w, cfg.micro_batch, param_floats)?;
    let mut head_loaded = !fresh;
    if fresh {
        head_loaded = load_weights(gpu, cfg, &mut trainer.model, progress)?;
    }
    if !resume {
        // Only now, with the data and weights read and the run known to fit, does the run
        // directory appear.
        std::fs::create_dir_all(dir.checkpoints()).map_err(io_err(&dir.checkpoints()))?;
        write_json(&dir.config(), cfg)?;
    }
    if resume {
        // A kill mid-write leaves a temporary file beside the complete ones.
        crate::fs::remove_stale_temporaries(&dir.checkpoints())?;
        crate::fs::remove_stale_temporaries(&dir.root)?;
    }
    let mut state = RunState::default();
    if let Some((_, path)) = &latest {
        state = load_checkpoint(gpu, path, &mut trainer.model, &mut trainer.adam)?;
        // Every checkpoint comes after a first step: the frozen layers' statistics are the file's.
        trainer.model.features.fixed_prefix = cfg.departures.freeze_blocks;
        progress.line(&format!(
            "resuming {} from {} at stage {} after {} epochs",
            run_dir.display(),
            path.display(),
            state.stage_index + 1,
            state.epochs_done
        ));
    }
    if cfg.micro_batch < cfg.batch {
        progress.line(&format!("batch {} split into micro-batches of {} with gradient accumulation (batch-norm statistics per micro-batch)", cfg.batch, cfg.micro_batch));
    }
    Ok(Run {
        gpu,
        cfg: cfg.clone(),
        dir,
        train_set,
        test_set,
        fit_set,
        final_fit_set,
        trainer,
        state,
        head_loaded,
        stats_fresh: false,
        last_eval: None,
    })
}

/// The training and test pairs of the run's scenes.
fn load_data(cfg: &TrainConfig, progress: &Progress) -> Result<(PairSet, PairSet)> {
    let scenes = crate::data::dataset::open_scenes(&cfg.scenes)?;
    for s in &scenes {
        for w in s.warnings() {
            progress.line(&format!("warning: {w}"));
        }
    }
    let train_set = PairSet::load(&scenes, Split::Train, cfg.height, cfg.max_train_pairs, cfg.seed)?;
    let test_set = PairSet::load(&scenes, Split::Test, cfg.height, cfg.max_test_pairs, cfg.test_seed())?;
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
    Ok((train_set, test_set))
}

/// The pairs a head fit with `fit` sees, when the run fits heads: a seeded sample of the
/// training split that holds the training pairs (the same shuffle, taken further), or all of
/// the split's pairs.
fn load_fit_set(cfg: &TrainConfig, fit: &HeadFitConfig, what: &str, progress: &Progress) -> Result<Option<PairSet>> {
    let d = &cfg.departures;
    if d.head_fit == super::config::HeadFitPlan::None && d.switch == super::config::StageSwitch::Rescale {
        return Ok(None);
    }
    let scenes = crate::data::dataset::open_scenes(&cfg.scenes)?;
    let pairs = fit.pairs.map(|n| n.max(cfg.max_train_pairs.unwrap_or(0)));
    let set = PairSet::load(&scenes, Split::Train, cfg.height, pairs, cfg.seed)?;
    progress.line(&format!("{what}: {} training pairs ({} frames)", set.samples.len(), set.frames));
    Ok(Some(set))
}

/// `--weights` into a fresh model: a full checkpoint, else a backbone. Whether the heads
/// came from the file.
fn load_weights(gpu: &Gpu, cfg: &TrainConfig, model: &mut RelMobNet, progress: &Progress) -> Result<bool> {
    let Some(path) = &cfg.weights else {
        progress.line(&format!("weights: torchvision's initialisation from seed {} (no --weights given)", cfg.seed));
        return Ok(false);
    };
    let (report, full) = weights::load_start(gpu, model, path)?;
    let ignored = if report.ignored.is_empty() {
        String::new()
    } else {
        format!(", ignored {} keys ({}…)", report.ignored.len(), report.ignored[0])
    };
    progress.line(&format!("weights: {} tensors from {}{ignored}", report.loaded, path.display()));
    Ok(full)
}
