//! Scripted experts: closed-loop waypoint followers per task that emit LIBERO-style 7-D actions
//! (see [`crate::action`]) at the chunk-step rate, with configurable Gaussian action noise.
use core::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{UnitQuaternion, Vector2, Vector3};

use crate::action::{GRIPPER_CLOSED, GRIPPER_OPEN};
use crate::plant::PlantState;
use crate::pose::{rot_error, yaw_of};
use crate::rng::Rng;
use crate::task::{Task, CUBE_HALF};

/// Expert parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertConfig {
    /// Chunk-step rate [Hz].
    pub hz: f64,
    /// Standard deviation of the translation noise added to each action axis [m].
    pub noise_pos: f64,
    /// Standard deviation of the rotation noise added to each action axis [rad].
    pub noise_rot: f64,
    /// Free-space EE speed [m/s].
    pub max_speed: f64,
    /// Pushing speed [m/s].
    pub push_speed: f64,
    /// Near-contact speed (descending onto / lowering the cube) [m/s].
    pub fine_speed: f64,
    /// EE rotation speed [rad/s].
    pub max_rot_speed: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            hz: crate::CHUNK_STEP_HZ,
            noise_pos: 0.001,
            noise_rot: 0.005,
            max_speed: 0.3,
            push_speed: 0.08,
            fine_speed: 0.12,
            max_rot_speed: 1.5,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Approach,
    Descend,
    Close,
    Lift,
    Carry,
    Lower,
    Release,
    Retreat,
    Push,
}

/// The TCP pointing down, fingers along the world y axis (the home orientation).
pub fn down_orientation() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI)
}

/// Height of the TCP above the table when pushing or grasping [m].
const LOW_Z: f64 = CUBE_HALF;
/// Contact distance pusher-centre to cube-centre along the push direction [m].
const PUSH_CONTACT: f64 = CUBE_HALF + 0.012;

/// A scripted expert for one episode.
#[derive(Debug, Clone)]
pub struct Expert {
    task: Task,
    cfg: ExpertConfig,
    rng: Rng,
    phase: Phase,
    phase_steps: u32,
}

