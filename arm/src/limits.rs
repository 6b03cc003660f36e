//! Joint limits of the arm: constant position, velocity, acceleration, jerk and torque limits
//! per joint, and optionally the position-dependent velocity bound of arms that have one (the
//! FR3's braking envelope).

/// Number of arm joints (the Panda's 7). Arms loaded by path must have exactly this many.
pub const ARM_DOF: usize = 7;

/// A joint's braking envelope: moving toward a position limit with `room` rad left, the speed
/// may be at most `√(2·deceleration·room) − offset` (0 where that is negative), and never more
/// than the constant velocity limit. `lower`/`upper` are the positions the envelope was derived
/// for; they belong with the offset and may lie outside the arm's own position limits.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
pub struct BrakingEnvelope {
    /// Position the lower envelope closes toward [rad].
    pub lower: f64,
    /// Position the upper envelope closes toward [rad].
    pub upper: f64,
    /// Speed subtracted from the braking speed [rad/s].
    pub offset: f64,
    /// Deceleration the envelope assumes [rad/s²].
    pub deceleration: f64,
}

impl BrakingEnvelope {
    /// Largest speed toward a limit with `room` rad left (≥ 0, unbounded above).
    pub fn speed(&self, room: f64) -> f64 {
        ((2.0 * self.deceleration * room.max(0.0)).sqrt() - self.offset).max(0.0)
    }
}

/// Position, velocity, acceleration, jerk and torque limits per joint.
///
/// # Example
/// ```rust
/// use corridor_arm::{ArmLimits, PANDA_HOME};
///
/// let lim = ArmLimits::panda();
/// assert!(lim.contains(&PANDA_HOME, 0.0));
/// // The Panda's elbow (joint 4) never straightens: its upper limit is −0.0698 rad.
/// let mut q = PANDA_HOME;
/// q[3] = 0.0;
/// assert!(!lim.contains(&q, 0.0));
/// lim.clamp(&mut q, 0.01);
/// assert!((q[3] - (-0.0798)).abs() < 1e-12 && lim.contains(&q, 0.0));
///
/// // Without a braking envelope a joint's velocity range is its constant limit; the FR3's
/// // envelope narrows it near a position limit.
/// assert_eq!(lim.qd_bounds_at(0, 0.0), (-2.175, 2.175));
/// let fr3 = ArmLimits::fr3();
/// let (_, toward_upper) = fr3.qd_bounds_at(0, 2.74);
/// assert!(toward_upper < 0.1 * fr3.qd_max[0]);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
pub struct ArmLimits {
    /// Lower position limit [rad].
    pub q_min: [f64; ARM_DOF],
    /// Upper position limit [rad].
    pub q_max: [f64; ARM_DOF],
    /// Velocity limit [rad/s].
    pub qd_max: [f64; ARM_DOF],
    /// Acceleration limit [rad/s²].
    pub qdd_max: [f64; ARM_DOF],
    /// Jerk limit [rad/s³].
    pub qddd_max: [f64; ARM_DOF],
    /// Torque limit [N m].
    pub tau_max: [f64; ARM_DOF],
    /// Position-dependent velocity bounds, for arms that have them (`None`: `qd_max` alone).
    #[serde(default)]
    pub envelope: Option<[BrakingEnvelope; ARM_DOF]>,
}

