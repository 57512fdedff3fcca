//! Image pipeline: decode PNG/JPEG, resize to a target height keeping the aspect ratio
//! (antialiased like torchvision's `Resize` on PIL images: a triangle filter widened by the
//! downscale factor), ImageNet normalisation, NCHW f32 for upload.

use std::path::Path;

use crate::error::{Error, Result};

pub use crate::preprocess::{resized_width, IMAGENET_MEAN, IMAGENET_STD, MIN_SIDE};

/// A decoded, resized and normalised image: CHW f32.
#[derive(Clone, Debug, PartialEq)]
pub struct PreparedImage {
    pub width: usize,
    pub height: usize,
    /// 3 × height × width, channel-major (R, G, B planes), ImageNet-normalised.
    pub data: Vec<f32>,
}

/// PIL's resampling coefficients for one axis: (first source index, weights) per output.
fn coefficients(input: usize, output: usize) -> Vec<(usize, Vec<f32>)> {
    let scale = input as f64 / output as f64;
    let filter_scale = scale.max(1.0);
    let support = filter_scale; // the triangle (bilinear) filter has support 1
    (0..output)
        .map(|o| {
            let center = (o as f64 + 0.5) * scale;
            let lo = ((center - support + 0.5).floor().max(0.0)) as usize;
            let hi = ((center + support + 0.5).floor() as usize).min(input);
            let mut w: Vec<f64> = (lo..hi)
                .map(|j| {
                    let x = (j as f64 - center + 0.5) / filter_scale;
                    (1.0 - x.abs()).max(0.0)
                })
                .collect();
            let sum: f64 = w.iter().sum();
            if sum > 0.0 {
                w.iter_mut().for_each(|v| *v /= sum);
            }
            (lo, w.into_iter().map(|v| v as f32).collect())
        })
        .collect()
}

/// Resizes an interleaved RGB f32 image (values in [0, 1]) separably: rows, then columns.
pub fn resize_rgb(src: &[f32], width: usize, height: usize, out_w: usize, out_h: usize) -> Vec<f32> {
    if out_w == width && out_h == height {
        return src.to_vec();
    }
    let cx = coefficients(width, out_w);
    let mut tmp = vec![0.0f32; out_w * height * 3];
    for y in 0..height {
        for (ox, (lo, w)) in cx.iter().enumerate() {
            let mut acc = [0.0f32; 3];
            for (k, wk) in w.iter().enumerate() {
                let p = (y * width + lo + k) * 3;
                for c in 0..3 {
                    acc[c] += wk * src[p + c];
                }
            }
            tmp[(y * out_w + ox) * 3..(y * out_w + ox) * 3 + 3].copy_from_slice(&acc);
        }
    }
    let cy = coefficients(height, out_h);
    let mut out = vec![0.0f32; out_w * out_h * 3];
    for (oy, (lo, w)) in cy.iter().enumerate() {
        for x in 0..out_w {
            let mut acc = [0.0f32; 3];
            for (k, wk) in w.iter().enumerate() {
                let p = ((lo + k) * out_w + x) * 3;
                for c in 0..3 {
                    acc[c] += wk * tmp[p + c];
                }
            }
            out[(oy * out_w + x) * 3..(oy * out_w + x) * 3 + 3].copy_from_slice(&acc);
        }
    }
    out
}

