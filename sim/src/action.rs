//! LIBERO-style 7-D actions and their conversion into Cartesian EE targets.
//!
//! An action is `[dx, dy, dz, rx, ry, rz, g]`:
//! * `dx, dy, dz` — EE (TCP) displacement in the **world** frame for one chunk step [m];
//! * `rx, ry, rz` — EE rotation increment as an axis-angle vector in the **world** frame [rad],
//!   applied on the left: `R* = exp([r]×) · R`;
//! * `g` — gripper in **[-1, 1]**, −1 = open, +1 = closed (LIBERO's convention).
//!
//! Deltas are relative to the **measured** EE pose at the chunk-step boundary (LIBERO / OSC
//! semantics), so the realized displacement Δp differs from the commanded one by the tracking
//! error — the gap the corridor models. Units are physical (no normalization); magnitudes are
//! clipped to [`ActionLimits`].
use nalgebra::Vector3;

use crate::error::CommandError;
use crate::pose::{rot_exp, Pose};

/// Gripper command values for "open" (−1) and "closed" (+1): the task library's.
pub use corridor_tasks::{GRIPPER_CLOSED, GRIPPER_OPEN};

/// Per-chunk-step magnitude limits of an action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionLimits {
    /// Largest translation per step [m] (longer vectors are scaled down).
    pub max_dpos: f64,
    /// Largest rotation per step [rad] (longer vectors are scaled down).
    pub max_drot: f64,
}

impl Default for ActionLimits {
    fn default() -> Self {
        // 0.05 m and 0.5 rad per 50 ms step: 1 m/s and 10 rad/s, beyond anything the expert does.
        Self { max_dpos: 0.05, max_drot: 0.5 }
    }
}

/// A Cartesian target for the IK plus the gripper command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EeTarget {
    /// Target EE pose.
    pub pose: Pose,
    /// Gripper command in [-1, 1].
    pub gripper: f64,
}

/// Applies a 7-D action to the `reference` (measured) EE pose. Rejects non-finite actions;
/// clips translation/rotation magnitudes to `limits` and the gripper to [-1, 1]. Allocates
/// nothing.
pub fn action_to_ee_target(reference: &Pose, action: &[f64; 7], limits: &ActionLimits) -> Result<EeTarget, CommandError> {
    if let Some(i) = action.iter().position(|v| !v.is_finite()) {
        return Err(CommandError::NonFinite { what: "action", index: i });
    }
    if !reference.is_finite() {
        return Err(CommandError::NonFinite { what: "reference pose", index: 0 });
    }
    let mut dp = Vector3::new(action[0], action[1], action[2]);
    let n = dp.norm();
    if n > limits.max_dpos {
        dp *= limits.max_dpos / n;
    }
    let mut dr = Vector3::new(action[3], action[4], action[5]);
    let n = dr.norm();
    if n > limits.max_drot {
        dr *= limits.max_drot / n;
    }
    let pose = Pose { pos: reference.pos + dp, rot: rot_exp(&dr) * reference.rot };
    Ok(EeTarget { pose, gripper: action[6].clamp(-1.0, 1.0) })
}
