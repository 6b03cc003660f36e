//! [`WorldView`]: what the success predicates and the scripted expert read of the world. A
//! simulator fills it from its ground truth (corridor-sim: `PlantState::view`), a policy process
//! from an [`Observation`].
use corridor::msg::Observation;
use corridor_arm::Pose;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::geometry::GRIPPER_OPEN;

/// A small view of the world: the TCP, the gripper, the cube and the goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldView {
    /// TCP pose (measured).
    pub ee: Pose,
    /// Gripper command in force, in [−1, 1] (−1 open, +1 closed).
    pub gripper_cmd: f64,
    /// Gripper opening (sum of the finger positions) [m].
    pub gripper_width: f64,
    /// Cube pose (identity orientation when only the position is known; the script does not
    /// read it).
    pub object: Pose,
    /// Reach target / push goal / bin centre [m].
    pub goal: Vector3<f64>,
}

impl Default for WorldView {
    fn default() -> Self {
        Self { ee: Pose::identity(), gripper_cmd: GRIPPER_OPEN, gripper_width: 0.0, object: Pose::identity(), goal: Vector3::zeros() }
    }
}

impl WorldView {
    /// The view an [`Observation`] gives: it carries no cube orientation, and a zero (unusable)
    /// EE quaternion reads as the identity rather than as NaN.
    pub fn from_observation(obs: &Observation) -> Self {
        let [w, x, y, z] = obs.ee_quat;
        let q = Quaternion::new(w, x, y, z);
        let rot = if q.norm() > 1e-12 { UnitQuaternion::from_quaternion(q) } else { UnitQuaternion::identity() };
        Self {
            ee: Pose { pos: Vector3::from(obs.ee_pos), rot },
            gripper_cmd: obs.gripper,
            gripper_width: obs.gripper_width,
            object: Pose { pos: Vector3::from(obs.object), rot: UnitQuaternion::identity() },
            goal: Vector3::from(obs.goal),
        }
    }
}
