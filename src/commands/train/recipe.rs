//! The fine-tuning recipe on the command line: the departures from the paper's procedure
//! that the default preset makes (docs/TRAINING.md measures each) and the options that
//! change them.

use clap::{Args, ValueEnum};

use super::Preset;
use crate::train::head_fit::HeadFitConfig;

/// When the heads are fitted on frozen features.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum HeadFitOption {
    /// Never: the paper's procedure.
    None,
    /// Before each stage fine-tunes.
    Before,
    /// Once, on the final features.
    After,
    /// Before each stage and at the end.
    Both,
    /// Before the first stage and at the end (not at the stage switch).
    FirstAndLast,
}

/// The translation head at the stage switch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SwitchOption {
    /// Multiplied by the ratio of the labels' mean lengths.
    Rescale,
    /// Fitted to the metric labels on frozen features.
    Refit,
}

/// Fine-tuning departures from the paper's procedure (docs/TRAINING.md measures each). The
/// default preset uses DEFAULT_RECIPE's; `--preset paper` none.
#[derive(Args, Clone, Debug, Default)]
pub struct RecipeOptions {
    /// Fit the heads on frozen features (linear probing) before each stage, after the last
    /// one, both, or never (`none`: the paper's start).
    #[arg(long, value_enum)]
    pub head_fit: Option<HeadFitOption>,
    /// Training pairs the head fits see: a number, or `all`.
    #[arg(long, value_name = "N|all", value_parser = parse_pairs)]
    pub head_fit_pairs: Option<FitPairs>,
    /// Adam steps of each head fit.
    #[arg(long)]
    pub head_fit_steps: Option<usize>,
    /// Pairs per step of a head fit.
    #[arg(long)]
    pub head_fit_batch: Option<usize>,
    /// Training pairs the fit on the final features sees: a number, or `all`.
    #[arg(long, value_name = "N|all", value_parser = parse_pairs)]
    pub final_fit_pairs: Option<FitPairs>,
    /// Adam steps of the fit on the final features.
    #[arg(long)]
    pub final_fit_steps: Option<usize>,
    /// Adam's learning rate in the fit on the final features.
    #[arg(long)]
    pub final_fit_lr: Option<f64>,
    /// The translation head at the switch to metric labels: rescaled, or refitted on frozen features.
    #[arg(long, value_enum)]
    pub switch: Option<SwitchOption>,
    /// The backbone's learning rate as a share of the heads' (1: the paper's single rate).
    #[arg(long)]
    pub backbone_lr_scale: Option<f64>,
    /// Steps of linear learning-rate warm-up at each stage start.
    #[arg(long)]
    pub warmup: Option<usize>,
    /// Before the final head fit, move the backbone to w0 + ALPHA·(w − w0) toward the one the
    /// run started from (WiSE-FT; 1: as fine-tuned, the paper's).
    #[arg(long, value_name = "ALPHA")]
    pub wise: Option<f64>,
    /// Freeze features.0 to features.K-1 (the stem and blocks 1 to K-1) from the first
    /// fine-tuning step: no gradient, batch norms on the statistics they hold then (0: none).
    #[arg(long, value_name = "K")]
    pub freeze_blocks: Option<usize>,
}

impl RecipeOptions {
    /// The departures these options give on top of a preset's.
    pub fn departures(&self, preset: Preset) -> crate::train::Departures {
        use crate::train::{HeadFitPlan, StageSwitch};
        let mut d = if preset == Preset::Paper { crate::train::Departures::default() } else { default_recipe() };
        if let Some(h) = self.head_fit {
            d.head_fit = match h {
                HeadFitOption::None => HeadFitPlan::None,
                HeadFitOption::Before => HeadFitPlan::Before,
                HeadFitOption::After => HeadFitPlan::After,
                HeadFitOption::Both => HeadFitPlan::Both,
                HeadFitOption::FirstAndLast => HeadFitPlan::FirstAndLast,
            };
        }
        if let Some(s) = self.switch {
            d.switch = if s == SwitchOption::Refit { StageSwitch::Refit } else { StageSwitch::Rescale };
        }
        d.head_fit_config.pairs = self.head_fit_pairs.map_or(d.head_fit_config.pairs, |p| p.0);
        d.head_fit_config.steps = self.head_fit_steps.unwrap_or(d.head_fit_config.steps);
        d.head_fit_config.batch = self.head_fit_batch.unwrap_or(d.head_fit_config.batch);
        let mut last = d.final_fit_config();
        last.pairs = self.final_fit_pairs.map_or(last.pairs, |p| p.0);
        last.steps = self.final_fit_steps.unwrap_or(last.steps);
        last.lr = self.final_fit_lr.unwrap_or(last.lr);
        // One batch size for every fit (`--head-fit-batch`).
        last.batch = self.head_fit_batch.unwrap_or(last.batch);
        d.final_fit = (last != d.head_fit_config).then_some(last);
        d.backbone_lr_scale = self.backbone_lr_scale.unwrap_or(d.backbone_lr_scale);
        d.warmup_steps = self.warmup.unwrap_or(d.warmup_steps);
        // `--head-fit none` is the paper's procedure, frozen blocks included, unless they are named.
        d.freeze_blocks = match self.freeze_blocks {
            Some(k) => k,
            None if d.head_fit == HeadFitPlan::None => 0,
            None => d.freeze_blocks,
        };
        match self.wise {
            Some(alpha) => d.wise = (alpha != 1.0).then_some(alpha),
            // The preset's WiSE-FT goes with its final fit: `--head-fit none` or `before` is
            // the paper's end (an explicit `--wise` without a final fit stays an error).
            None if !d.head_fit.after() => d.wise = None,
            None => {}
        }
        d
    }
}

