//! Pose math on the CPU (f64, glam). No wgpu here.
//!
//! Convention (Cambridge Landmarks and COLMAP): a camera has centre `c` in world coordinates
//! and the world-to-camera rotation `R` (unit quaternion w, x, y, z), so a world point X maps
//! to camera coordinates as R·(X − c) and the projection translation is t = −R·c. Camera
//! axes: x right, y down, z forward. The Cambridge README does not say this; a test checks it
//! on the real King's College and Shop Façade labels (the image-down axis points along
//! gravity, world −z).
//!
//! Relative pose of a pair (image 1 → image 2), as the paper and RPNet:
//! q_rel = q₂ ⊗ q₁*, t_rel = R₂(−R₁ᵀ t₁) + t₂ = R₂(c₁ − c₂): a point in camera-1 coordinates
//! X₁ maps to camera 2 as X₂ = R_rel·X₁ + t_rel. Quaternions are kept with w ≥ 0.

use glam::{DMat3, DQuat, DVec3};

/// An absolute camera pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    /// Camera centre in world coordinates.
    pub centre: DVec3,
    /// World-to-camera rotation (unit).
    pub rotation: DQuat,
}

/// (w, x, y, z) → glam's quaternion.
pub fn quat_wxyz(w: f64, x: f64, y: f64, z: f64) -> DQuat {
    DQuat::from_xyzw(x, y, z, w)
}

/// glam's quaternion → (w, x, y, z) with w ≥ 0.
pub fn wxyz(q: DQuat) -> [f64; 4] {
    let q = canonical(q);
    [q.w, q.x, q.y, q.z]
}

/// The representative with w ≥ 0 (q and −q are the same rotation).
pub fn canonical(q: DQuat) -> DQuat {
    if q.w < 0.0 {
        -q
    } else {
        q
    }
}

impl CameraPose {
    pub fn new(centre: DVec3, rotation: DQuat) -> CameraPose {
        CameraPose { centre, rotation: canonical(rotation.normalize()) }
    }

    pub fn rotation_matrix(&self) -> DMat3 {
        DMat3::from_quat(self.rotation)
    }

    /// t = −R·c.
    pub fn translation(&self) -> DVec3 {
        -(self.rotation * self.centre)
    }

    /// World point → camera coordinates.
    pub fn to_camera(&self, x: DVec3) -> DVec3 {
        self.rotation * (x - self.centre)
    }

    /// The camera's axis `axis_in_camera` expressed in world coordinates (Rᵀ·axis).
    pub fn axis_in_world(&self, axis_in_camera: DVec3) -> DVec3 {
        self.rotation.conjugate() * axis_in_camera
    }
}

/// A relative pose (image 1 → image 2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelPose {
    pub translation: DVec3,
    pub rotation: DQuat,
}

impl RelPose {
    pub fn rotation_matrix(&self) -> DMat3 {
        DMat3::from_quat(self.rotation)
    }
}

/// The relative pose of a pair: q_rel = q₂ ⊗ q₁*, t_rel = R₂(c₁ − c₂).
pub fn relative(p1: &CameraPose, p2: &CameraPose) -> RelPose {
    let rotation = canonical((p2.rotation * p1.rotation.conjugate()).normalize());
    RelPose { translation: p2.rotation * (p1.centre - p2.centre), rotation }
}

/// Applies a relative pose to pose 1: gives pose 2 (the inverse of [`relative`]).
pub fn compose(p1: &CameraPose, rel: &RelPose) -> CameraPose {
    let r2 = (rel.rotation * p1.rotation).normalize();
    // t_rel = R₂(c₁ − c₂)  ⇒  c₂ = c₁ − R₂ᵀ t_rel.
    CameraPose::new(p1.centre - r2.conjugate() * rel.translation, r2)
}

/// The units' name of unit-length translations.
pub const UNIT_VECTORS: &str = "unit";
/// Translation units of a scene that does not say (`units.txt`): metres, as Cambridge.
pub const DEFAULT_UNITS: &str = "m";

/// The two label sets of the paper's two-stage training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum LabelSet {
    /// First set: unit quaternion, translation normalised to unit length. A zero
    /// translation (two images from the same place) keeps the zero vector as its label.
    UnitTranslation,
    /// Second set: unit quaternion, metric translation.
    MetricTranslation,
}

impl LabelSet {
    /// (t, q) as f32 labels, q = (w, x, y, z) with w ≥ 0.
    pub fn label(self, rel: &RelPose) -> ([f32; 3], [f32; 4]) {
        let t = match self {
            LabelSet::UnitTranslation => {
                let n = rel.translation.length();
                if n > 1e-12 {
                    rel.translation / n
                } else {
                    DVec3::ZERO
                }
            }
            LabelSet::MetricTranslation => rel.translation,
        };
        let q = wxyz(rel.rotation);
        ([t.x as f32, t.y as f32, t.z as f32], [q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32])
    }

