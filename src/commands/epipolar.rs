//! `relmobnet epipolar`: the four-panel figure of one test pair — keypoints of the first image
//! and their epipolar lines in the second from the ground truth, SIFT + LMedS and the model.

use std::path::PathBuf;

use clap::Args;

use super::classical::ClassicalArgs;
use crate::classical::{self, ClassicalOptions};
use crate::data::dataset::{open_scenes, PairSet, Split};
use crate::error::{Error, Result};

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
    let gpu = super::open_gpu(&args.adapter)?;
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