/// The default preset's departures from the paper's fine-tuning (docs/TRAINING.md, "The
/// third round": each measured with the twin on three seeds, then on the engine).
pub fn default_recipe() -> crate::train::Departures {
    crate::train::Departures {
        head_fit: crate::train::HeadFitPlan::Both,
        final_fit: Some(DEFAULT_FINAL_FIT),
        wise: Some(DEFAULT_WISE_ALPHA),
        freeze_blocks: DEFAULT_FREEZE_BLOCKS,
        ..crate::train::Departures::default()
    }
}

/// The default recipe's frozen prefix: the stem and blocks 1–7 (`features.0..8`, every layer
/// above 1/16 of the input's resolution). Fine-tuning then moves only the late blocks, keeps
/// the early ones' rotation features, and trains 1.4–1.6× faster a step; the engine's three
/// seeds in docs/TRAINING.md ("Frozen early blocks").
pub const DEFAULT_FREEZE_BLOCKS: usize = 8;

/// The default recipe's WiSE-FT α: the twin's three seeds at 0.3 / 0.5 / 0.7 / 1 in docs/TRAINING.md.
pub const DEFAULT_WISE_ALPHA: f64 = 0.5;

/// The default recipe's fit on the final features: every training pair, 2 000 steps of 256 at
/// lr 2e-3. The reported heads: with the earlier fits' 4 000 pairs and 500 steps at 1e-3 they
/// were far from converged (tools/fit_study.py on the main job's final backbone, three fit
/// seeds: translation 0.75× the baseline there, 0.62× with these; docs/TRAINING.md).
pub const DEFAULT_FINAL_FIT: HeadFitConfig = HeadFitConfig { pairs: None, steps: 2000, batch: 256, lr: 2e-3 };

/// A head fit's pair count on the command line (`None`: all).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FitPairs(pub Option<usize>);

fn parse_pairs(s: &str) -> std::result::Result<FitPairs, String> {
    match s {
        "all" => Ok(FitPairs(None)),
        n => {
            n.parse().map(|n| FitPairs(Some(n))).map_err(|_| format!("expected a number of pairs or `all`, got {n:?}"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(args: &[&str]) -> RecipeOptions {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            recipe: RecipeOptions,
        }
        <Cli as clap::Parser>::try_parse_from(std::iter::once("x").chain(args.iter().copied())).unwrap().recipe
    }

    /// The default preset's final fit is its own (every pair, 2 000 steps at 2e-3) and the
    /// options change that fit alone; the paper preset has none, so its fits are all one.
    #[test]
    fn the_final_fit_options_set_the_final_fit_alone() {
        let d = options(&[]).departures(Preset::Default);
        assert_eq!(d.final_fit_config(), DEFAULT_FINAL_FIT);
        assert_eq!(d.head_fit_config.pairs, Some(4000));
        let d = options(&["--final-fit-pairs", "900", "--final-fit-steps", "7", "--head-fit-steps", "9"])
            .departures(Preset::Default);
        let last = d.final_fit_config();
        assert_eq!((last.pairs, last.steps, last.lr), (Some(900), 7, DEFAULT_FINAL_FIT.lr));
        assert_eq!((d.head_fit_config.pairs, d.head_fit_config.steps), (Some(4000), 9));
        let d = options(&["--head-fit", "both", "--head-fit-pairs", "all"]).departures(Preset::Paper);
        assert_eq!(d.final_fit, None);
        assert_eq!(d.final_fit_config(), d.head_fit_config);
        assert_eq!(d.head_fit_config.pairs, None);
        assert!(d.describe().contains("every training pair"), "{}", d.describe());
    }

    /// The default recipe freezes features.0..8; `--head-fit none` is the paper's procedure with
    /// no frozen block unless `--freeze-blocks` names them; the paper preset freezes none.
    #[test]
    fn the_default_freezes_the_early_blocks_and_the_papers_start_none() {
        assert_eq!(options(&[]).departures(Preset::Default).freeze_blocks, DEFAULT_FREEZE_BLOCKS);
        assert_eq!(options(&[]).departures(Preset::Paper).freeze_blocks, 0);
        let paper_start = options(&["--head-fit", "none"]).departures(Preset::Default);
        assert!(paper_start.is_paper(), "{}", paper_start.describe());
        let named = options(&["--head-fit", "none", "--freeze-blocks", "5"]).departures(Preset::Default);
        assert_eq!(named.freeze_blocks, 5);
        assert_eq!(options(&["--freeze-blocks", "0"]).departures(Preset::Default).freeze_blocks, 0);
    }
}
