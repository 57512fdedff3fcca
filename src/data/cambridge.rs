//! Cambridge Landmarks scene folders: `dataset_train.txt`, `dataset_test.txt` (three header
//! lines, then `seqN/frameXXXXX.png X Y Z W P Q R`: camera centre, then the world-to-camera
//! quaternion w first) and the images they name. Any scene in that format works, including
//! the built-in synthetic one and COLMAP imports.

use std::collections::HashSet;
use std::path::{Component, Path, PathBuf};

use glam::DVec3;

use crate::error::{Error, Result};
use crate::pose::{quat_wxyz, CameraPose};

/// Quaternions whose norm is within this fraction of 1 are normalised (with one warning
/// that counts them: St Mary's Church has norms up to 1.045); beyond it the line is an error.
pub const QUATERNION_TOLERANCE: f64 = 0.05;

/// One labelled image.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Path relative to the scene folder, as written in the file (`seq1/frame00001.png`).
    pub name: String,
    /// The sequence (first path component, e.g. `seq1`).
    pub sequence: String,
    pub pose: CameraPose,
}

/// How strictly to read.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Skip malformed lines (each skip is counted and reported) instead of failing.
    pub skip_bad_lines: bool,
    /// Require every image file to exist.
    pub require_images: bool,
}

/// What reading a label file noticed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadReport {
    /// Quaternions normalised from a norm off by more than 1e-3.
    pub normalised: usize,
    /// Skipped lines as "file:line: reason".
    pub skipped: Vec<String>,
}

/// A scene: its folder and both splits.
#[derive(Clone, Debug)]
pub struct Scene {
    pub name: String,
    pub root: PathBuf,
    pub train: Vec<Frame>,
    pub test: Vec<Frame>,
    pub report: ReadReport,
}

fn line_error(path: &Path, line: usize, message: impl std::fmt::Display) -> Error {
    Error::Format { path: path.to_path_buf(), message: format!("line {line}: {message}") }
}

/// Units of a scene folder's metric labels: `units.txt` beside the labels, else metres.
pub fn units_of(root: &Path) -> String {
    std::fs::read_to_string(root.join("units.txt"))
        .map(|u| u.trim().to_string())
        .unwrap_or_else(|_| crate::pose::DEFAULT_UNITS.to_string())
}

/// Rejects absolute paths and `..`: a label file may only name files inside its scene.
pub fn check_relative(name: &str) -> std::result::Result<(), String> {
    let p = Path::new(name);
    if name.is_empty()
        || p.is_absolute()
        || p.components().any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
    {
        return Err(format!("image path {name:?} must stay inside the scene folder"));
    }
    Ok(())
}

/// Parses one data line into a frame.
fn parse_line(text: &str) -> std::result::Result<(Frame, bool), String> {
    let fields: Vec<&str> = text.split_whitespace().collect();
    if fields.len() != 8 {
        return Err(format!("expected an image path and 7 numbers (X Y Z W P Q R), found {} fields", fields.len()));
    }
    check_relative(fields[0])?;
    let mut v = [0f64; 7];
    for (i, f) in fields[1..].iter().enumerate() {
        let x: f64 = f.parse().map_err(|_| format!("{f:?} is not a number"))?;
        if !x.is_finite() {
            return Err(format!("{f:?} is not finite"));
        }
        v[i] = x;
    }
    let norm = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]).sqrt();
    if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
        return Err(format!(
            "quaternion ({}, {}, {}, {}) has norm {norm:.4}; expected 1 within {QUATERNION_TOLERANCE}",
            v[3], v[4], v[5], v[6]
        ));
    }
    let sequence = fields[0].split('/').next().unwrap_or("").to_string();
    let pose = CameraPose::new(DVec3::new(v[0], v[1], v[2]), quat_wxyz(v[3], v[4], v[5], v[6]));
    Ok((Frame { name: fields[0].to_string(), sequence, pose }, (norm - 1.0).abs() > 1e-3))
}

