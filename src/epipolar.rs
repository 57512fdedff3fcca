//! The epipolar-line figure (the paper's Fig. 2): keypoints detected in image 1 (Harris
//! corners), and their epipolar lines in image 2 from the ground-truth relative pose, from
//! the classical SIFT + LMedS estimate and from the model's prediction, with
//! F = K⁻ᵀ\[t\]ₓRK⁻¹ and the paper's approximate intrinsics (FOV 61.9°, principal point at the
//! centre), drawn in matching colours side by side under a caption each. No wgpu here.

use std::path::Path;

use glam::DVec3;
use image::{Rgb, RgbImage};

use crate::error::{Error, Result};
use crate::pose::{self, RelPose, CAMBRIDGE_FOV_DEG};

/// Up to `count` Harris corners of an RGB image, strongest first, at least `spacing` px apart.
pub fn harris_corners(img: &RgbImage, count: usize, spacing: f64) -> Vec<(f64, f64)> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let gray: Vec<f64> =
        img.pixels().map(|p| (0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64) / 255.0).collect();
    let at = |x: usize, y: usize| gray[y * w + x];
    let mut response = vec![0.0f64; w * h];
    let r = 2usize;
    for y in r + 1..h.saturating_sub(r + 1) {
        for x in r + 1..w.saturating_sub(r + 1) {
            let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
            for v in y - r..=y + r {
                for u in x - r..=x + r {
                    let gx = at(u + 1, v) - at(u - 1, v);
                    let gy = at(u, v + 1) - at(u, v - 1);
                    sxx += gx * gx;
                    syy += gy * gy;
                    sxy += gx * gy;
                }
            }
            response[y * w + x] = sxx * syy - sxy * sxy - 0.05 * (sxx + syy).powi(2);
        }
    }
    let mut idx: Vec<usize> = (0..w * h).filter(|&i| response[i] > 1e-4).collect();
    idx.sort_by(|&a, &b| response[b].total_cmp(&response[a]));
    let mut picked: Vec<(f64, f64)> = Vec::new();
    for i in idx {
        let p = ((i % w) as f64, (i / w) as f64);
        if picked.iter().all(|q| (q.0 - p.0).hypot(q.1 - p.1) >= spacing) {
            picked.push(p);
            if picked.len() == count {
                break;
            }
        }
    }
    picked
}

/// A distinct colour per keypoint.
fn palette(i: usize) -> Rgb<u8> {
    const C: [[u8; 3]; 10] = [
        [230, 25, 75],
        [60, 180, 75],
        [255, 225, 25],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
        [250, 190, 212],
    ];
    Rgb(C[i % C.len()])
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// Panels are drawn at least this wide (small images scaled up by a whole factor), so the
/// lines and dots can be seen.
pub const MIN_PANEL_WIDTH: u32 = 480;

/// The whole factor a `width`-pixel image is scaled up by in the figure.
pub fn panel_scale(width: u32) -> u32 {
    MIN_PANEL_WIDTH.div_ceil(width.max(1)).max(1)
}

/// What the figure's legend says.
pub const LEGEND: &str = "Dots: corners of image 1. Lines: each corner's epipolar line in image 2, same colour, from the panel's relative pose.";

/// Draws the line a·x + b·y + c = 0 across the image, 2 px wide.
fn draw_line(img: &mut RgbImage, l: DVec3, c: Rgb<u8>) {
    let (w, h) = (img.width() as f64, img.height() as f64);
    if l.x.abs() < 1e-12 && l.y.abs() < 1e-12 {
        return;
    }
    if l.y.abs() > l.x.abs() {
        for x in 0..w as i64 {
            let y = -(l.x * x as f64 + l.z) / l.y;
            if y > -1.0 && y < h + 1.0 {
                put(img, x, y.round() as i64, c);
                put(img, x, y.round() as i64 + 1, c);
            }
        }
    } else {
        for y in 0..h as i64 {
            let x = -(l.y * y as f64 + l.z) / l.x;
            if x > -1.0 && x < w + 1.0 {
                put(img, x.round() as i64, y, c);
                put(img, x.round() as i64 + 1, y, c);
            }
        }
    }
}

fn draw_dot(img: &mut RgbImage, p: (f64, f64), c: Rgb<u8>, radius: i64) {
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            if dx * dx + dy * dy <= radius * radius {
                put(img, p.0.round() as i64 + dx, p.1.round() as i64 + dy, c);
            }
        }
    }
}

