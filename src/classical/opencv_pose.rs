//! SIFT + ratio test + essential matrix (LMedS or RANSAC) + cheirality, through OpenCV.

use glam::{DMat3, DQuat, DVec3};
use opencv::core::{self, DMatch, KeyPoint, Mat, Point2d, Vector};
use opencv::prelude::*;
use opencv::{calib3d, features2d};

use super::{ClassicalOptions, Estimate, Outcome, Robust, SOLVER_MATCHES};
use crate::error::{Error, Result};

fn cv_err(what: &str) -> impl Fn(opencv::Error) -> Error + '_ {
    move |e| Error::InvalidArgument(format!("OpenCV {what}: {e}"))
}

/// An owned single-channel 8-bit Mat with the image's pixels.
fn gray_mat(image: &image::GrayImage) -> Result<Mat> {
    let view = Mat::new_rows_cols_with_data(image.height() as i32, image.width() as i32, image.as_raw())
        .map_err(cv_err("wrapping an image"))?;
    view.try_clone().map_err(cv_err("copying an image"))
}

/// SIFT keypoints and descriptors (OpenCV's defaults: 3 layers per octave, contrast 0.04,
/// edge 10, σ 1.6, the image doubled for the first octave).
fn sift(image: &Mat) -> Result<(Vector<KeyPoint>, Mat)> {
    let mut detector = features2d::SIFT::create(0, 3, 0.04, 10.0, 1.6).map_err(cv_err("SIFT"))?;
    let (mut keypoints, mut descriptors) = (Vector::<KeyPoint>::new(), Mat::default());
    detector
        .detect_and_compute(image, &core::no_array(), &mut keypoints, &mut descriptors, false)
        .map_err(cv_err("SIFT"))?;
    Ok((keypoints, descriptors))
}

/// Ratio-test matches as point pairs (image 1, image 2).
fn ratio_matches(
    k1: &Vector<KeyPoint>,
    d1: &Mat,
    k2: &Vector<KeyPoint>,
    d2: &Mat,
    ratio: f64,
) -> Result<(Vector<Point2d>, Vector<Point2d>)> {
    let (mut p1, mut p2) = (Vector::<Point2d>::new(), Vector::<Point2d>::new());
    if k1.len() < 2 || k2.len() < 2 {
        return Ok((p1, p2));
    }
    let matcher = features2d::BFMatcher::new(core::NORM_L2, false).map_err(cv_err("matcher"))?;
    let mut knn = Vector::<Vector<DMatch>>::new();
    matcher.knn_train_match(d1, d2, &mut knn, 2, &core::no_array(), false).map_err(cv_err("matching"))?;
    for pair in knn.iter() {
        if pair.len() < 2 {
            continue;
        }
        let (best, second) = (pair.get(0).map_err(cv_err("match"))?, pair.get(1).map_err(cv_err("match"))?);
        if (best.distance as f64) < ratio * second.distance as f64 {
            let a = k1.get(best.query_idx as usize).map_err(cv_err("keypoint"))?.pt();
            let b = k2.get(best.train_idx as usize).map_err(cv_err("keypoint"))?.pt();
            p1.push(Point2d::new(a.x as f64, a.y as f64));
            p2.push(Point2d::new(b.x as f64, b.y as f64));
        }
    }
    Ok((p1, p2))
}

fn mat3(m: &DMat3) -> Result<Mat> {
    let rows: [[f64; 3]; 3] = [0, 1, 2].map(|r| [m.col(0)[r], m.col(1)[r], m.col(2)[r]]);
    Mat::from_slice_2d(&rows).map_err(cv_err("intrinsics"))
}

fn dmat3(m: &Mat) -> Result<DMat3> {
    let at = |r: i32, c: i32| m.at_2d::<f64>(r, c).copied().map_err(cv_err("reading a 3×3 matrix"));
    let col = |c: i32| -> Result<DVec3> { Ok(DVec3::new(at(0, c)?, at(1, c)?, at(2, c)?)) };
    Ok(DMat3::from_cols(col(0)?, col(1)?, col(2)?))
}