    /// Units of this set's translations: "unit" for unit vectors, else the scene's.
    pub fn units(self, metric_units: &str) -> &str {
        match self {
            LabelSet::UnitTranslation => UNIT_VECTORS,
            LabelSet::MetricTranslation => metric_units,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            LabelSet::UnitTranslation => "unit-translation",
            LabelSet::MetricTranslation => "metric-translation",
        }
    }
}

/// Rotation error in degrees between a predicted (raw, any norm) and a true quaternion:
/// 2·acos(|⟨q̂/‖q̂‖, q⟩|), in [0, 180]; q and −q give the same error. Computed as the equal
/// 4·atan2(‖p − s·q‖, ‖p + s·q‖) (unit p, q; s = sign⟨p, q⟩), which stays accurate for tiny
/// angles where acos near 1 loses half the digits.
pub fn rotation_error_deg(predicted: [f64; 4], truth: [f64; 4]) -> f64 {
    let n = predicted.iter().map(|v| v * v).sum::<f64>().sqrt();
    let m = truth.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n == 0.0 || m == 0.0 || !n.is_finite() {
        return 180.0;
    }
    let p: Vec<f64> = predicted.iter().map(|v| v / n).collect();
    let q: Vec<f64> = truth.iter().map(|v| v / m).collect();
    let s = if p.iter().zip(&q).map(|(a, b)| a * b).sum::<f64>() < 0.0 { -1.0 } else { 1.0 };
    let diff = p.iter().zip(&q).map(|(a, b)| (a - s * b).powi(2)).sum::<f64>().sqrt();
    let sum = p.iter().zip(&q).map(|(a, b)| (a + s * b).powi(2)).sum::<f64>().sqrt();
    4.0 * diff.atan2(sum).to_degrees()
}

/// Translation error ‖t̂ − t‖₂ (in the label's units, metres for the second set).
pub fn translation_error(predicted: [f64; 3], truth: [f64; 3]) -> f64 {
    (DVec3::from(predicted) - DVec3::from(truth)).length()
}

