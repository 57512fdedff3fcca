//! COLMAP import (the paper's Section 4.4): read a sparse model (text `cameras.txt` /
//! `images.txt`, or COLMAP's default binary `cameras.bin` / `images.bin`), order the images
//! by name (time), re-reference every pose to the first frame (first camera = identity at
//! the origin), apply a metric scale, and write a Cambridge-format scene with
//! consecutive-frame pairs.
//!
//! COLMAP stores world-to-camera (qw, qx, qy, qz, tx, ty, tz): X_cam = R·X + t, so the camera
//! centre is c = −Rᵀt. The paper's equations for this step drop a sign and mix centres with
//! translations; the consistent version is: with the first camera (R₁, c₁) as the new
//! world, X' = R₁(X − c₁), each camera becomes R'ᵢ = Rᵢ·R₁ᵀ and c'ᵢ = s·R₁(cᵢ − c₁). Relative
//! poses between frames are unchanged by this (up to the scale s of the translations).

use std::path::{Path, PathBuf};

use glam::DVec3;

use crate::data::cambridge::{write_labels, Frame};
use crate::data::pairs::{write_plain, Pair};
use crate::error::{Error, Result};
use crate::pose::{quat_wxyz, CameraPose};

/// One registered image of a COLMAP model.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    pub name: String,
    pub camera_id: u32,
    /// World-to-camera pose as COLMAP stores it, converted to centre + rotation.
    pub pose: CameraPose,
}

/// A camera of the model (only its size is used here).
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: u32,
    pub model: String,
    pub width: u64,
    pub height: u64,
    pub params: Vec<f64>,
}

fn colmap_pose(q: [f64; 4], t: [f64; 3]) -> std::result::Result<CameraPose, String> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(n > 1e-9 && n.is_finite()) || t.iter().any(|v| !v.is_finite()) {
        return Err(format!("invalid pose q = {q:?}, t = {t:?}"));
    }
    let rotation = quat_wxyz(q[0], q[1], q[2], q[3]).normalize();
    let centre = -(rotation.conjugate() * DVec3::from(t));
    // Finite but huge translations (|t| near f64::MAX) overflow when rotated.
    if !centre.is_finite() || !rotation.is_finite() {
        return Err(format!("pose out of range: q = {q:?}, t = {t:?} gives the centre {centre:?}"));
    }
    Ok(CameraPose::new(centre, rotation))
}

fn fmt_err(path: &Path, line: usize, msg: impl std::fmt::Display) -> Error {
    Error::Format { path: path.to_path_buf(), message: format!("line {line}: {msg}") }
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })
}

/// `images.txt`: two lines per image (the pose line, then the 2-D points, which are skipped).
pub fn read_images_text(path: &Path) -> Result<Vec<ColmapImage>> {
    parse_images_text(path, &read_text(path)?)
}

/// Parses the text of an `images.txt`; `path` names it in errors.
pub fn parse_images_text(path: &Path, text: &str) -> Result<Vec<ColmapImage>> {
    let lines: Vec<(usize, &str)> = text.lines().enumerate().filter(|(_, l)| !l.starts_with('#')).collect();
    let mut images = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let (n, line) = lines[i];
        if line.trim().is_empty() {
            i += 1;
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 10 {
            return Err(fmt_err(
                path,
                n + 1,
                format!("expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, found {} fields", f.len()),
            ));
        }
        let num = |s: &str| s.parse::<f64>().map_err(|_| fmt_err(path, n + 1, format!("{s:?} is not a number")));
        let q = [num(f[1])?, num(f[2])?, num(f[3])?, num(f[4])?];
        let t = [num(f[5])?, num(f[6])?, num(f[7])?];
        let camera_id =
            f[8].parse().map_err(|_| fmt_err(path, n + 1, format!("camera id {:?} is not an integer", f[8])))?;
        let name = f[9..].join(" ");
        crate::data::cambridge::check_relative(&name).map_err(|m| fmt_err(path, n + 1, m))?;
        images.push(ColmapImage { name, camera_id, pose: colmap_pose(q, t).map_err(|m| fmt_err(path, n + 1, m))? });
        i += 2; // the 2-D points line follows (possibly empty)
    }
    if images.is_empty() {
        return Err(Error::Format { path: path.to_path_buf(), message: "no registered images".into() });
    }
    Ok(images)
}