/// Reads one label file (three header lines, then one frame per line; blank lines ignored).
pub fn read_labels(path: &Path, options: ReadOptions, report: &mut ReadReport) -> Result<Vec<Frame>> {
    if path.is_dir() {
        return Err(Error::Format {
            path: path.to_path_buf(),
            message: "is a directory, expected a label file".into(),
        });
    }
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    parse_labels(path, &text, options, report)
}

/// Parses the text of a label file; `path` names it in errors.
pub fn parse_labels(path: &Path, text: &str, options: ReadOptions, report: &mut ReadReport) -> Result<Vec<Frame>> {
    let lines: Vec<&str> = text.lines().collect();
    if lines.len() < 3 {
        return Err(Error::Format {
            path: path.to_path_buf(),
            message: format!("{} lines; expected 3 header lines and then frames", lines.len()),
        });
    }
    let mut frames = Vec::new();
    let mut seen = HashSet::new();
    for (i, line) in lines.iter().enumerate().skip(3) {
        if line.trim().is_empty() {
            continue;
        }
        let outcome = parse_line(line).and_then(|(f, normalised)| {
            if !seen.insert(f.name.clone()) {
                return Err(format!("image {} is listed twice", f.name));
            }
            Ok((f, normalised))
        });
        match outcome {
            Ok((f, normalised)) => {
                report.normalised += normalised as usize;
                frames.push(f);
            }
            Err(msg) if options.skip_bad_lines => report.skipped.push(format!("{}:{}: {msg}", path.display(), i + 1)),
            Err(msg) => return Err(line_error(path, i + 1, msg)),
        }
    }
    if frames.is_empty() {
        return Err(Error::Format { path: path.to_path_buf(), message: "no frames after the header".into() });
    }
    Ok(frames)
}

impl Scene {
    /// Reads a scene folder (labels only unless `options.require_images`).
    pub fn open(root: &Path, options: ReadOptions) -> Result<Scene> {
        if !root.is_dir() {
            return Err(Error::Format {
                path: root.to_path_buf(),
                message: "is not a scene folder (expected dataset_train.txt and dataset_test.txt inside)".into(),
            });
        }
        let mut report = ReadReport::default();
        let train = read_labels(&root.join("dataset_train.txt"), options, &mut report)?;
        let test = read_labels(&root.join("dataset_test.txt"), options, &mut report)?;
        let name = root.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "scene".into());
        let scene = Scene { name, root: root.to_path_buf(), train, test, report };
        if options.require_images {
            for f in scene.train.iter().chain(&scene.test) {
                let p = scene.image_path(f);
                if !p.is_file() {
                    return Err(Error::Format {
                        path: p,
                        message: format!("image listed in {} is missing", root.display()),
                    });
                }
            }
        }
        Ok(scene)
    }

    pub fn image_path(&self, frame: &Frame) -> PathBuf {
        self.root.join(&frame.name)
    }

    /// A one-line summary of what reading noticed (normalised quaternions, skipped lines).
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        if self.report.normalised > 0 {
            w.push(format!(
                "{}: normalised {} quaternions whose norm differed from 1 by more than 0.001",
                self.name, self.report.normalised
            ));
        }
        if !self.report.skipped.is_empty() {
            w.push(format!(
                "{}: skipped {} malformed lines: {}",
                self.name,
                self.report.skipped.len(),
                self.report.skipped.join("; ")
            ));
        }
        w
    }
}

/// Writes a label file in the Cambridge format.
pub fn write_labels(path: &Path, frames: &[Frame]) -> Result<()> {
    let mut s = String::from("Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n");
    for f in frames {
        let c = f.pose.centre;
        let q = crate::pose::wxyz(f.pose.rotation);
        s.push_str(&format!(
            "{} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6}\n",
            f.name, c.x, c.y, c.z, q[0], q[1], q[2], q[3]
        ));
    }
    crate::fs::write_atomically(path, s.as_bytes())
}
