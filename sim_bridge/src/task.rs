//! Tasks: ids, instructions, seeded initial conditions, time limits and success predicates.
use core::f64::consts::PI;

use nalgebra::{UnitQuaternion, Vector3};

use crate::limits::{ArmLimits, ARM_DOF};
use crate::plant::{PlantState, Scene};
use crate::pose::Pose;
use crate::rng::Rng;

/// Half edge of the bundled cube [m].
pub const CUBE_HALF: f64 = 0.025;
/// Inner half width of the bundled bin [m] (walls at ±0.076, 4 mm thick).
pub const BIN_INNER_HALF: f64 = 0.072;
/// Reach success radius [m].
pub const REACH_TOL: f64 = 0.02;
/// Push success radius (cube centre to goal, in the table plane) [m].
pub const PUSH_TOL: f64 = 0.03;

/// The three tasks. The discriminant is the task id carried in observations and datasets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Task {
    /// Move the TCP to a random point.
    Reach = 0,
    /// Push the cube into a goal region on the table.
    Push = 1,
    /// Pick the cube up and place it in the bin.
    PickPlace = 2,
}

impl Task {
    /// All tasks, in id order.
    pub const ALL: [Task; 3] = [Task::Reach, Task::Push, Task::PickPlace];

    /// Task id (reach = 0, push = 1, pick_place = 2).
    pub const fn id(self) -> u8 {
        self as u8
    }

    /// Task from its id.
    pub const fn from_id(id: u8) -> Option<Task> {
        match id {
            0 => Some(Task::Reach),
            1 => Some(Task::Push),
            2 => Some(Task::PickPlace),
            _ => None,
        }
    }

    /// Short name (`reach`, `push`, `pick_place`).
    pub const fn name(self) -> &'static str {
        match self {
            Task::Reach => "reach",
            Task::Push => "push",
            Task::PickPlace => "pick_place",
        }
    }

    /// Task from its short name.
    pub fn from_name(name: &str) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Language instruction.
    pub const fn instruction(self) -> &'static str {
        match self {
            Task::Reach => "reach the green target with the gripper",
            Task::Push => "push the red cube onto the green goal",
            Task::PickPlace => "pick up the red cube and place it in the blue bin",
        }
    }

    /// Episode time limit [s].
    pub const fn time_limit(self) -> f64 {
        match self {
            Task::Reach => 6.0,
            Task::Push => 16.0,
            Task::PickPlace => 16.0,
        }
    }

    /// Seeded initial conditions: the arm at `home` plus ±0.05 rad per joint, the cube on the
    /// table at a random position and yaw, and the task's goal.
    pub fn sample_scene(self, seed: u64, home: &[f64; ARM_DOF]) -> Scene {
        let mut rng = Rng::new(seed, 0x5CE0E ^ u64::from(self.id()));
        let limits = ArmLimits::panda();
        let mut q0 = *home;
        for (i, q) in q0.iter_mut().enumerate() {
            *q = (*q + rng.uniform(-0.05, 0.05)).clamp(limits.q_min[i] + 0.01, limits.q_max[i] - 0.01);
        }
        let yaw = rng.uniform(-PI / 4.0, PI / 4.0);
        let cube_rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        let (cube, goal) = match self {
            Task::Reach => {
                let cube = Vector3::new(rng.uniform(0.45, 0.6), rng.uniform(-0.2, 0.2), CUBE_HALF);
                let goal = Vector3::new(rng.uniform(0.35, 0.62), rng.uniform(-0.25, 0.25), rng.uniform(0.08, 0.40));
                (cube, goal)
            }
            Task::Push => {
                let cube = Vector3::new(rng.uniform(0.42, 0.58), rng.uniform(-0.12, 0.12), CUBE_HALF);
                let mut goal = cube;
                for _ in 0..64 {
                    let th = rng.uniform(-PI, PI);
                    let d = rng.uniform(0.10, 0.16);
                    let g = Vector3::new(cube.x + d * th.cos(), cube.y + d * th.sin(), 0.0);
                    goal = g;
                    if (0.35..=0.66).contains(&g.x) && (-0.22..=0.22).contains(&g.y) {
                        break;
                    }
                }
                (cube, goal)
            }
            Task::PickPlace => {
                let side = if rng.unit() < 0.5 { -1.0 } else { 1.0 };
                let cube = Vector3::new(rng.uniform(0.42, 0.58), side * rng.uniform(0.0, 0.12), CUBE_HALF);
                let bin = Vector3::new(rng.uniform(0.42, 0.58), -side * rng.uniform(0.12, 0.2), 0.0);
                (cube, bin)
            }
        };
        Scene { task: self, seed, q0, object: Pose { pos: cube, rot: cube_rot }, goal }
    }

    /// Success predicate on the simulator state.
    pub fn is_success(self, s: &PlantState) -> bool {
        match self {
            Task::Reach => (s.arm.ee.pos - s.goal).norm() < REACH_TOL,
            Task::Push => {
                let d = (s.object.pos.xy() - s.goal.xy()).norm();
                d < PUSH_TOL && s.object.pos.z < CUBE_HALF + 0.015
            }
            Task::PickPlace => {
                let d = s.object.pos - s.goal;
                d.x.abs() < BIN_INNER_HALF
                    && d.y.abs() < BIN_INNER_HALF
                    && s.object.pos.z < 0.06
                    && s.gripper_width() > 2.0 * CUBE_HALF + 0.005
            }
        }
    }
}

impl core::fmt::Display for Task {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}