/// Marks the matches whose Sampson distance to the epipolar geometry of `e` is within
/// `threshold` pixels: a fixed test of consistency. (LMedS's own mask is relative to its median
/// residual, so it keeps about half of any set of matches, even between unrelated images.)
fn consistent(e: &DMat3, k: &DMat3, p1: &Vector<Point2d>, p2: &Vector<Point2d>, threshold: f64) -> Result<Mat> {
    let k_inv = k.inverse();
    let f = k_inv.transpose() * *e * k_inv;
    let flags: Vec<u8> = p1
        .iter()
        .zip(p2.iter())
        .map(|(a, b)| {
            let (x1, x2) = (DVec3::new(a.x, a.y, 1.0), DVec3::new(b.x, b.y, 1.0));
            let (fx1, ftx2) = (f * x1, f.transpose() * x2);
            let num = x2.dot(fx1);
            let den = fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y;
            u8::from(den > 0.0 && num * num / den <= threshold * threshold)
        })
        .collect();
    Mat::from_slice(&flags).and_then(|m| m.try_clone()).map_err(cv_err("mask"))
}

/// The essential matrices the robust estimator returns (the five-point solver can give up to
/// ten, stacked), each with the pose `recoverPose` finds for it: with LMedS's own inlier mask
/// (OpenCV's pipeline) or, gated, with the matches within a fixed Sampson distance. The pose
/// that puts the most of those matches in front of both cameras wins.
fn best_pose(
    p1: &Vector<Point2d>,
    p2: &Vector<Point2d>,
    k_d: &DMat3,
    options: &ClassicalOptions,
) -> Result<Option<(DMat3, DVec3, usize)>> {
    let k = &mat3(k_d)?;
    let method = match options.method {
        Robust::Lmeds => calib3d::LMEDS,
        Robust::Ransac => calib3d::RANSAC,
    };
    let mut robust_mask = Mat::default();
    let e = calib3d::find_essential_mat(p1, p2, k, method, 0.999, options.ransac_threshold_px, 1000, &mut robust_mask)
        .map_err(cv_err("essential matrix"))?;
    let mut best: Option<(DMat3, DVec3, usize)> = None;
    for i in 0..e.rows() / 3 {
        let candidate = e
            .row_range(&core::Range::new(3 * i, 3 * i + 3).map_err(cv_err("range"))?)
            .and_then(|m| m.try_clone())
            .map_err(cv_err("essential matrix"))?;
        let mut inliers = match &options.gates {
            None => robust_mask.try_clone().map_err(cv_err("mask"))?,
            Some(g) => consistent(&dmat3(&candidate)?, k_d, p1, p2, g.inlier_threshold_px)?,
        };
        let (mut r, mut t) = (Mat::default(), Mat::default());
        let good = calib3d::recover_pose_estimated(&candidate, p1, p2, k, &mut r, &mut t, &mut inliers)
            .map_err(cv_err("recovering the pose"))? as usize;
        if best.as_ref().is_none_or(|b| good > b.2) {
            let t = DVec3::new(
                *t.at_2d::<f64>(0, 0).map_err(cv_err("t"))?,
                *t.at_2d::<f64>(1, 0).map_err(cv_err("t"))?,
                *t.at_2d::<f64>(2, 0).map_err(cv_err("t"))?,
            );
            best = Some((dmat3(&r)?, t, good));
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
    core::set_rng_seed(0x5EED).map_err(cv_err("seeding"))?;
    let ((k1, d1), (k2, d2)) = (sift(&gray_mat(image1)?)?, sift(&gray_mat(image2)?)?);
    let (p1, p2) = ratio_matches(&k1, &d1, &k2, &d2, options.ratio)?;
    let matches = p1.len();
    let min_matches = options.gates.map_or(SOLVER_MATCHES, |g| g.min_matches.max(SOLVER_MATCHES));
    if matches < min_matches {
        return Ok(Outcome::Failed { reason: format!("{matches} matches (fewer than {min_matches})"), matches });
    }
    let Some((r, t, inliers)) = best_pose(&p1, &p2, k, options)? else {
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
