//! The paper's classical baseline: SIFT keypoints matched between the two images (Lowe's
//! ratio test), the essential matrix from the intrinsics with LMedS (the paper's choice; RANSAC
//! as an option), and the pose recovered by the cheirality check — through OpenCV, as the
//! paper did, behind the `classical` cargo feature. Without the feature everything here
//! still compiles and [`estimate_pair`] answers with an error that says how to enable it.
//!
//! The scale of a translation is not observable from two images, so the baseline gives a
//! rotation and a translation *direction*; its errors are the rotation error and the angle
//! between directions. A pair it cannot solve (too few matches, no essential matrix, too few
//! points in front of both cameras) is a failure, counted at 180° in the medians over all
//! pairs and left out of the medians over the solved pairs.

use std::path::PathBuf;

use glam::{DMat3, DQuat, DVec3};
use rayon::prelude::*;

use crate::data::cambridge::Scene;
use crate::data::dataset::Sample;
use crate::error::{Error, Result};
use crate::pose::{self, RelPose};

#[cfg(feature = "classical")]
mod opencv_ffi;
#[cfg(feature = "classical")]
mod opencv_pose;
mod report;
pub use report::*;

/// Whether this build has the baseline (the `classical` feature).
pub const AVAILABLE: bool = cfg!(feature = "classical");

/// How to build with the baseline, for the messages of builds without it.
pub const HOW_TO_ENABLE: &str = "the SIFT + LMedS baseline needs OpenCV: install it with \
`bash scripts/install_opencv.sh` (libopencv-dev, pkg-config, g++) and build with \
`--features classical` (scripts/train.sh and scripts/test.sh do both)";

/// The robust estimator of the essential matrix.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Robust {
    /// Least median of squares (the paper's): no inlier threshold to choose.
    Lmeds,
    /// RANSAC with a threshold of `ransac_threshold_px` pixels.
    Ransac,
}

impl Robust {
    pub fn name(self) -> &'static str {
        match self {
            Robust::Lmeds => "LMedS",
            Robust::Ransac => "RANSAC",
        }
    }
}

/// The baseline's settings. The default is OpenCV's pipeline as a user of OpenCV runs it:
/// any pair with the five matches the five-point solver needs goes to `findEssentialMat`
/// (LMedS, confidence 0.999), and `recoverPose` gets LMedS's own inlier mask; a pair fails
/// only where OpenCV returns no pose.
#[derive(Clone, Debug)]
pub struct ClassicalOptions {
    pub method: Robust,
    /// Lowe's ratio test: a match is kept when its distance is below `ratio` times the
    /// second-best one's.
    pub ratio: f64,
    /// RANSAC's inlier threshold (pixels); LMedS needs none.
    pub ransac_threshold_px: f64,
    /// Extra failure gates that OpenCV does not have (none by default).
    pub gates: Option<Gates>,
}

impl Default for ClassicalOptions {
    fn default() -> Self {
        ClassicalOptions { method: Robust::Lmeds, ratio: 0.75, ransac_threshold_px: 1.0, gates: None }
    }
}

/// Stricter acceptance than OpenCV's (`--gated`): unrelated images still give chance matches,
/// and an essential matrix fits any five of them, so a pose is only accepted with enough
/// matches and enough matches that agree with it within a fixed Sampson distance. (LMedS's
/// own mask is relative to its median residual: it keeps about half of any set of matches.)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gates {
    /// Fewer ratio-test matches than this is a failure.
    pub min_matches: usize,
    /// Fewer matches within `inlier_threshold_px` of their epipolar lines and in front of
    /// both cameras than this is a failure.
    pub min_inliers: usize,
    /// Sampson distance (pixels) within which a match agrees with the estimated geometry;
    /// the mask `recoverPose` gets instead of LMedS's.
    pub inlier_threshold_px: f64,
}

impl Gates {
    /// The gates of the earlier reports: 12 matches, 12 inliers within 2 px.
    pub const STRICT: Gates = Gates { min_matches: 12, min_inliers: 12, inlier_threshold_px: 2.0 };
}

impl ClassicalOptions {
    /// The baseline's row label: "SIFT + LMedS", ", gated" where the gates are on.
    pub fn label(&self) -> String {
        format!("SIFT + {}{}", self.method.name(), if self.gates.is_some() { ", gated" } else { "" })
    }

    /// How the options read in a report's heading.
    pub fn describe(&self) -> String {
        let mut s = format!("SIFT (ratio {}) + {}", self.ratio, self.method.name());
        match &self.gates {
            None => s.push_str(", OpenCV's acceptance (every pair with ≥ 5 matches that OpenCV solves)"),
            Some(g) => s.push_str(&format!(
                ", gated (≥ {} matches, ≥ {} inliers within {} px Sampson distance)",
                g.min_matches, g.min_inliers, g.inlier_threshold_px
            )),
        }
        s
    }
}

/// The five-point solver's minimum: OpenCV refuses fewer matches.
pub const SOLVER_MATCHES: usize = 5;

/// A solved pair: the rotation and the unit translation direction (image 1 → image 2, the
/// convention of [`RelPose`]), with the evidence behind them.
#[derive(Clone, Debug)]
pub struct Estimate {
    pub rotation: DQuat,
    pub direction: DVec3,
    pub matches: usize,
    pub inliers: usize,
}

impl Estimate {
    /// As a relative pose with a unit translation (the figure draws its epipolar lines).
    pub fn rel_pose(&self) -> RelPose {
        RelPose { translation: self.direction, rotation: self.rotation }
    }
}

