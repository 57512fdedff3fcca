//! Safe wrappers over the C interface of src/classical/opencv_shim.cpp (built by build.rs):
//! the four OpenCV calls the baseline makes. Matrices cross row-major as `[f64; 9]`, point
//! sets as interleaved x, y.

use std::ffi::{c_char, c_int, CStr};

use crate::error::{Error, Result};

#[repr(C)]
struct RawMatches {
    _opaque: [u8; 0],
}

// The shim's structs (opencv_shim.cpp says what each field holds), field for field.
#[repr(C)]
struct RawImage {
    pixels: *const u8,
    width: c_int,
    height: c_int,
}

#[repr(C)]
struct RawPoints {
    first: *const f64,
    second: *const f64,
    n: usize,
}

#[repr(C)]
struct RawRobust {
    method: c_int,
    probability: f64,
    threshold: f64,
    max_iters: c_int,
}

#[repr(C)]
struct RawEssentials {
    essentials: *mut f64,
    capacity: usize,
    count: *mut usize,
    mask: *mut u8,
}

#[repr(C)]
struct RawPose {
    rotation: *mut f64,
    translation: *mut f64,
    good: *mut c_int,
}

extern "C" {
    fn rmn_set_rng_seed(seed: c_int, err: *mut c_char, err_len: usize) -> c_int;
    fn rmn_sift_ratio_matches(
        image1: *const RawImage,
        image2: *const RawImage,
        ratio: f64,
        out: *mut *mut RawMatches,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn rmn_matches_len(m: *const RawMatches) -> usize;
    fn rmn_matches_first(m: *const RawMatches) -> *const f64;
    fn rmn_matches_second(m: *const RawMatches) -> *const f64;
    fn rmn_matches_free(m: *mut RawMatches);
    fn rmn_find_essential(
        points: *const RawPoints,
        intrinsics: *const f64,
        robust: *const RawRobust,
        out: *const RawEssentials,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn rmn_recover_pose(
        essential: *const f64,
        points: *const RawPoints,
        intrinsics: *const f64,
        mask: *mut u8,
        out: *const RawPose,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
}

/// OpenCV's `cv::LMEDS` and `cv::RANSAC`.
pub const LMEDS: c_int = 4;
pub const RANSAC: c_int = 8;

/// The five-point solver returns at most ten essential matrices.
const MAX_ESSENTIALS: usize = 10;

/// Runs one shim call with an error buffer; `what` names the step in the error.
fn checked(what: &str, call: impl FnOnce(*mut c_char, usize) -> c_int) -> Result<()> {
    let mut err = [0 as c_char; 512];
    if call(err.as_mut_ptr(), err.len()) == 0 {
        return Ok(());
    }
    // SAFETY: the shim NUL-terminates what it writes, and the buffer starts zeroed.
    let message = unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy().into_owned();
    Err(Error::InvalidArgument(format!("OpenCV {what}: {message}")))
}

/// Seeds OpenCV's per-thread generator (LMedS and RANSAC draw their samples from it).
pub fn set_rng_seed(seed: i32) -> Result<()> {
    // SAFETY: the error buffer is valid for its length.
    checked("seeding", |err, len| unsafe { rmn_set_rng_seed(seed, err, len) })
}

/// Matched points of two images, x and y interleaved, `first[2i..2i+2]` ↔ `second[2i..2i+2]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Matches {
    pub first: Vec<f64>,
    pub second: Vec<f64>,
}

impl Matches {
    pub fn len(&self) -> usize {
        self.first.len() / 2
    }

    /// The i-th match as ((x1, y1), (x2, y2)).
    pub fn pair(&self, i: usize) -> ((f64, f64), (f64, f64)) {
        ((self.first[2 * i], self.first[2 * i + 1]), (self.second[2 * i], self.second[2 * i + 1]))
    }
}

/// The shim's view of an image (borrowing its pixels).
fn raw_image(image: &image::GrayImage) -> Result<RawImage> {
    let to = |v: u32| c_int::try_from(v).map_err(|_| Error::InvalidArgument(format!("an image side of {v} pixels")));
    Ok(RawImage { pixels: image.as_ptr(), width: to(image.width())?, height: to(image.height())? })
}

/// The shim's view of the matches (borrowing them).
fn raw_points(matches: &Matches) -> RawPoints {
    RawPoints { first: matches.first.as_ptr(), second: matches.second.as_ptr(), n: matches.len() }
}

/// SIFT (OpenCV's defaults) on both images, brute-force L2 2-NN matching, Lowe's ratio test.
pub fn sift_ratio_matches(image1: &image::GrayImage, image2: &image::GrayImage, ratio: f64) -> Result<Matches> {
    let (a, b) = (raw_image(image1)?, raw_image(image2)?);
    let mut raw: *mut RawMatches = std::ptr::null_mut();
    // SAFETY: the pixel slices hold width·height bytes each and outlive the call; the shim
    // only reads them.
    let status =
        checked("SIFT matching", |err, len| unsafe { rmn_sift_ratio_matches(&a, &b, ratio, &mut raw, err, len) });
    if raw.is_null() {
        status?;
        return Err(Error::InvalidArgument("OpenCV SIFT matching returned nothing".into()));
    }
    // SAFETY: `raw` is the shim's live object until freed below; its arrays hold 2·len values.
    let matches = unsafe {
        let n = rmn_matches_len(raw);
        let copy = |p: *const f64| if n == 0 { Vec::new() } else { std::slice::from_raw_parts(p, 2 * n).to_vec() };
        let m = Matches { first: copy(rmn_matches_first(raw)), second: copy(rmn_matches_second(raw)) };
        rmn_matches_free(raw);
        m
    };
    status.map(|()| matches)
}

/// `findEssentialMat(first, second, K, method, probability, threshold, max_iters)`: the
/// candidates (row-major) and the estimator's inlier mask.
pub fn find_essential(
    matches: &Matches,
    intrinsics: &[f64; 9],
    method: c_int,
    probability: f64,
    threshold: f64,
    max_iters: c_int,
) -> Result<(Vec<[f64; 9]>, Vec<u8>)> {
    let n = matches.len();
    let mut essentials = vec![0.0; 9 * MAX_ESSENTIALS];
    let (mut count, mut mask) = (0usize, vec![0u8; n]);
    let robust = RawRobust { method, probability, threshold, max_iters };
    let out = RawEssentials {
        essentials: essentials.as_mut_ptr(),
        capacity: MAX_ESSENTIALS,
        count: &mut count,
        mask: mask.as_mut_ptr(),
    };
    // SAFETY: every pointer is valid for the lengths passed (n points, 10 candidates, n bytes).
    checked("essential matrix", |err, len| unsafe {
        rmn_find_essential(&raw_points(matches), intrinsics.as_ptr(), &robust, &out, err, len)
    })?;
    let candidates = essentials.chunks_exact(9).take(count).map(|c| c.try_into().expect("chunks of 9")).collect();
    Ok((candidates, mask))
}

/// `recoverPose(E, first, second, K, R, t, mask)`: the rotation (row-major), the translation
/// and how many of the masked matches lie in front of both cameras.
pub fn recover_pose(
    essential: &[f64; 9],
    matches: &Matches,
    intrinsics: &[f64; 9],
    mask: &mut [u8],
) -> Result<([f64; 9], [f64; 3], usize)> {
    let n = matches.len();
    if mask.len() != n {
        return Err(Error::InvalidArgument(format!("recoverPose: a mask of {} for {n} matches", mask.len())));
    }
    let (mut rotation, mut translation, mut good) = ([0.0; 9], [0.0; 3], 0 as c_int);
    let out = RawPose { rotation: rotation.as_mut_ptr(), translation: translation.as_mut_ptr(), good: &mut good };
    // SAFETY: every pointer is valid for the lengths passed (n points, n mask bytes, 9 + 3 outputs).
    checked("recovering the pose", |err, len| unsafe {
        rmn_recover_pose(
            essential.as_ptr(),
            &raw_points(matches),
            intrinsics.as_ptr(),
            mask.as_mut_ptr(),
            &out,
            err,
            len,
        )
    })?;
    Ok((rotation, translation, good.max(0) as usize))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_opencv_exception_comes_back_as_an_error_naming_the_step() {
        // A negative image side: cv::Mat's constructor asserts, which OpenCV throws as an
        // exception the shim must catch and hand back (an uncaught one aborts the process).
        let pixels = [0u8; 16];
        let bad = RawImage { pixels: pixels.as_ptr(), width: 4, height: -1 };
        let good = RawImage { pixels: pixels.as_ptr(), width: 4, height: 4 };
        let mut raw: *mut RawMatches = std::ptr::null_mut();
        let e = checked("SIFT matching", |err, len| unsafe {
            rmn_sift_ratio_matches(&bad, &good, 0.8, &mut raw, err, len)
        })
        .unwrap_err()
        .to_string();
        assert!(raw.is_null(), "nothing is handed out when the call failed");
        assert!(e.contains("OpenCV SIFT matching: OpenCV(") && e.contains("Assertion failed"), "{e}");
    }

    #[test]
    fn fewer_matches_than_the_solver_needs_give_no_essential_matrix() {
        let matches = Matches { first: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], second: vec![1.5, 2.0, 3.5, 4.0, 5.5, 6.0] };
        let k = [100.0, 0.0, 50.0, 0.0, 100.0, 40.0, 0.0, 0.0, 1.0];
        let (candidates, mask) = find_essential(&matches, &k, LMEDS, 0.999, 1.0, 1000).unwrap();
        assert!(candidates.is_empty());
        assert_eq!(mask.len(), 3);
        assert!(recover_pose(&[0.0; 9], &matches, &k, &mut [1u8; 2]).unwrap_err().to_string().contains("a mask of 2"));
    }

    #[test]
    fn matches_of_blank_images_are_none_and_the_images_are_only_read() {
        let blank = image::GrayImage::from_pixel(64, 48, image::Luma([128]));
        let copy = blank.clone();
        assert_eq!(sift_ratio_matches(&blank, &copy, 0.8).unwrap(), Matches::default());
        assert_eq!(blank, copy);
    }
}
