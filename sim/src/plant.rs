//! [`Plant`]: a simulated [`Robot`] with a world around it — scenes, a task object, a goal.
//! The executor drives the [`Robot`] part only; episodes (resets, scenes, success checks,
//! ground-truth object poses) are the simulation's, and live here.
use corridor::msg::SceneState;
use corridor_arm::{check_joint_targets, ArmLimits, ArmState, Pose, Robot};
use corridor_tasks::{Scene, Task, WorldView};
use nalgebra::Vector3;

use crate::error::SceneError;

/// Snapshot of the simulated world: the arm's state plus the ground truth only a simulator
/// has (a plain `Copy` struct: reading allocates nothing).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// What the executor sees of the arm (also through [`Robot::read`]).
    pub arm: ArmState,
    /// Finger joint positions [m] (each 0 = closed … 0.04 = open on the bundled arm).
    pub fingers: [f64; 2],
    /// Task object (cube) pose; identity-position when the model has none.
    pub object: Pose,
    /// Current task.
    pub task: Task,
    /// Goal position [m] (reach target, push goal or bin centre).
    pub goal: Vector3<f64>,
}

impl Default for PlantState {
    fn default() -> Self {
        Self { arm: ArmState::default(), fingers: [0.0; 2], object: Pose::identity(), task: Task::Reach, goal: Vector3::zeros() }
    }
}

impl PlantState {
    /// Gripper opening (sum of the finger positions) [m].
    pub fn gripper_width(&self) -> f64 {
        self.arm.gripper_width
    }

    /// What the task library's success predicates and scripted expert read of this state.
    pub fn view(&self) -> WorldView {
        WorldView { ee: self.arm.ee, gripper_cmd: self.arm.gripper_cmd, gripper_width: self.arm.gripper_width, object: self.object, goal: self.goal }
    }

    /// Whether the current task's success predicate holds.
    pub fn is_success(&self) -> bool {
        self.task.is_success(&self.view())
    }
}

/// A simulated arm in a scene.
///
/// # Hot-path contract
/// As for [`Robot`]; [`Plant::read_world`] allocates nothing; [`Plant::reset_to`] allocates
/// nothing either (but is not meant for a control tick).
pub trait Plant: Robot {
    /// Writes the arm's state and the world's ground truth into `out`.
    fn read_world(&self, out: &mut PlantState);
    /// Resets to the initial conditions of `scene` (velocities zero, targets = `scene.q0`,
    /// gripper open). Invalid scenes are rejected and leave the state untouched.
    fn reset_to(&mut self, scene: &Scene) -> Result<(), SceneError>;

    /// Draws `task`'s scene from `seed` and resets to it.
    fn reset(&mut self, task: Task, seed: u64) -> Result<Scene, SceneError> {
        let scene = task.sample_scene(seed, &self.home());
        self.reset_to(&scene)?;
        Ok(scene)
    }

    /// Applies an external force `f` [N, world frame] at the end-effector (TCP) until changed or
    /// the next reset: a simulator's disturbance, for fault injection (`crate::plant_faults`).
    /// `false` when this plant cannot (the kinematic mock has no forces). Allocates nothing.
    fn set_ee_force(&mut self, _f: &Vector3<f64>) -> bool {
        false
    }

    /// Turns on (or off) the tracking of contact forces on the arm read by
    /// [`Plant::take_max_contact_force`]; off after construction, so a plant that is not asked
    /// does no extra work per step. `false` when this plant has no contacts.
    fn track_contact_forces(&mut self, _on: bool) -> bool {
        false
    }

    /// Largest normal contact force [N] between the arm (a link, the hand or a finger) and
    /// anything else over the steps since the last call (finger–cube contacts of a grasp — the
    /// gripper commanded closed with the fingers apart by more than half the cube — are left out), then restarts the maximum. 0 without
    /// tracking or on a plant without contacts. Allocates nothing.
    fn take_max_contact_force(&mut self) -> f64 {
        0.0
    }

    /// Writes what a renderer of the same scene needs (`nq`, `qpos`, the mocap bodies' poses)
    /// into `out`, leaving its stamps (`seq`, `time_ns`, `episode`, `task_id`) alone; `false`
    /// when this plant has no such scene (the kinematic mock). Allocates nothing.
    fn scene_state(&self, _out: &mut SceneState) -> bool {
        false
    }
}

/// Validates a scene: the initial posture is a valid joint command, the object pose and the
/// goal are finite.
pub fn check_scene(scene: &Scene, limits: &ArmLimits) -> Result<(), SceneError> {
    check_joint_targets(&scene.q0, limits)?;
    if !scene.object.is_finite() {
        return Err(SceneError::NonFinite("scene.object"));
    }
    if scene.goal.iter().any(|v| !v.is_finite()) {
        return Err(SceneError::NonFinite("scene.goal"));
    }
    Ok(())
}