impl Expert {
    /// Expert for `task`; `seed` drives its noise (use the episode seed).
    pub fn new(task: Task, cfg: ExpertConfig, seed: u64) -> Self {
        Self { task, cfg, rng: Rng::new(seed, 0x00E4_BE27), phase: Phase::Approach, phase_steps: 0 }
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    fn goto(&mut self, phase: Phase) {
        self.phase = phase;
        self.phase_steps = 0;
    }

    /// The next action `[dpos 3, drot 3, gripper 1]` for the observed state.
    pub fn act(&mut self, s: &PlantState) -> [f64; 7] {
        self.phase_steps += 1;
        let (waypoint, rot, gripper, speed) = match self.task {
            Task::Reach => (s.goal, down_orientation(), GRIPPER_OPEN, self.cfg.max_speed),
            Task::Push => self.push(s),
            Task::PickPlace => self.pick_place(s),
        };
        let step = speed / self.cfg.hz;
        let mut dp = waypoint - s.arm.ee.pos;
        let n = dp.norm();
        if n > step {
            dp *= step / n;
        }
        let rstep = self.cfg.max_rot_speed / self.cfg.hz;
        let mut dr = rot_error(&rot, &s.arm.ee.rot);
        let n = dr.norm();
        if n > rstep {
            dr *= rstep / n;
        }
        let mut a = [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z, gripper];
        for v in a.iter_mut().take(3) {
            *v += self.cfg.noise_pos * self.rng.normal();
        }
        for v in a.iter_mut().skip(3).take(3) {
            *v += self.cfg.noise_rot * self.rng.normal();
        }
        a
    }

    fn push(&mut self, s: &PlantState) -> (Vector3<f64>, UnitQuaternion<f64>, f64, f64) {
        let cube = s.object.pos.xy();
        let to_goal = s.goal.xy() - cube;
        let dist = to_goal.norm();
        let d = if dist > 1e-6 { to_goal / dist } else { Vector2::x() };
        let behind = cube - d * (PUSH_CONTACT + 0.012);
        let ee = s.arm.ee.pos.xy();
        let rel = ee - cube;
        let along = rel.dot(&d);
        let lateral = (rel - d * along).norm();
        let at = |p: Vector2<f64>, z: f64| Vector3::new(p.x, p.y, z);
        let rot = down_orientation();
        let g = GRIPPER_CLOSED;
        match self.phase {
            Phase::Descend => {
                let w = at(behind, LOW_Z);
                if (ee - behind).norm() > 0.02 {
                    self.goto(Phase::Approach);
                } else if (w - s.arm.ee.pos).norm() < 0.006 {
                    self.goto(Phase::Push);
                }
                (w, rot, g, self.cfg.fine_speed)
            }
            Phase::Push => {
                if lateral > 0.015 || along > -CUBE_HALF || s.arm.ee.pos.z > LOW_Z + 0.02 {
                    self.goto(Phase::Approach);
                }
                let w = at(cube - d * PUSH_CONTACT + d * dist.min(0.02), LOW_Z);
                (w, rot, g, self.cfg.push_speed)
            }
            _ => {
                if self.phase != Phase::Approach {
                    self.goto(Phase::Approach);
                }
                let w = at(behind, LOW_Z + 0.08);
                if (ee - behind).norm() < 0.008 && (s.arm.ee.pos.z - w.z).abs() < 0.03 {
                    self.goto(Phase::Descend);
                }
                (w, rot, g, self.cfg.max_speed)
            }
        }
    }

    fn pick_place(&mut self, s: &PlantState) -> (Vector3<f64>, UnitQuaternion<f64>, f64, f64) {
        let cube = s.object.pos;
        let phi = yaw_of(&s.object.rot);
        let psi = phi - FRAC_PI_2 * (phi / FRAC_PI_2).round();
        let grasp_rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), psi) * down_orientation();
        let held = (cube - s.arm.ee.pos).norm() < 0.03 && s.gripper_width() < 2.0 * CUBE_HALF + 0.004;
        let bin = s.goal;
        let above = |p: Vector3<f64>, h: f64| Vector3::new(p.x, p.y, h);
        let (fast, fine) = (self.cfg.max_speed, self.cfg.fine_speed);
        let rot_err = rot_error(&grasp_rot, &s.arm.ee.rot).norm();
        match self.phase {
            Phase::Approach => {
                let w = above(cube, cube.z + 0.10);
                let e = w - s.arm.ee.pos;
                if e.xy().norm() < 0.008 && e.z.abs() < 0.02 && rot_err < 0.05 {
                    self.goto(Phase::Descend);
                }
                (w, grasp_rot, GRIPPER_OPEN, fast)
            }
            Phase::Descend => {
                let w = cube;
                let e = w - s.arm.ee.pos;
                if e.xy().norm() > 0.02 {
                    self.goto(Phase::Approach);
                } else if e.norm() < 0.006 {
                    self.goto(Phase::Close);
                }
                (w, grasp_rot, GRIPPER_OPEN, fine)
            }
            Phase::Close => {
                if self.phase_steps >= 8 {
                    self.goto(Phase::Lift);
                }
                (cube, grasp_rot, GRIPPER_CLOSED, fine)
            }
            Phase::Lift => {
                if !held {
                    self.goto(Phase::Approach);
                }
                let w = above(s.arm.ee.pos, 0.16);
                if s.arm.ee.pos.z > 0.13 {
                    self.goto(Phase::Carry);
                }
                (w, s.arm.ee.rot, GRIPPER_CLOSED, fine)
            }
            Phase::Carry => {
                if !held {
                    self.goto(Phase::Approach);
                }
                let w = above(bin, 0.16);
                if (w - s.arm.ee.pos).xy().norm() < 0.01 {
                    self.goto(Phase::Lower);
                }
                (w, s.arm.ee.rot, GRIPPER_CLOSED, fast)
            }
            Phase::Lower => {
                let w = above(bin, 0.085);
                if (w - s.arm.ee.pos).norm() < 0.01 {
                    self.goto(Phase::Release);
                }
                (w, s.arm.ee.rot, GRIPPER_CLOSED, fine)
            }
            Phase::Release => {
                if self.phase_steps >= 6 {
                    self.goto(Phase::Retreat);
                }
                (s.arm.ee.pos, s.arm.ee.rot, GRIPPER_OPEN, fine)
            }
            Phase::Retreat | Phase::Push => {
                let in_bin = (cube - bin).xy().amax() < crate::task::BIN_INNER_HALF;
                if !in_bin && cube.z < CUBE_HALF + 0.01 && self.phase_steps > 10 {
                    self.goto(Phase::Approach);
                }
                (above(bin, 0.2), down_orientation(), GRIPPER_OPEN, fast)
            }
        }
    }
}
