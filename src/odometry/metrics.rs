//! Trajectory error figures as the TUM RGB-D benchmark defines them (Sturm et al., IROS 2012)
//! and the `evo` package computes them: the absolute trajectory error (ATE) of the camera
//! centres after a similarity or a rigid alignment (Umeyama 1991, the rotation by Horn's
//! quaternion method, which cannot return a reflection), the relative pose error (RPE) of
//! each step, and the final drift as a share of the path length. No wgpu here.

use glam::{DMat4, DQuat, DVec3, DVec4};

use crate::error::{Error, Result};
use crate::pose::CameraPose;

/// A camera-to-world rigid transform (the TUM files' poses): x_world = rotation·x_cam + centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldPose {
    pub rotation: DQuat,
    pub centre: DVec3,
}

impl WorldPose {
    /// From the labels' convention (world-to-camera rotation, camera centre).
    pub fn of(pose: &CameraPose) -> WorldPose {
        WorldPose { rotation: pose.rotation.conjugate(), centre: pose.centre }
    }

    fn inverse(&self) -> WorldPose {
        let r = self.rotation.conjugate();
        WorldPose { rotation: r, centre: -(r * self.centre) }
    }

    fn then(&self, next: &WorldPose) -> WorldPose {
        WorldPose {
            rotation: (self.rotation * next.rotation).normalize(),
            centre: self.rotation * next.centre + self.centre,
        }
    }

    /// The motion from `self` to `next` in `self`'s camera frame: self⁻¹·next.
    fn motion_to(&self, next: &WorldPose) -> WorldPose {
        self.inverse().then(next)
    }
}

/// x ↦ scale·rotation·x + translation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    pub scale: f64,
    pub rotation: DQuat,
    pub translation: DVec3,
}

impl Alignment {
    pub fn apply(&self, x: DVec3) -> DVec3 {
        self.scale * (self.rotation * x) + self.translation
    }
}

/// Which transforms an alignment may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AlignmentKind {
    /// Rotation, translation and scale (for estimates whose scale is not trusted).
    Similarity,
    /// Rotation and translation only.
    Rigid,
}

/// The transform of `kind` that minimises Σ‖truth_i − T(estimate_i)‖² (for an estimate that
/// never moves, the translation onto the truth's centroid).
pub fn align(estimate: &[DVec3], truth: &[DVec3], kind: AlignmentKind) -> Result<Alignment> {
    if estimate.len() != truth.len() || estimate.len() < 2 {
        return Err(Error::InvalidArgument(format!(
            "aligning trajectories needs two or more matched positions, got {} and {}",
            estimate.len(),
            truth.len()
        )));
    }
    let n = estimate.len() as f64;
    let (mx, my) = (estimate.iter().sum::<DVec3>() / n, truth.iter().sum::<DVec3>() / n);
    let spread: f64 = estimate.iter().map(|x| (*x - mx).length_squared()).sum();
    if spread == 0.0 {
        // An estimate that never moves (every step failed): any rotation and scale fit it
        // equally; the best transform puts it at the truth's centroid.
        return Ok(Alignment { scale: 1.0, rotation: DQuat::IDENTITY, translation: my - mx });
    }
    let rotation = horn_rotation(estimate, truth, mx, my);
    let scale = match kind {
        AlignmentKind::Rigid => 1.0,
        // Umeyama's c = tr(DS) / σ²ₓ, which is Σ y'·R x' / Σ |x'|² at the optimal R.
        AlignmentKind::Similarity => {
            estimate.iter().zip(truth).map(|(x, y)| (*y - my).dot(rotation * (*x - mx))).sum::<f64>() / spread
        }
    };
    Ok(Alignment { scale, rotation, translation: my - scale * (rotation * mx) })
}