impl ArmLimits {
    /// The Franka Emika Panda's published limits (Franka Control Interface documentation).
    pub const fn panda() -> Self {
        Self {
            q_min: [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
            q_max: [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
            qd_max: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
            qdd_max: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
            qddd_max: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
            tau_max: [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
            envelope: None,
        }
    }

    /// The Franka Research 3's limits, the conservative set every FR3 system version accepts:
    /// position limits from `franka_description` (`robots/fr3/joint_limits.yaml`), velocity,
    /// acceleration and jerk from Franka's FR3 control-parameter tables, and the braking
    /// envelope libfranka's rate limiter applies (`computeUpper/LowerLimitsJointVelocity`:
    /// its offsets, decelerations and the positions they were derived for). Newer system
    /// images accept wider position limits; a backend that reads the robot's own URDF can
    /// build an `ArmLimits` from those instead.
    pub const fn fr3() -> Self {
        const fn env(lower: f64, upper: f64, offset: f64, deceleration: f64) -> BrakingEnvelope {
            BrakingEnvelope { lower, upper, offset, deceleration }
        }
        Self {
            q_min: [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159],
            q_max: [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159],
            qd_max: [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26],
            qdd_max: [10.0; ARM_DOF],
            qddd_max: [5000.0; ARM_DOF],
            tau_max: [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
            envelope: Some([
                env(-2.7501, 2.7501, 0.30, 6.0),
                env(-1.7918, 1.7918, 0.20, 2.585),
                env(-2.9065, 2.9065, 0.20, 3.5),
                env(-3.0481, -0.1458, 0.30, 4.0),
                env(-2.8101, 2.8101, 0.35, 17.0),
                env(0.54092, 4.5205, 0.35, 5.5),
                env(-3.0196, 3.0196, 0.35, 17.0),
            ]),
        }
    }

    /// The velocity range of joint `j` at position `q`: `(lowest, highest)` [rad/s], the
    /// constant limit narrowed by the braking envelope where the arm has one.
    pub fn qd_bounds_at(&self, j: usize, q: f64) -> (f64, f64) {
        let v = self.qd_max[j];
        match &self.envelope {
            Some(e) => {
                let e = &e[j];
                (-v.min(e.speed(q - e.lower)), v.min(e.speed(e.upper - q)))
            }
            None => (-v, v),
        }
    }

    /// Whether every joint of `q` is within `[q_min - tol, q_max + tol]`.
    pub fn contains(&self, q: &[f64; ARM_DOF], tol: f64) -> bool {
        (0..ARM_DOF).all(|i| q[i] >= self.q_min[i] - tol && q[i] <= self.q_max[i] + tol)
    }

    /// Clamps `q` into `[q_min + margin, q_max - margin]` in place.
    pub fn clamp(&self, q: &mut [f64; ARM_DOF], margin: f64) {
        for i in 0..ARM_DOF {
            q[i] = q[i].clamp(self.q_min[i] + margin, self.q_max[i] - margin);
        }
    }

    /// Mid-range of every joint.
    pub fn mid(&self) -> [f64; ARM_DOF] {
        core::array::from_fn(|i| 0.5 * (self.q_min[i] + self.q_max[i]))
    }
}

impl Default for ArmLimits {
    fn default() -> Self {
        Self::panda()
    }
}

/// The bundled arm's home posture: TCP at about (0.447, 0, 0.326) m, pointing down, fingers
/// along the world y axis.
pub const PANDA_HOME: [f64; ARM_DOF] = [0.0, -0.3, 0.0, -2.4, 0.0, 2.1, core::f64::consts::FRAC_PI_4];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fr3_envelope_is_libfrankas_rate_limiter() {
        // libfranka's computeLowerLimitsJointVelocity for joint 4 at q4 = -2.508, without its
        // 1 mrad/s tolerance: 0.30 - sqrt(8 (3.0481 - 2.508)) = -1.77865 rad/s.
        let l = ArmLimits::fr3();
        let (lo, hi) = l.qd_bounds_at(3, -2.508);
        assert!((lo - (0.30 - (8.0f64 * (3.0481 - 2.508)).sqrt())).abs() < 1e-12, "{lo}");
        assert!((lo + 1.77865).abs() < 1e-5, "{lo}");
        assert_eq!(hi, 2.62, "far from the upper limit: the constant limit");
        // Closed at the envelope's own limit, and within offset²/2d of it.
        let e = l.envelope.unwrap()[3];
        assert_eq!(l.qd_bounds_at(3, e.upper).1, 0.0);
        assert_eq!(l.qd_bounds_at(3, e.upper - 0.99 * e.offset * e.offset / (2.0 * e.deceleration)).1, 0.0);
        // Panda: constant.
        assert_eq!(ArmLimits::panda().qd_bounds_at(3, -3.0), (-2.175, 2.175));
    }

    #[test]
    fn the_envelope_is_optional_in_serialized_limits() {
        let s = serde_json::to_string(&ArmLimits::panda()).unwrap();
        let without: String = s.replace(",\"envelope\":null", "");
        assert_ne!(s, without);
        let back: ArmLimits = serde_json::from_str(&without).unwrap();
        assert_eq!(back, ArmLimits::panda());
        let fr3: ArmLimits = serde_json::from_str(&serde_json::to_string(&ArmLimits::fr3()).unwrap()).unwrap();
        assert_eq!(fr3, ArmLimits::fr3());
    }
}
