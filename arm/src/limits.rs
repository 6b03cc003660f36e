//! Joint limits of the arm.

/// Number of arm joints (the Panda's 7). Arms loaded by path must have exactly this many.
pub const ARM_DOF: usize = 7;

/// Position, velocity, acceleration, jerk and torque limits per joint.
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