/// `cameras.txt`: CAMERA_ID MODEL WIDTH HEIGHT PARAMS...
pub fn read_cameras_text(path: &Path) -> Result<Vec<ColmapCamera>> {
    parse_cameras_text(path, &read_text(path)?)
}

/// Parses the text of a `cameras.txt`; `path` names it in errors.
pub fn parse_cameras_text(path: &Path, text: &str) -> Result<Vec<ColmapCamera>> {
    let mut cams = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 5 {
            return Err(fmt_err(
                path,
                n + 1,
                format!("expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS..., found {} fields", f.len()),
            ));
        }
        let int = |s: &str| s.parse::<u64>().map_err(|_| fmt_err(path, n + 1, format!("{s:?} is not an integer")));
        let params = f[4..]
            .iter()
            .map(|s| s.parse::<f64>().map_err(|_| fmt_err(path, n + 1, format!("{s:?} is not a number"))))
            .collect::<Result<Vec<_>>>()?;
        cams.push(ColmapCamera {
            id: int(f[0])? as u32,
            model: f[1].to_string(),
            width: int(f[2])?,
            height: int(f[3])?,
            params,
        });
    }
    Ok(cams)
}

/// A little-endian reader over a binary file that names the file and offset in its errors.
struct Bin<'a> {
    path: &'a Path,
    data: &'a [u8],
    pos: usize,
}

impl<'a> Bin<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        if self.pos + n > self.data.len() {
            return Err(Error::Format {
                path: self.path.to_path_buf(),
                message: format!(
                    "truncated at byte {} reading {what} ({} bytes needed, file has {})",
                    self.pos,
                    n,
                    self.data.len()
                ),
            });
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u64(&mut self, what: &str) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().unwrap()))
    }
    fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn f64(&mut self, what: &str) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take(8, what)?.try_into().unwrap()))
    }
    fn cstring(&mut self, what: &str) -> Result<String> {
        let end = self.data[self.pos..].iter().position(|&b| b == 0).ok_or_else(|| Error::Format {
            path: self.path.to_path_buf(),
            message: format!("unterminated {what} at byte {}", self.pos),
        })?;
        let s = String::from_utf8_lossy(&self.data[self.pos..self.pos + end]).into_owned();
        self.pos += end + 1;
        Ok(s)
    }
    /// Refuses counts that cannot fit in the rest of the file (a corrupt header).
    fn count(&mut self, what: &str, min_bytes_each: usize) -> Result<usize> {
        let n = self.u64(what)?;
        let left = (self.data.len() - self.pos) as u64;
        if n.saturating_mul(min_bytes_each as u64) > left {
            return Err(Error::Format {
                path: self.path.to_path_buf(),
                message: format!("{what} = {n} does not fit in the remaining {left} bytes"),
            });
        }
        Ok(n as usize)
    }
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })
}

/// `images.bin` (COLMAP's default output).
pub fn read_images_binary(path: &Path) -> Result<Vec<ColmapImage>> {
    parse_images_binary(path, &read_bytes(path)?)
}

/// Parses the bytes of an `images.bin`; `path` names it in errors.
pub fn parse_images_binary(path: &Path, data: &[u8]) -> Result<Vec<ColmapImage>> {
    let mut b = Bin { path, data, pos: 0 };
    let n = b.count("number of images", 64)?;
    let mut images = Vec::with_capacity(n);
    for _ in 0..n {
        let _id = b.i32("image id")?;
        let q = [b.f64("qw")?, b.f64("qx")?, b.f64("qy")?, b.f64("qz")?];
        let t = [b.f64("tx")?, b.f64("ty")?, b.f64("tz")?];
        let camera_id = b.i32("camera id")? as u32;
        let name = b.cstring("image name")?;
        crate::data::cambridge::check_relative(&name)
            .map_err(|m| Error::Format { path: path.to_path_buf(), message: m })?;
        let points = b.count("number of 2-D points", 24)?;
        b.take(points * 24, "2-D points")?;
        let pose = colmap_pose(q, t)
            .map_err(|m| Error::Format { path: path.to_path_buf(), message: format!("image {name}: {m}") })?;
        images.push(ColmapImage { name, camera_id, pose });
    }
    if b.pos != data.len() {
        return Err(Error::Format {
            path: path.to_path_buf(),
            message: format!("{} unexpected bytes after the last image", data.len() - b.pos),
        });
    }
    Ok(images)
}