/// Image 2 with the epipolar lines of `corners` under `rel`, or dimmed without lines when
/// there is no pose to draw.
/// `image2` is the scaled-up image (`scale` × the size `k` and `corners` refer to).
fn lines_panel(
    image2: &RgbImage,
    corners: &[(f64, f64)],
    rel: Option<&RelPose>,
    k: &glam::DMat3,
    scale: f64,
) -> RgbImage {
    let mut panel = image2.clone();
    match rel {
        Some(rel) => {
            let f = pose::fundamental(rel, k, k);
            for (i, &p) in corners.iter().enumerate() {
                // The line in the scaled pixels x' = s·(x + ½) − ½: a·x' + b·y' + s·c + (a + b)(1 − s)/2 = 0.
                let l = f * DVec3::new(p.0, p.1, 1.0);
                let c = l.z * scale + (l.x + l.y) * (1.0 - scale) / 2.0;
                draw_line(&mut panel, DVec3::new(l.x, l.y, c), palette(i));
            }
        }
        None => panel.pixels_mut().for_each(|p| p.0 = p.0.map(|v| 128 + v / 2)),
    }
    panel
}

/// The classical estimate for the figure's third panel: its pose, or why there is none
/// (the pair was not solved, or the build has no baseline).
pub type ClassicalPanel<'a> = std::result::Result<&'a RelPose, &'a str>;

/// Writes the four-panel figure: image 1 with keypoints | image 2 with epipolar lines from
/// the ground truth | from SIFT + LMedS | from the model. Returns the keypoints used.
pub fn figure(
    path: &Path,
    image1: &Path,
    image2: &Path,
    truth: &RelPose,
    classical: ClassicalPanel,
    predicted: &RelPose,
    keypoints: usize,
) -> Result<Vec<(f64, f64)>> {
    let (a, b) = (crate::classical::read_rgb(image1)?, crate::classical::read_rgb(image2)?);
    if a.dimensions() != b.dimensions() {
        return Err(Error::InvalidArgument(format!("{} and {} differ in size", image1.display(), image2.display())));
    }
    let (w, h) = a.dimensions();
    let k = pose::intrinsics(w as f64, h as f64, CAMBRIDGE_FOV_DEG);
    let corners = harris_corners(&a, keypoints, (w.min(h) as f64 / 10.0).max(6.0));
    let s = panel_scale(w);
    let up = |img: &RgbImage| image::imageops::resize(img, w * s, h * s, image::imageops::FilterType::Triangle);
    let (sf, b_up) = (s as f64, up(&b));
    let mut left = up(&a);
    for (i, &p) in corners.iter().enumerate() {
        // Pixel centres: x' + ½ = s·(x + ½).
        draw_dot(&mut left, (sf * (p.0 + 0.5) - 0.5, sf * (p.1 + 0.5) - 0.5), palette(i), 2 + s as i64);
    }
    let classical_caption = match &classical {
        Ok(_) => "SIFT + LMedS".to_string(),
        Err(why) => format!("SIFT + LMedS: {why}"),
    };
    let panels = [
        ("image 1: keypoints".to_string(), left),
        ("ground truth".to_string(), lines_panel(&b_up, &corners, Some(truth), &k, sf)),
        (classical_caption, lines_panel(&b_up, &corners, classical.ok(), &k, sf)),
        ("model".to_string(), lines_panel(&b_up, &corners, Some(predicted), &k, sf)),
    ];
    crate::plots::save_png(path, &crate::plots::grid(&panels, 2, LEGEND)?)?;
    Ok(corners)
}
