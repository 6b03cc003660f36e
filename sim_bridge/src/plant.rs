//! The [`Plant`] trait: what the executor drives.
use nalgebra::Vector3;

use crate::error::CommandError;
use crate::kinematics::Kinematics;
use crate::limits::{ArmLimits, ARM_DOF};
use crate::pose::Pose;
use crate::task::Task;

/// Snapshot of the plant, filled by [`Plant::read`] (a plain `Copy` struct: reading allocates
/// nothing).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// Simulation time [s] since the last reset.
    pub time: f64,
    /// Arm joint positions [rad].
    pub q: [f64; ARM_DOF],
    /// Arm joint velocities [rad/s].
    pub qd: [f64; ARM_DOF],
    /// Last accepted joint-position command [rad].
    pub q_cmd: [f64; ARM_DOF],
    /// Finger joint positions [m] (each 0 = closed … 0.04 = open on the bundled arm).
    pub fingers: [f64; 2],
    /// Last accepted gripper command in [-1, 1] (−1 open, +1 closed).
    pub gripper_cmd: f64,
    /// End-effector (TCP site) pose.
    pub ee: Pose,
    /// Task object (cube) pose; identity-position when the model has none.
    pub object: Pose,
    /// Current task and its goal (reach target, push goal or bin centre).
    pub task: Task,
    /// Goal position [m].
    pub goal: Vector3<f64>,
}

impl Default for PlantState {
    fn default() -> Self {
        Self {
            time: 0.0,
            q: [0.0; ARM_DOF],
            qd: [0.0; ARM_DOF],
            q_cmd: [0.0; ARM_DOF],
            fingers: [0.0; 2],
            gripper_cmd: -1.0,
            ee: Pose::identity(),
            object: Pose::identity(),
            task: Task::Reach,
            goal: Vector3::zeros(),
        }
    }
}

impl PlantState {
    /// Gripper opening (sum of the finger positions) [m].
    pub fn gripper_width(&self) -> f64 {
        self.fingers[0] + self.fingers[1]
    }
}

/// Initial conditions of an episode (produced by [`Task::sample_scene`] from a seed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    /// Task.
    pub task: Task,
    /// Seed the scene was drawn from.
    pub seed: u64,
    /// Initial arm joint positions [rad].
    pub q0: [f64; ARM_DOF],
    /// Initial cube pose.
    pub object: Pose,
    /// Reach target / push goal / bin centre [m] (depending on the task).
    pub goal: Vector3<f64>,
}

/// A robot arm that takes joint-position targets at a fixed timestep.
///
/// # Hot-path contract
/// Constructors and [`Plant::make_kinematics`] may allocate. [`Plant::read`],
/// [`Plant::write_joint_targets`], [`Plant::write_gripper`] and [`Plant::step`] allocate
/// nothing, take no locks and do not block; [`Plant::reset_to`] allocates nothing either (but
/// is not meant for a control tick).
///
/// # Errors leave the state untouched
/// A rejected command (wrong length, NaN/inf, outside the joint limits) returns a
/// [`CommandError`] and changes nothing: the previous command stays in force.
pub trait Plant {
    /// Physics timestep [s]; one [`Plant::step`] advances time by this much.
    fn timestep(&self) -> f64;
    /// Joint limits of the arm.
    fn limits(&self) -> &ArmLimits;
    /// Home posture.
    fn home(&self) -> [f64; ARM_DOF];
    /// Writes the current state into `out`.
    fn read(&self, out: &mut PlantState);
    /// Sets the joint-position targets (exactly [`ARM_DOF`] finite values within the limits).
    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError>;
    /// Sets the gripper command: a finite value in [-1, 1], −1 open, +1 closed (LIBERO
    /// convention); intermediate values command intermediate openings.
    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError>;
    /// Advances the simulation by one timestep.
    fn step(&mut self);
    /// Resets to the initial conditions of `scene` (velocities zero, targets = `scene.q0`,
    /// gripper open). Invalid scenes are rejected and leave the state untouched.
    fn reset_to(&mut self, scene: &Scene) -> Result<(), CommandError>;
    /// Independent kinematics of this plant's arm (for [`crate::Ik`]); may allocate.
    fn make_kinematics(&self) -> Box<dyn Kinematics + Send>;

    /// Draws `task`'s scene from `seed` and resets to it.
    fn reset(&mut self, task: Task, seed: u64) -> Result<Scene, CommandError> {
        let scene = task.sample_scene(seed, &self.home());
        self.reset_to(&scene)?;
        Ok(scene)
    }
}

/// Validates a joint-target slice against `limits` (shared by the plants).
pub(crate) fn check_joint_targets(q: &[f64], limits: &ArmLimits) -> Result<[f64; ARM_DOF], CommandError> {
    if q.len() != ARM_DOF {
        return Err(CommandError::WrongLength { expected: ARM_DOF, got: q.len() });
    }
    let mut out = [0.0; ARM_DOF];
    for i in 0..ARM_DOF {
        let v = q[i];
        if !v.is_finite() {
            return Err(CommandError::NonFinite { what: "q", index: i });
        }
        // A hair of tolerance for round-off at the limits.
        if v < limits.q_min[i] - 1e-9 || v > limits.q_max[i] + 1e-9 {
            return Err(CommandError::OutOfRange { what: "q", index: i, value: v, min: limits.q_min[i], max: limits.q_max[i] });
        }
        out[i] = v;
    }
    Ok(out)
}

/// Validates a gripper command.
pub(crate) fn check_gripper(cmd: f64) -> Result<f64, CommandError> {
    if !cmd.is_finite() {
        return Err(CommandError::NonFinite { what: "gripper", index: 0 });
    }
    if !(-1.0..=1.0).contains(&cmd) {
        return Err(CommandError::OutOfRange { what: "gripper", index: 0, value: cmd, min: -1.0, max: 1.0 });
    }
    Ok(cmd)
}

/// Validates a scene.
pub(crate) fn check_scene(scene: &Scene, limits: &ArmLimits) -> Result<(), CommandError> {
    check_joint_targets(&scene.q0, limits)?;
    if !scene.object.is_finite() {
        return Err(CommandError::NonFinite { what: "scene.object", index: 0 });
    }
    if let Some(i) = scene.goal.iter().position(|v| !v.is_finite()) {
        return Err(CommandError::NonFinite { what: "scene.goal", index: i });
    }
    Ok(())
}
