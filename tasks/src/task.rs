//! The tasks: ids, names, instructions, time limits, seeded scenes and success predicates.
use core::f64::consts::PI;

use corridor::msg::task as task_id;
use corridor_arm::{ArmLimits, Pose, ARM_DOF};
use nalgebra::Vector3;

use crate::geometry::{self, BIN_INNER_HALF, CUBE_HALF, CUBE_YAW_MAX, IN_BIN_MAX_Z, ON_TABLE_MAX_Z, PUSH_TOL, REACH_TOL, RELEASED_WIDTH};
use crate::rng::Rng;
use crate::view::WorldView;

/// The three tasks. The discriminant is the task id carried in observations
/// (`Observation::task_id`) and datasets (`task_index`), as the wire contract numbers and
/// names them (`corridor::msg::task`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Task {
    /// Move the TCP to a random point.
    Reach = task_id::REACH as u8,
    /// Push the cube onto a goal on the table.
    Push = task_id::PUSH as u8,
    /// Pick the cube up and place it in the bin.
    PickPlace = task_id::PICK_PLACE as u8,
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

    /// Task from an observation's `task_id` (a `u32` on the wire).
    pub fn from_task_id(id: u32) -> Option<Task> {
        u8::try_from(id).ok().and_then(Task::from_id)
    }

    /// Short name (`reach`, `push`, `pick_place`).
    pub const fn name(self) -> &'static str {
        task_id::NAMES[self as usize]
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

    /// Seeded initial conditions: the arm at `home` plus ±0.05 rad per joint (kept inside the
    /// Panda's limits), the cube on the table at a random position and yaw, and the task's goal.
    pub fn sample_scene(self, seed: u64, home: &[f64; ARM_DOF]) -> Scene {
        let mut rng = Rng::new(seed, 0x5CE0E ^ u64::from(self.id()));
        let limits = ArmLimits::panda();
        let mut q0 = *home;
        for (i, q) in q0.iter_mut().enumerate() {
            *q = (*q + rng.uniform(-0.05, 0.05)).clamp(limits.q_min[i] + 0.01, limits.q_max[i] - 0.01);
        }
        let cube_rot = geometry::yaw(rng.uniform(-CUBE_YAW_MAX, CUBE_YAW_MAX));
        let (cube, goal) = match self {
            Task::Reach => {
                let cube = Vector3::new(rng.uniform(0.45, 0.6), rng.uniform(-0.2, 0.2), CUBE_HALF);
                let goal = Vector3::new(rng.uniform(0.35, 0.62), rng.uniform(-0.25, 0.25), rng.uniform(0.08, 0.40));
                (cube, goal)
            }
            Task::Push => {
                let cube = Vector3::new(rng.uniform(0.42, 0.58), rng.uniform(-0.12, 0.12), CUBE_HALF);
                let mut goal = cube;
                // Redraw the direction until the goal is on the reachable part of the table
                // (bounded: after 64 draws the last one stands).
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

    /// Success predicate on a view of the world.
    pub fn is_success(self, w: &WorldView) -> bool {
        match self {
            Task::Reach => (w.ee.pos - w.goal).norm() < REACH_TOL,
            Task::Push => {
                let d = (w.object.pos.xy() - w.goal.xy()).norm();
                d < PUSH_TOL && w.object.pos.z < ON_TABLE_MAX_Z
            }
            Task::PickPlace => {
                let d = w.object.pos - w.goal;
                d.x.abs() < BIN_INNER_HALF && d.y.abs() < BIN_INNER_HALF && w.object.pos.z < IN_BIN_MAX_Z && w.gripper_width > RELEASED_WIDTH
            }
        }
    }
}

impl core::fmt::Display for Task {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Initial conditions of an episode (drawn by [`Task::sample_scene`] from a seed).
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

#[cfg(test)]
mod tests {
    use super::*;
    use corridor_arm::PANDA_HOME;

    #[test]
    fn ids_and_names_round_trip() {
        for t in Task::ALL {
            assert_eq!(Task::from_id(t.id()), Some(t));
            assert_eq!(Task::from_task_id(u32::from(t.id())), Some(t));
            assert_eq!(Task::from_name(t.name()), Some(t));
        }
        assert_eq!(Task::from_task_id(3), None);
        assert_eq!(Task::from_task_id(256), None, "no wrap-around to reach");
        assert_eq!(Task::from_name("pick-place"), None);
    }

    #[test]
    fn scenes_are_seeded_and_in_range() {
        for t in Task::ALL {
            for seed in 0..200 {
                let s = t.sample_scene(seed, &PANDA_HOME);
                assert_eq!(s, t.sample_scene(seed, &PANDA_HOME));
                assert!(ArmLimits::panda().contains(&s.q0, 0.0));
                assert!((s.object.pos.z - CUBE_HALF).abs() < 1e-12, "the cube rests on the table");
                if t == Task::Push {
                    let d = (s.goal.xy() - s.object.pos.xy()).norm();
                    assert!((0.10..=0.16).contains(&d), "push goal {d} m from the cube");
                }
                if t == Task::PickPlace {
                    assert!((s.goal.y - s.object.pos.y).abs() >= 0.12, "bin on the other side");
                }
            }
            assert_ne!(t.sample_scene(1, &PANDA_HOME), t.sample_scene(2, &PANDA_HOME));
        }
    }

    #[test]
    fn success_predicates() {
        let mut w = WorldView { gripper_width: 0.08, ..WorldView::default() };
        w.goal = Vector3::new(0.5, 0.1, 0.2);
        w.ee.pos = w.goal + Vector3::new(0.0, 0.019, 0.0);
        assert!(Task::Reach.is_success(&w));
        w.ee.pos.y += 0.002;
        assert!(!Task::Reach.is_success(&w));

        w.goal.z = 0.0;
        w.object.pos = w.goal + Vector3::new(0.029, 0.0, CUBE_HALF);
        assert!(Task::Push.is_success(&w));
        w.object.pos.z = 0.1; // lifted, not pushed
        assert!(!Task::Push.is_success(&w));

        w.object.pos = w.goal + Vector3::new(0.07, -0.07, geometry::BIN_FLOOR_Z + CUBE_HALF);
        assert!(Task::PickPlace.is_success(&w));
        w.gripper_width = 2.0 * CUBE_HALF; // still held
        assert!(!Task::PickPlace.is_success(&w));
    }
}

// Every id of the wire contract is a task here, and no more.
const _: () = assert!(Task::ALL.len() == task_id::COUNT);
