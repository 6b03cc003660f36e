//! End-effector pose and small rotation helpers (nalgebra, stack only).
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// A rigid pose in the world frame.
///
/// # Example
/// ```rust
/// use corridor_arm::Pose;
/// use nalgebra::Vector3;
///
/// // Pointing down: half a turn about x, as MuJoCo writes it (w, x, y, z).
/// let p = Pose::from_pos_quat(&[0.4, 0.0, 0.3], &[0.0, 1.0, 0.0, 0.0]);
/// assert_eq!(p.pos, Vector3::new(0.4, 0.0, 0.3));
/// assert_eq!(p.quat_wxyz(), [0.0, 1.0, 0.0, 0.0]);
/// assert!((p.axis_angle() - Vector3::new(std::f64::consts::PI, 0.0, 0.0)).norm() < 1e-12);
/// assert!((p.rot * Vector3::z()).z < -0.999); // the tool axis points at the table
/// assert!(p.is_finite());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position [m].
    pub pos: Vector3<f64>,
    /// Orientation.
    pub rot: UnitQuaternion<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// The identity pose.
    pub fn identity() -> Self {
        Self { pos: Vector3::zeros(), rot: UnitQuaternion::identity() }
    }

    /// From a position and a MuJoCo row-major 3×3 rotation matrix.
    pub fn from_pos_mat(pos: &[f64; 3], mat: &[f64; 9]) -> Self {
        let m = Matrix3::new(mat[0], mat[1], mat[2], mat[3], mat[4], mat[5], mat[6], mat[7], mat[8]);
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        Self { pos: Vector3::new(pos[0], pos[1], pos[2]), rot }
    }

    /// From a position and a MuJoCo quaternion (w, x, y, z).
    pub fn from_pos_quat(pos: &[f64], quat_wxyz: &[f64]) -> Self {
        let q = Quaternion::new(quat_wxyz[0], quat_wxyz[1], quat_wxyz[2], quat_wxyz[3]);
        Self { pos: Vector3::new(pos[0], pos[1], pos[2]), rot: UnitQuaternion::from_quaternion(q) }
    }

    /// Orientation as a MuJoCo quaternion (w, x, y, z).
    pub fn quat_wxyz(&self) -> [f64; 4] {
        let q = self.rot.quaternion();
        [q.w, q.i, q.j, q.k]
    }

    /// Orientation as an axis-angle (rotation) vector.
    pub fn axis_angle(&self) -> Vector3<f64> {
        rot_log(&self.rot)
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.pos.iter().all(|v| v.is_finite()) && self.rot.coords.iter().all(|v| v.is_finite())
    }
}

/// Logarithm of a unit quaternion as a rotation vector with angle in [0, π].
pub fn rot_log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let c = q.quaternion();
    let (w, v) = if c.w < 0.0 { (-c.w, -c.imag()) } else { (c.w, c.imag()) };
    let s = v.norm();
    if s < 1e-12 {
        // Small-angle limit: angle ≈ 2 s, axis = v / s.
        return v * 2.0;
    }
    let angle = 2.0 * s.atan2(w);
    v * (angle / s)
}

/// Rotation vector taking `from` to `to` in the world frame: `exp(e) · from = to`.
pub fn rot_error(to: &UnitQuaternion<f64>, from: &UnitQuaternion<f64>) -> Vector3<f64> {
    rot_log(&(to * from.inverse()))
}

/// Exponential map: rotation vector → unit quaternion.
pub fn rot_exp(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*v)
}

/// Yaw of a rotation about the world z axis, measured from its x axis (atan2 of R·x̂).
pub fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let x = q * Vector3::x();
    x.y.atan2(x.x)
}

/// Wraps an angle into (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * core::f64::consts::PI;
    let mut r = a % two_pi;
    if r <= -core::f64::consts::PI {
        r += two_pi;
    } else if r > core::f64::consts::PI {
        r -= two_pi;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_exp_round_trip() {
        for v in [Vector3::new(0.3, -0.2, 0.1), Vector3::new(0.0, 0.0, 3.0), Vector3::new(1e-9, 0.0, 0.0), Vector3::zeros()] {
            let back = rot_log(&rot_exp(&v));
            assert!((back - v).norm() < 1e-9, "{v} -> {back}");
        }
        let a = rot_exp(&Vector3::new(0.1, 0.2, -0.3));
        let b = rot_exp(&Vector3::new(-0.4, 0.1, 0.2));
        let e = rot_error(&b, &a);
        assert!(rot_error(&(rot_exp(&e) * a), &b).norm() < 1e-12);
        assert!((wrap_angle(3.0 * core::f64::consts::PI) - core::f64::consts::PI).abs() < 1e-12);
    }
}