/// Parameters per COLMAP camera model id.
fn model_params(model: i32) -> Option<(&'static str, usize)> {
    Some(match model {
        0 => ("SIMPLE_PINHOLE", 3),
        1 => ("PINHOLE", 4),
        2 => ("SIMPLE_RADIAL", 4),
        3 => ("RADIAL", 5),
        4 => ("OPENCV", 8),
        5 => ("OPENCV_FISHEYE", 8),
        6 => ("FULL_OPENCV", 12),
        7 => ("FOV", 5),
        8 => ("SIMPLE_RADIAL_FISHEYE", 4),
        9 => ("RADIAL_FISHEYE", 5),
        10 => ("THIN_PRISM_FISHEYE", 12),
        _ => return None,
    })
}

/// `cameras.bin`.
pub fn read_cameras_binary(path: &Path) -> Result<Vec<ColmapCamera>> {
    parse_cameras_binary(path, &read_bytes(path)?)
}

/// Parses the bytes of a `cameras.bin`; `path` names it in errors.
pub fn parse_cameras_binary(path: &Path, data: &[u8]) -> Result<Vec<ColmapCamera>> {
    let mut b = Bin { path, data, pos: 0 };
    let n = b.count("number of cameras", 24)?;
    let mut cams = Vec::with_capacity(n);
    for _ in 0..n {
        let id = b.i32("camera id")? as u32;
        let model_id = b.i32("camera model")?;
        let (model, np) = model_params(model_id).ok_or_else(|| Error::Format {
            path: path.to_path_buf(),
            message: format!("unknown camera model id {model_id}"),
        })?;
        let width = b.u64("width")?;
        let height = b.u64("height")?;
        let params = (0..np).map(|_| b.f64("camera parameter")).collect::<Result<Vec<_>>>()?;
        cams.push(ColmapCamera { id, model: model.to_string(), width, height, params });
    }
    if b.pos != data.len() {
        return Err(Error::Format {
            path: path.to_path_buf(),
            message: format!("{} unexpected bytes after the last camera", data.len() - b.pos),
        });
    }
    Ok(cams)
}

/// Reads a model folder: text files when present, else the binary ones.
pub fn read_model(dir: &Path) -> Result<(Vec<ColmapCamera>, Vec<ColmapImage>)> {
    if dir.join("images.txt").is_file() {
        Ok((read_cameras_text(&dir.join("cameras.txt"))?, read_images_text(&dir.join("images.txt"))?))
    } else if dir.join("images.bin").is_file() {
        Ok((read_cameras_binary(&dir.join("cameras.bin"))?, read_images_binary(&dir.join("images.bin"))?))
    } else {
        Err(Error::Format {
            path: dir.to_path_buf(),
            message: "no COLMAP model here (expected images.txt + cameras.txt or images.bin + cameras.bin)".into(),
        })
    }
}

/// How to give the model a metric scale.
#[derive(Clone, Debug, PartialEq)]
pub enum Scale {
    /// Multiply all translations by this factor; `units` names the result ("m", or "colmap"
    /// for the reconstruction's own arbitrary units).
    Factor { factor: f64, units: String },
    /// The distance in metres between the centres of two named images.
    KnownDistance { first: String, second: String, metres: f64 },
}

