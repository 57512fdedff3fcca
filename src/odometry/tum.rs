//! Trajectories in the TUM RGB-D format: one pose a line, `timestamp tx ty tz qx qy qz qw`,
//! the camera centre and the camera-to-world rotation (Hamilton, w last), `#` comments. Any
//! odometry tool (evo, the TUM scripts) reads these files.

use std::path::Path;

use glam::{DQuat, DVec3};

use super::metrics::WorldPose;
use crate::error::{Error, Result};

/// One timed pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stamped {
    pub time: f64,
    pub pose: WorldPose,
}

/// The file's text: a comment naming what it holds, then one line per pose at full precision.
pub fn format(comment: &str, poses: &[Stamped]) -> String {
    let mut s = String::new();
    for line in comment.lines() {
        s.push_str(&format!("# {line}\n"));
    }
    s.push_str("# timestamp tx ty tz qx qy qz qw\n");
    for p in poses {
        let (c, q) = (p.pose.centre, p.pose.rotation);
        s.push_str(&format!("{} {} {} {} {} {} {} {}\n", p.time, c.x, c.y, c.z, q.x, q.y, q.z, q.w));
    }
    s
}

/// Parses a TUM trajectory; errors name the file and line.
pub fn parse(path: &Path, text: &str) -> Result<Vec<Stamped>> {
    let bad = |line: usize, message: String| Error::Format {
        path: path.to_path_buf(),
        message: format!("line {line}: {message}"),
    };
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let values: Vec<f64> = line
            .split_whitespace()
            .map(|v| v.parse::<f64>().map_err(|_| bad(i + 1, format!("{v:?} is not a number"))))
            .collect::<Result<_>>()?;
        let [time, tx, ty, tz, qx, qy, qz, qw] = values[..] else {
            return Err(bad(
                i + 1,
                format!("{} values, a TUM pose has 8 (timestamp tx ty tz qx qy qz qw)", values.len()),
            ));
        };
        if values.iter().any(|v| !v.is_finite()) {
            return Err(bad(i + 1, "a value is not finite".into()));
        }
        let q = DQuat::from_xyzw(qx, qy, qz, qw);
        if (q.length() - 1.0).abs() > 1e-3 {
            return Err(bad(i + 1, format!("the quaternion's norm is {:.6}, not 1", q.length())));
        }
        // Renormalised only when off by more than rounding, so our files read back bit for bit.
        let rotation = if (q.length() - 1.0).abs() > 1e-12 { q.normalize() } else { q };
        out.push(Stamped { time, pose: WorldPose { rotation, centre: DVec3::new(tx, ty, tz) } });
    }
    Ok(out)
}

/// Reads a TUM trajectory file.
pub fn read(path: &Path) -> Result<Vec<Stamped>> {
    let text = std::fs::read_to_string(path).map_err(crate::fs::io_err(path))?;
    parse(path, &text)
}