/// Angle in degrees between two translation directions; NaN when either is zero (a pair
/// whose cameras do not move apart has no direction to get right: summaries count such
/// pairs apart).
pub fn direction_error_deg(predicted: [f64; 3], truth: [f64; 3]) -> f64 {
    let (a, b) = (DVec3::from(predicted), DVec3::from(truth));
    let (na, nb) = (a.length(), b.length());
    if na == 0.0 || nb == 0.0 {
        return f64::NAN;
    }
    (a.dot(b) / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The paper's approximate field of view of the Cambridge Landmarks camera.
pub const CAMBRIDGE_FOV_DEG: f64 = 61.9;

/// Pinhole intrinsics f = width / (2·tan(FOV/2)), principal point at the image centre.
pub fn intrinsics(width: f64, height: f64, fov_deg: f64) -> DMat3 {
    let f = width / (2.0 * (fov_deg.to_radians() / 2.0).tan());
    DMat3::from_cols(DVec3::new(f, 0.0, 0.0), DVec3::new(0.0, f, 0.0), DVec3::new(width / 2.0, height / 2.0, 1.0))
}

/// \[t\]ₓ, the cross-product matrix.
pub fn skew(t: DVec3) -> DMat3 {
    DMat3::from_cols(DVec3::new(0.0, t.z, -t.y), DVec3::new(-t.z, 0.0, t.x), DVec3::new(t.y, -t.x, 0.0))
}

/// F = K₂⁻ᵀ \[t\]ₓ R K₁⁻¹ (paper eq. 4): x₂ᵀ F x₁ = 0 for corresponding pixels.
pub fn fundamental(rel: &RelPose, k1: &DMat3, k2: &DMat3) -> DMat3 {
    k2.inverse().transpose() * skew(rel.translation) * rel.rotation_matrix() * k1.inverse()
}

/// Projects a camera-space point to pixels with intrinsics K (None behind the camera).
pub fn project(k: &DMat3, x_cam: DVec3) -> Option<(f64, f64)> {
    if x_cam.z <= 1e-9 {
        return None;
    }
    let p = *k * (x_cam / x_cam.z);
    Some((p.x, p.y))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn random_pose(rng: &mut Rng) -> CameraPose {
        let q = quat_wxyz(rng.normal(), rng.normal(), rng.normal(), rng.normal());
        CameraPose::new(DVec3::new(rng.range(-20.0, 20.0), rng.range(-20.0, 20.0), rng.range(0.0, 3.0)), q)
    }

    #[test]
    fn composing_the_relative_pose_with_pose_1_gives_pose_2() {
        let mut rng = Rng::new(1);
        for _ in 0..200 {
            let (p1, p2) = (random_pose(&mut rng), random_pose(&mut rng));
            let back = compose(&p1, &relative(&p1, &p2));
            assert!((back.centre - p2.centre).length() < 1e-9);
            assert!(rotation_error_deg(wxyz(back.rotation), wxyz(p2.rotation)) < 1e-6);
            // The relative pose maps camera-1 coordinates to camera-2 coordinates.
            let x = DVec3::new(rng.range(-5.0, 5.0), rng.range(-5.0, 5.0), rng.range(-5.0, 5.0));
            let rel = relative(&p1, &p2);
            let via = rel.rotation * p1.to_camera(x) + rel.translation;
            assert!((via - p2.to_camera(x)).length() < 1e-9);
            // And equals the paper's formula t_rel = R₂(−R₁ᵀ t₁) + t₂.
            let paper =
                p2.rotation_matrix() * (-(p1.rotation_matrix().transpose() * p1.translation())) + p2.translation();
            assert!((paper - rel.translation).length() < 1e-9);
        }
    }

    #[test]
    fn q_and_minus_q_give_the_same_errors() {
        let mut rng = Rng::new(2);
        for _ in 0..100 {
            let q = [rng.normal(), rng.normal(), rng.normal(), rng.normal()];
            let p = [rng.normal(), rng.normal(), rng.normal(), rng.normal()];
            let neg = [-q[0], -q[1], -q[2], -q[3]];
            assert!((rotation_error_deg(p, q) - rotation_error_deg(p, neg)).abs() < 1e-9);
            assert!((rotation_error_deg(p, q) - rotation_error_deg([-p[0], -p[1], -p[2], -p[3]], q)).abs() < 1e-9);
        }
        assert!(rotation_error_deg([1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]) < 1e-6);
        let half_turn = wxyz(DQuat::from_rotation_z(std::f64::consts::PI));
        assert!((rotation_error_deg([1.0, 0.0, 0.0, 0.0], half_turn) - 180.0).abs() < 1e-6);
        assert!(
            (rotation_error_deg([2.0, 0.0, 0.0, 0.0], wxyz(DQuat::from_rotation_y(0.1))) - 0.1f64.to_degrees()).abs()
                < 1e-9
        );
    }

    #[test]
    fn projected_points_satisfy_the_epipolar_constraint() {
        let mut rng = Rng::new(3);
        let k = intrinsics(480.0, 270.0, CAMBRIDGE_FOV_DEG);
        let mut checked = 0;
        for _ in 0..200 {
            let p1 = CameraPose::new(DVec3::new(0.0, 0.0, 0.0), quat_wxyz(1.0, 0.0, 0.0, 0.0));
            let p2 = CameraPose::new(
                DVec3::new(rng.range(-1.0, 1.0), rng.range(-0.3, 0.3), rng.range(-1.0, 1.0)),
                DQuat::from_rotation_y(rng.range(-0.3, 0.3)),
            );
            let x = DVec3::new(rng.range(-3.0, 3.0), rng.range(-2.0, 2.0), rng.range(5.0, 15.0));
            let (Some(a), Some(b)) = (project(&k, p1.to_camera(x)), project(&k, p2.to_camera(x))) else { continue };
            let f = fundamental(&relative(&p1, &p2), &k, &k);
            let r = DVec3::new(b.0, b.1, 1.0).dot(f * DVec3::new(a.0, a.1, 1.0));
            let scale = (f * DVec3::new(a.0, a.1, 1.0)).truncate().length();
            assert!((r / scale).abs() < 1e-6, "point-to-line distance {}", r / scale);
            checked += 1;
        }
        assert!(checked > 150);
    }

    #[test]
    fn label_sets() {
        let rel = RelPose { translation: DVec3::new(3.0, 0.0, 4.0), rotation: -DQuat::from_rotation_x(0.2) };
        let (t1, q1) = LabelSet::UnitTranslation.label(&rel);
        assert_eq!(t1, [0.6, 0.0, 0.8]);
        assert!(q1[0] > 0.0, "w ≥ 0");
        let (t2, _) = LabelSet::MetricTranslation.label(&rel);
        assert_eq!(t2, [3.0, 0.0, 4.0]);
        let zero = RelPose { translation: DVec3::ZERO, rotation: DQuat::IDENTITY };
        assert_eq!(LabelSet::UnitTranslation.label(&zero).0, [0.0, 0.0, 0.0]);
        assert!((direction_error_deg([1.0, 0.0, 0.0], [0.0, 2.0, 0.0]) - 90.0).abs() < 1e-9);
        // No direction is not a perfect direction.
        assert!(direction_error_deg([1.0, 0.0, 0.0], [0.0; 3]).is_nan());
        assert!(direction_error_deg([0.0; 3], [0.0, 0.0, 1.0]).is_nan());
        assert!((translation_error([1.0, 2.0, 2.0], [0.0, 0.0, 0.0]) - 3.0).abs() < 1e-12);
    }
}