/// Interleaved RGB in [0, 1] → normalised CHW planes.
pub fn normalize_to_chw(rgb: &[f32], width: usize, height: usize) -> Vec<f32> {
    let plane = width * height;
    let mut out = vec![0.0f32; 3 * plane];
    for i in 0..plane {
        for c in 0..3 {
            out[c * plane + i] = (rgb[i * 3 + c] - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    out
}

/// Decodes an image file into interleaved RGB in [0, 1] with its size.
pub fn decode(path: &Path) -> Result<(Vec<f32>, usize, usize)> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    let img = image::load_from_memory(&bytes)
        .map_err(|e| Error::Format {
            path: path.to_path_buf(),
            message: format!("not a readable PNG or JPEG image: {e}"),
        })?
        .to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w < MIN_SIDE || h < MIN_SIDE {
        return Err(Error::Format {
            path: path.to_path_buf(),
            message: format!("image is {w}×{h}; the model needs at least {MIN_SIDE}×{MIN_SIDE}"),
        });
    }
    Ok((img.into_raw().into_iter().map(|v| v as f32 / 255.0).collect(), w, h))
}

/// Decodes, resizes to `target_height` (no resize when equal) and normalises one image.
pub fn load(path: &Path, target_height: usize) -> Result<PreparedImage> {
    let (rgb, w, h) = decode(path)?;
    prepare(&rgb, w, h, target_height).map_err(|e| match e {
        Error::InvalidArgument(m) => Error::Format { path: path.to_path_buf(), message: m },
        other => other,
    })
}

/// Resizes and normalises interleaved RGB in [0, 1].
pub fn prepare(rgb: &[f32], width: usize, height: usize, target_height: usize) -> Result<PreparedImage> {
    if target_height < MIN_SIDE {
        return Err(Error::InvalidArgument(format!(
            "input height {target_height} is below the model's minimum of {MIN_SIDE}"
        )));
    }
    let out_w = resized_width(width, height, target_height);
    if out_w < MIN_SIDE {
        return Err(Error::InvalidArgument(format!(
            "{width}×{height} resized to height {target_height} is {out_w} wide, below {MIN_SIDE}"
        )));
    }
    let resized = resize_rgb(rgb, width, height, out_w, target_height);
    Ok(PreparedImage { width: out_w, height: target_height, data: normalize_to_chw(&resized, out_w, target_height) })
}

/// Stacks same-size images into one NCHW buffer.
pub fn batch(images: &[&PreparedImage]) -> Result<(Vec<f32>, [usize; 4])> {
    let first = images.first().ok_or_else(|| Error::InvalidArgument("an empty image batch".into()))?;
    let mut data = Vec::with_capacity(images.len() * first.data.len());
    for im in images {
        if (im.width, im.height) != (first.width, first.height) {
            return Err(Error::InvalidArgument(format!(
                "images of different sizes in one batch: {}×{} and {}×{}",
                first.width, first.height, im.width, im.height
            )));
        }
        data.extend_from_slice(&im.data);
    }
    Ok((data, [images.len(), 3, first.height, first.width]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resize_keeps_constant_images_and_sizes() {
        let (w, h) = (1920 / 8, 1080 / 8);
        let rgb = vec![0.25f32; w * h * 3];
        assert_eq!(resized_width(1920, 1080, 270), 480);
        let out = resize_rgb(&rgb, w, h, 60, 34);
        assert_eq!(out.len(), 60 * 34 * 3);
        assert!(out.iter().all(|v| (v - 0.25).abs() < 1e-6));
    }

    #[test]
    fn downscale_by_two_averages_neighbours() {
        // A row 0, 1, 0, 1, ... downscaled by 2 with PIL's antialiased bilinear filter
        // (support 2, weights 1/8, 3/8, 3/8, 1/8) is 0.5 everywhere inside.
        let (w, h) = (16, 2);
        let rgb: Vec<f32> = (0..w * h).flat_map(|i| [((i % w) % 2) as f32; 3]).collect();
        let out = resize_rgb(&rgb, w, h, 8, 2);
        for x in 1..7 {
            assert!((out[x * 3] - 0.5).abs() < 1e-6, "{x}: {}", out[x * 3]);
        }
    }

    #[test]
    fn normalisation_uses_imagenet_statistics() {
        let chw = normalize_to_chw(&[0.485, 0.456, 0.406], 1, 1);
        assert!(chw.iter().all(|v| v.abs() < 1e-6));
    }
}