/// What the baseline made of a pair.
#[derive(Clone, Debug)]
pub enum Outcome {
    Solved(Estimate),
    Failed { reason: String, matches: usize },
}

impl Outcome {
    /// The estimated pose (unit translation), if the pair was solved.
    pub fn pose(&self) -> Option<RelPose> {
        match self {
            Outcome::Solved(e) => Some(e.rel_pose()),
            Outcome::Failed { .. } => None,
        }
    }
}

/// Estimates the relative pose of two grey images taken with intrinsics `k` (both).
pub fn estimate_pair(
    image1: &image::GrayImage,
    image2: &image::GrayImage,
    k: &DMat3,
    options: &ClassicalOptions,
) -> Result<Outcome> {
    #[cfg(feature = "classical")]
    {
        opencv_pose::estimate(image1, image2, k, options)
    }
    #[cfg(not(feature = "classical"))]
    {
        let _ = (image1, image2, k, options);
        Err(Error::InvalidArgument(format!("this build has no classical baseline: {HOW_TO_ENABLE}")))
    }
}

/// The paper's approximate intrinsics for an image of this size (exact for the built-in scene).
pub fn intrinsics_for(image: &image::GrayImage) -> DMat3 {
    pose::intrinsics(image.width() as f64, image.height() as f64, pose::CAMBRIDGE_FOV_DEG)
}

/// One test pair through the baseline.
#[derive(Clone, Debug)]
pub struct ClassicalResult {
    pub scene: String,
    pub name1: String,
    pub name2: String,
    pub truth: RelPose,
    pub outcome: Outcome,
    /// Rotation error (°); 180 for a failure.
    pub r_error_deg: f64,
    /// Angle between the true and the estimated translation direction (°); 180 for a failure.
    pub direction_error_deg: f64,
}

impl ClassicalResult {
    pub fn new(scene: &str, name1: &str, name2: &str, truth: RelPose, outcome: Outcome) -> ClassicalResult {
        let (r, d) = match &outcome {
            Outcome::Solved(e) => (
                pose::rotation_error_deg(pose::wxyz(e.rotation), pose::wxyz(truth.rotation)),
                pose::direction_error_deg(e.direction.to_array(), truth.translation.to_array()),
            ),
            Outcome::Failed { .. } => (180.0, 180.0),
        };
        ClassicalResult {
            scene: scene.into(),
            name1: name1.into(),
            name2: name2.into(),
            truth,
            outcome,
            r_error_deg: r,
            direction_error_deg: d,
        }
    }

    pub fn solved(&self) -> Option<&Estimate> {
        match &self.outcome {
            Outcome::Solved(e) => Some(e),
            Outcome::Failed { .. } => None,
        }
    }
}

/// Reads an image as grey levels (OpenCV's conversion, [`gray_like_opencv`]), naming the file
/// when it cannot.
pub fn read_gray(path: &std::path::Path) -> Result<image::GrayImage> {
    Ok(gray_like_opencv(&read_rgb(path)?))
}

/// Grey levels as OpenCV's `cvtColor(RGB2GRAY)` makes them from 8-bit RGB: the weights 0.299,
/// 0.587, 0.114 in 15-bit fixed point (9798, 19235, 3735), rounded — OpenCV 4's integer path,
/// checked level for level against OpenCV 4.6 (kernels_tests/classical.rs). (The `image`
/// crate's conversion weighs by Rec. 709 instead, 0.2126, 0.7152, 0.0722: other grey levels,
/// other keypoints.)
pub fn gray_like_opencv(rgb: &image::RgbImage) -> image::GrayImage {
    const SHIFT: u32 = 15;
    let (r, g, b) = (9798u32, 19235u32, 3735u32);
    let grey = rgb
        .pixels()
        .map(|p| ((p[0] as u32 * r + p[1] as u32 * g + p[2] as u32 * b + (1 << (SHIFT - 1))) >> SHIFT) as u8);
    image::GrayImage::from_raw(rgb.width(), rgb.height(), grey.collect()).expect("one grey level a pixel")
}

/// Reads an image as RGB, naming the file when it cannot.
pub fn read_rgb(path: &std::path::Path) -> Result<image::RgbImage> {
    image::open(path)
        .map(|i| i.to_rgb8())
        .map_err(|e| Error::Format { path: path.to_path_buf(), message: format!("not a readable image: {e}") })
}

/// Runs the baseline on test pairs, each image at its stored resolution (the resolution the
/// models' inputs are made from), in parallel over the pairs.
pub fn evaluate(scenes: &[Scene], samples: &[Sample], options: &ClassicalOptions) -> Result<Vec<ClassicalResult>> {
    if !AVAILABLE {
        return Err(Error::InvalidArgument(format!("this build has no classical baseline: {HOW_TO_ENABLE}")));
    }
    samples
        .par_iter()
        .map(|s| {
            let scene = scenes.get(s.scene).ok_or_else(|| Error::InvalidArgument(format!("no scene {}", s.scene)))?;
            let paths: [PathBuf; 2] = [scene.root.join(&s.name1), scene.root.join(&s.name2)];
            let (a, b) = (read_gray(&paths[0])?, read_gray(&paths[1])?);
            if a.dimensions() != b.dimensions() {
                return Err(Error::InvalidArgument(format!(
                    "{} and {} differ in size",
                    paths[0].display(),
                    paths[1].display()
                )));
            }
            let outcome = estimate_pair(&a, &b, &intrinsics_for(&a), options)?;
            Ok(ClassicalResult::new(&scene.name, &s.name1, &s.name2, s.rel, outcome))
        })
        .collect()
}
