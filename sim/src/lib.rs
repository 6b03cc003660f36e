//! # corridor-sim — a headless MuJoCo arm behind a [`Plant`] trait
//!
//! * [`MujocoPlant`]: the bundled Panda-like arm ([`BUNDLED_MJCF`]) or any MJCF arm given by path
//!   and an [`ArmConfig`]; [`KinematicPlant`]: a physics-free mock with the same interface.
//! * [`Plant`]: a simulated [`Robot`] (the arm crate's interface, which the executor drives) in
//!   a scene: [`Plant::read_world`] adds the ground truth (cube pose, goal, task),
//!   [`Plant::reset_to`] starts an episode.
//! * Kinematics: [`MjKinematics`] (MuJoCo `mj_kinematics`/`mj_comPos`/`mj_jacSite` into buffers
//!   allocated once) behind the arm crate's [`Kinematics`]; limits, poses, the analytic
//!   [`PandaDh`] and the IK are the arm crate's, re-exported here.
//! * The tasks are the task library's ([`corridor_tasks`], re-exported: [`Task`], [`Scene`],
//!   [`geometry`], [`rng`]); [`PlantState::view`] gives its success predicates and its
//!   scripted expert ([`StepExpert`], LIBERO-style 7-D actions at 20 Hz) the simulator's
//!   ground truth.
//! * [`action_to_ee_target`]: 7-D action → Cartesian EE target; [`CartesianTracker`]: turns
//!   that target into a per-tick joint-target stream through the IK.
//! * [`episode`]: runs expert episodes; [`drive`]: the same episodes driven through the
//!   executor (recording them as datasets is the `corridor-record` crate's).
//! * [`plant_faults`]: harder conditions (initial-posture noise, a shifted object, actuator lag) and
//!   injected faults (push, block, slow) around any plant; [`metrics`]: per-episode stop times,
//!   fault detection and safety (safe box, contact force) sampled in the run loop.
//!
//! ## Hot-path contract
//! Constructors (`new`, `bundled`, `from_path`, `make_kinematics`, `Ik::new`, …) may allocate.
//! [`Plant::read`], [`Plant::write_joint_targets`], [`Plant::write_gripper`], [`Plant::step`],
//! [`Kinematics`] calls, [`Ik::solve`], [`action_to_ee_target`] and [`CartesianTracker`]'s
//! per-tick methods allocate nothing (checked by `tests/no_alloc.rs` with a counting global
//! allocator and MuJoCo's `mju_user_malloc` hook).
#![warn(missing_docs)]
// Index loops over the parallel per-joint arrays read better than zipped iterators.
#![allow(clippy::needless_range_loop)]

pub mod action;
pub mod control;
pub mod drive;
pub mod episode;
pub mod error;
pub mod kinematics;
pub mod metrics;
pub mod mock;
pub mod mujoco_plant;
pub mod plant;
pub mod plant_faults;

// The arm itself (limits, poses, kinematics, IK, the Robot interface) is the arm crate's.
pub use corridor_arm::{ik, limits, pose};
pub use corridor_arm::{ArmLimits, ArmState, CommandError, Ik, IkConfig, IkError, IkReport, IkStatus, Jacobian, Kinematics, PandaDh, Pose, Robot, ARM_DOF};

pub use action::{action_to_ee_target, ActionLimits, EeTarget, GRIPPER_CLOSED, GRIPPER_OPEN};
pub use control::{CartesianTracker, TrackerConfig};
pub use error::{ArmConfigError, SceneError, SimError};
pub use kinematics::MjKinematics;
pub use mock::KinematicPlant;
pub use mujoco_plant::{ArmConfig, MujocoPlant, BUNDLED_MJCF};
pub use plant_faults::{FaultKind, FaultSpec, PerturbConfig, Perturbed};
pub use plant::{Plant, PlantState};

// The tasks (ids, scenes, geometry, success predicates, the scripted expert) are the task
// library's.
pub use corridor_tasks::{geometry, rng, Scene, StepConfig, StepExpert, Task, WorldView};

/// Chunk-step (action) rate of the expert and of the recorded datasets, in Hz: the script's.
pub const CHUNK_STEP_HZ: f64 = corridor_tasks::STEP_HZ;
