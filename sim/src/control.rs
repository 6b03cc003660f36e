//! Per-tick tracking of a Cartesian EE target: Cartesian interpolation over one chunk step,
//! warm-started IK each tick, and a joint-velocity clamp. This is what the demonstrations are
//! recorded with; the executor replaces the clamp with Ruckig.
use crate::ik::{Ik, IkReport, IkStatus};
use corridor_arm::Kinematics;
use crate::limits::ARM_DOF;
use crate::pose::Pose;

/// Tracker parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// Control ticks per chunk step (50 at 1 kHz and 20 Hz).
    pub ticks_per_step: usize,
    /// IK iterations per tick (warm-started from the previous tick's solution).
    pub ik_iters_per_tick: usize,
    /// Fraction of the arm's velocity limit the joint command may use.
    pub velocity_scale: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self { ticks_per_step: 50, ik_iters_per_tick: 3, velocity_scale: 0.8 }
    }
}

/// Turns chunk-rate EE targets into a tick-rate joint-target stream. Every method after
/// [`CartesianTracker::new`] allocates nothing.
#[derive(Debug)]
pub struct CartesianTracker<K: Kinematics = Box<dyn Kinematics + Send>> {
    kin: K,
    ik: Ik,
    cfg: TrackerConfig,
    dt: f64,
    start: Pose,
    goal: Pose,
    tick: usize,
    q_cmd: [f64; ARM_DOF],
    q_ik: [f64; ARM_DOF],
    last: IkReport,
}

impl<K: Kinematics> CartesianTracker<K> {
    /// Tracker using `kin` and `ik`, ticking every `dt` seconds, commanding from `q0`.
    pub fn new(mut kin: K, ik: Ik, cfg: TrackerConfig, dt: f64, q0: &[f64; ARM_DOF]) -> Self {
        let pose = kin.ee_pose(q0);
        let last = IkReport { status: IkStatus::Converged, iterations: 0, pos_err: 0.0, rot_err: 0.0 };
        Self { kin, ik, cfg, dt, start: pose, goal: pose, tick: cfg.ticks_per_step, q_cmd: *q0, q_ik: *q0, last }
    }

    /// Restarts from joint positions `q` (holding there).
    pub fn reset(&mut self, q: &[f64; ARM_DOF]) {
        self.q_cmd = *q;
        self.q_ik = *q;
        let pose = self.kin.ee_pose(q);
        self.start = pose;
        self.goal = pose;
        self.tick = self.cfg.ticks_per_step;
    }

    /// Starts a new chunk step toward `target`, from the pose of the current command.
    pub fn set_target(&mut self, target: &Pose) {
        self.start = self.kin.ee_pose(&self.q_cmd);
        self.goal = *target;
        self.tick = 0;
    }

    /// Advances one tick and returns the joint targets to write.
    pub fn tick(&mut self) -> &[f64; ARM_DOF] {
        let n = self.cfg.ticks_per_step.max(1);
        if self.tick < n {
            self.tick += 1;
        }
        let s = self.tick as f64 / n as f64;
        let target = Pose {
            pos: self.start.pos.lerp(&self.goal.pos, s),
            rot: self.start.rot.try_slerp(&self.goal.rot, s, 1e-9).unwrap_or(self.goal.rot),
        };
        let seed = self.q_ik;
        if let Ok(r) = self.ik.solve_with_budget(&mut self.kin, &target, &seed, &mut self.q_ik, self.cfg.ik_iters_per_tick) {
            self.last = r;
        }
        let lim = *self.ik.limits();
        for i in 0..ARM_DOF {
            let dmax = lim.qd_max[i] * self.cfg.velocity_scale * self.dt;
            self.q_cmd[i] += (self.q_ik[i] - self.q_cmd[i]).clamp(-dmax, dmax);
        }
        lim.clamp(&mut self.q_cmd, 0.0);
        &self.q_cmd
    }

    /// The current joint command.
    pub fn q_cmd(&self) -> &[f64; ARM_DOF] {
        &self.q_cmd
    }

    /// The commanded EE pose (forward kinematics of the joint command).
    pub fn command_pose(&mut self) -> Pose {
        self.kin.ee_pose(&self.q_cmd)
    }

    /// The last tick's IK report.
    pub fn last_ik(&self) -> &IkReport {
        &self.last
    }

    /// Mutable access to the kinematics.
    pub fn kinematics_mut(&mut self) -> &mut K {
        &mut self.kin
    }
}