/// Sorts by name and re-references to the first frame with the scale applied.
pub fn rereference(mut images: Vec<ColmapImage>, scale: &Scale) -> Result<(Vec<ColmapImage>, String)> {
    images.sort_by(|a, b| a.name.cmp(&b.name));
    let (factor, units) = match scale {
        Scale::Factor { factor, units } => (*factor, units.clone()),
        Scale::KnownDistance { first, second, metres } => {
            let find = |n: &str| {
                images
                    .iter()
                    .find(|i| i.name == *n)
                    .map(|i| i.pose.centre)
                    .ok_or_else(|| Error::InvalidArgument(format!("image {n} is not in the model")))
            };
            let d = (find(first)? - find(second)?).length();
            if d <= 1e-12 {
                return Err(Error::InvalidArgument(format!(
                    "{first} and {second} have the same centre; pick two images apart"
                )));
            }
            (metres / d, "m".to_string())
        }
    };
    if !(factor > 0.0 && factor.is_finite()) {
        return Err(Error::InvalidArgument(format!("scale factor {factor} must be positive")));
    }
    let head = images.first().ok_or_else(|| Error::InvalidArgument("the model has no images".into()))?;
    let (first, first_name) = (head.pose, head.name.clone());
    let mut out = Vec::with_capacity(images.len());
    for im in images {
        let rotation = im.pose.rotation * first.rotation.conjugate();
        let centre = first.rotation * (im.pose.centre - first.centre) * factor;
        // Finite centres far apart, or a tiny known distance, can overflow once scaled.
        if !centre.is_finite() {
            return Err(Error::InvalidArgument(format!(
                "image {}: its centre relative to {} times the scale {factor} is not a finite number",
                im.name, first_name
            )));
        }
        out.push(ColmapImage { pose: CameraPose::new(centre, rotation), ..im });
    }
    Ok((out, units))
}

/// What an import wrote.
pub struct ImportSummary {
    pub train_frames: usize,
    pub test_frames: usize,
    pub units: String,
}

/// Writes the imported model as a Cambridge-format scene under `out` (images copied into
/// `seq1/`), the frames from index `test_start` on (in name order) as the test split, and
/// consecutive-frame pairs of each split (`train_pairs.txt`, `test_pairs.txt`).
pub fn write_scene(
    images: &[ColmapImage],
    image_dir: &Path,
    out: &Path,
    test_start: usize,
    units: &str,
) -> Result<ImportSummary> {
    if test_start == 0 || test_start >= images.len() {
        return Err(Error::InvalidArgument(format!(
            "the test split must start after the first and before the last of {} frames",
            images.len()
        )));
    }
    let seq = out.join("seq1");
    std::fs::create_dir_all(&seq).map_err(|source| Error::Io { path: seq.clone(), source })?;
    let mut frames = Vec::with_capacity(images.len());
    for im in images {
        let src: PathBuf = image_dir.join(&im.name);
        let flat = im.name.replace('/', "_");
        let dst = seq.join(&flat);
        std::fs::copy(&src, &dst).map_err(|source| Error::Io { path: src.clone(), source })?;
        frames.push(Frame { name: format!("seq1/{flat}"), sequence: "seq1".into(), pose: im.pose });
    }
    let (train, test) = frames.split_at(test_start);
    write_labels(&out.join("dataset_train.txt"), train)?;
    write_labels(&out.join("dataset_test.txt"), test)?;
    let consecutive = |n: usize| (1..n).map(|i| Pair { first: i - 1, second: i }).collect::<Vec<_>>();
    write_plain(&out.join("train_pairs.txt"), train, &consecutive(train.len()))?;
    write_plain(&out.join("test_pairs.txt"), test, &consecutive(test.len()))?;
    crate::fs::write_atomically(&out.join("units.txt"), format!("{units}\n").as_bytes())?;
    Ok(ImportSummary { train_frames: train.len(), test_frames: test.len(), units: units.to_string() })
}

/// Where the test images start when the last `test_fraction` of `images` registered images
/// (in name order) are held out: at least one training and one test image.
pub fn test_split_start(images: usize, test_fraction: f64) -> Result<usize> {
    if !(test_fraction > 0.0 && test_fraction < 1.0) {
        return Err(Error::InvalidArgument(format!("the test fraction must be between 0 and 1 (got {test_fraction})")));
    }
    if images < 2 {
        return Err(Error::InvalidArgument(format!(
            "the model has {images} registered image(s); a scene needs at least 2 (one to train on, one to test)"
        )));
    }
    Ok(((images as f64) * (1.0 - test_fraction)).round().clamp(1.0, images as f64 - 1.0) as usize)
}
