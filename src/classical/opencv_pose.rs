//! SIFT + ratio test + essential matrix (LMedS or RANSAC) + cheirality, through OpenCV.

use glam::{DMat3, DQuat, DVec3};

use super::opencv_ffi::{self as cv, Matches};
use super::{ClassicalOptions, Estimate, Outcome, Robust, SOLVER_MATCHES};
use crate::error::Result;

/// A glam matrix (column-major) as OpenCV's row-major 3×3.
fn row_major(m: &DMat3) -> [f64; 9] {
    let t = m.transpose().to_cols_array();
    [t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8]]
}

/// OpenCV's row-major 3×3 as a glam matrix.
fn from_row_major(m: &[f64; 9]) -> DMat3 {
    DMat3::from_cols_array(m).transpose()
}

/// Marks the matches whose Sampson distance to the epipolar geometry of `e` is within
/// `threshold` pixels: a fixed test of consistency. (LMedS's own mask is relative to its median
/// residual, so it keeps about half of any set of matches, even between unrelated images.)
fn consistent(e: &DMat3, k: &DMat3, matches: &Matches, threshold: f64) -> Vec<u8> {
    let k_inv = k.inverse();
    let f = k_inv.transpose() * *e * k_inv;
    (0..matches.len())
        .map(|i| {
            let ((ax, ay), (bx, by)) = matches.pair(i);
            let (x1, x2) = (DVec3::new(ax, ay, 1.0), DVec3::new(bx, by, 1.0));
            let (fx1, ftx2) = (f * x1, f.transpose() * x2);
            let num = x2.dot(fx1);
            let den = fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y;
            u8::from(den > 0.0 && num * num / den <= threshold * threshold)
        })
        .collect()
}

/// The essential matrices the robust estimator returns (the five-point solver can give up to
/// ten, stacked), each with the pose `recoverPose` finds for it: with LMedS's own inlier mask
/// (OpenCV's pipeline) or, gated, with the matches within a fixed Sampson distance. The pose
/// that puts the most of those matches in front of both cameras wins.
fn best_pose(matches: &Matches, k: &DMat3, options: &ClassicalOptions) -> Result<Option<(DMat3, DVec3, usize)>> {
    let intrinsics = row_major(k);
    let method = match options.method {
        Robust::Lmeds => cv::LMEDS,
        Robust::Ransac => cv::RANSAC,
    };
    let (candidates, robust_mask) =
        cv::find_essential(matches, &intrinsics, method, 0.999, options.ransac_threshold_px, 1000)?;
    let mut best: Option<(DMat3, DVec3, usize)> = None;
    for candidate in &candidates {
        let mut inliers = match &options.gates {
            None => robust_mask.clone(),
            Some(g) => consistent(&from_row_major(candidate), k, matches, g.inlier_threshold_px),
        };
        let (r, t, good) = cv::recover_pose(candidate, matches, &intrinsics, &mut inliers)?;
        if best.as_ref().is_none_or(|b| good > b.2) {
            best = Some((from_row_major(&r), DVec3::from_array(t), good));
        }
    }
    Ok(best)
}

pub(super) fn estimate(
    image1: &image::GrayImage,
    image2: &image::GrayImage,
    k: &DMat3,
    options: &ClassicalOptions,
) -> Result<Outcome> {
    // LMedS and RANSAC draw their samples from OpenCV's per-thread generator, whose state
    // carries over between calls: seeded per pair, a pair's estimate does not depend on
    // which thread ran it or what ran before.
    cv::set_rng_seed(0x5EED)?;
    let found = cv::sift_ratio_matches(image1, image2, options.ratio)?;
    let matches = found.len();
    let min_matches = options.gates.map_or(SOLVER_MATCHES, |g| g.min_matches.max(SOLVER_MATCHES));
    if matches < min_matches {
        return Ok(Outcome::Failed { reason: format!("{matches} matches (fewer than {min_matches})"), matches });
    }
    let Some((r, t, inliers)) = best_pose(&found, k, options)? else {
        return Ok(Outcome::Failed { reason: "no essential matrix".into(), matches });
    };
    if !t.is_finite() || t.length() < 1e-9 || !r.is_finite() {
        return Ok(Outcome::Failed { reason: "no pose from the essential matrix".into(), matches });
    }
    if let Some(g) = options.gates.filter(|g| inliers < g.min_inliers) {
        return Ok(Outcome::Failed {
            reason: format!("{inliers} inliers in front of both cameras (fewer than {})", g.min_inliers),
            matches,
        });
    }
    let rotation = DQuat::from_mat3(&r).normalize();
    Ok(Outcome::Solved(Estimate { rotation, direction: t.normalize(), matches, inliers }))
}