/// Horn (1987): the rotation maximising Σ y'·R x' is the quaternion of the largest eigenvalue
/// of the symmetric 4×4 matrix built from S = Σ x' y'ᵀ (centred positions).
fn horn_rotation(estimate: &[DVec3], truth: &[DVec3], mx: DVec3, my: DVec3) -> DQuat {
    let mut s = [[0.0f64; 3]; 3];
    for (x, y) in estimate.iter().zip(truth) {
        let (x, y) = ((*x - mx).to_array(), (*y - my).to_array());
        for (a, row) in s.iter_mut().enumerate() {
            for (b, v) in row.iter_mut().enumerate() {
                *v += x[a] * y[b];
            }
        }
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let n = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (values, vectors) = symmetric_eigen4(n);
    let best = (0..4).max_by(|&a, &b| values[a].total_cmp(&values[b])).expect("four eigenvalues");
    let q = vectors.col(best);
    DQuat::from_xyzw(q.y, q.z, q.w, q.x).normalize()
}

/// Eigenvalues and eigenvectors (columns) of a symmetric 4×4 matrix by cyclic Jacobi rotations.
fn symmetric_eigen4(m: [[f64; 4]; 4]) -> ([f64; 4], DMat4) {
    let mut a = m;
    let mut v = [[0.0f64; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..64 {
        let off: f64 = (0..4)
            .flat_map(|p| (0..4).filter(move |&q| q != p).map(move |q| (p, q)))
            .map(|(p, q)| a[p][q] * a[p][q])
            .sum();
        let scale: f64 = (0..4).map(|p| a[p][p] * a[p][p]).sum::<f64>() + off;
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                // The rotation that zeroes a[p][q] (Golub & Van Loan 8.4.2).
                let tau = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = tau.signum() / (tau.abs() + (1.0 + tau * tau).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = t * c;
                // A·J (columns p, q), then Jᵀ·(A·J) (rows p, q), then V·J.
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
                a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let col = |j: usize| DVec4::new(v[0][j], v[1][j], v[2][j], v[3][j]);
    ([a[0][0], a[1][1], a[2][2], a[3][3]], DMat4::from_cols(col(0), col(1), col(2), col(3)))
}

/// Root mean square and median of a list (NaN for an empty one).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub rmse: f64,
    pub median: f64,
}

impl Spread {
    pub fn of(values: &[f64]) -> Spread {
        if values.is_empty() {
            return Spread { rmse: f64::NAN, median: f64::NAN };
        }
        let rmse = (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt();
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        let median = if sorted.len() % 2 == 1 { sorted[mid] } else { 0.5 * (sorted[mid - 1] + sorted[mid]) };
        Spread { rmse, median }
    }
}

/// The absolute trajectory error of the camera centres after `kind` alignment: per pose.
pub fn ate(estimate: &[WorldPose], truth: &[WorldPose], kind: AlignmentKind) -> Result<Vec<f64>> {
    let (x, y): (Vec<DVec3>, Vec<DVec3>) =
        (estimate.iter().map(|p| p.centre).collect(), truth.iter().map(|p| p.centre).collect());
    let a = align(&x, &y, kind)?;
    Ok(x.iter().zip(&y).map(|(x, y)| (a.apply(*x) - *y).length()).collect())
}

/// The relative pose error of each step i → i + 1 (evo's RPE with a delta of one pose):
/// E = (Q_i⁻¹ Q_{i+1})⁻¹ (P_i⁻¹ P_{i+1}); its translation's length and its rotation's angle
/// in degrees.
pub fn rpe(estimate: &[WorldPose], truth: &[WorldPose]) -> Result<(Vec<f64>, Vec<f64>)> {
    if estimate.len() != truth.len() {
        return Err(Error::InvalidArgument(format!(
            "relative pose error: {} estimated poses for {} true ones",
            estimate.len(),
            truth.len()
        )));
    }
    let (mut t, mut r) = (Vec::new(), Vec::new());
    for i in 1..estimate.len() {
        let e = truth[i - 1].motion_to(&truth[i]).inverse().then(&estimate[i - 1].motion_to(&estimate[i]));
        t.push(e.centre.length());
        r.push(crate::pose::rotation_error_deg(
            [e.rotation.w, e.rotation.x, e.rotation.y, e.rotation.z],
            [1.0, 0.0, 0.0, 0.0],
        ));
    }
    Ok((t, r))
}

/// The ground truth's path length along the poses.
pub fn path_length(truth: &[WorldPose]) -> f64 {
    truth.windows(2).map(|w| (w[1].centre - w[0].centre).length()).sum()
}

/// The last estimated centre's distance from the true one, as a share of the path length
/// (no alignment: both trajectories start at the same pose); NaN where the truth never moves.
pub fn final_drift(estimate: &[WorldPose], truth: &[WorldPose]) -> f64 {
    let length = path_length(truth);
    match (estimate.last(), truth.last()) {
        (Some(e), Some(t)) if length > 0.0 => (e.centre - t.centre).length() / length,
        _ => f64::NAN,
    }
}
