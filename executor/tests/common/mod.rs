//! Test harness: the executor on the kinematic mock arm in simulated time, with a scripted
//! "policy" that answers observations with straight-line chunks after a configurable latency.
#![allow(dead_code, clippy::unwrap_used)]

use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::{ActionChunk, AnchorSelector, Observation};
use corridor_executor::{Executor, ExecutorConfig, Fault, State};
use corridor_arm::{KinematicArm, Robot, ARM_DOF};

pub const T: usize = 50;
pub const STEP_NS: u64 = 50_000_000;

/// A chunk answering `obs`: `T` steps at `vel` (m/s) along world axes, gripper open.
pub fn line_chunk(obs: &Observation, seq: u64, vel: [f64; 3]) -> ActionChunk {
    corridor_executor::scripted::velocity_chunk(obs, seq, STEP_NS, T, |_| vel, &mut AnchorSelector::new()).unwrap()
}

/// One recorded tick of the commanded stream.
#[derive(Clone, Copy, Debug)]
pub struct Rec {
    pub t_ns: u64,
    pub q: [f64; ARM_DOF],
    pub state: State,
}

/// Drives an executor in simulated time.
pub struct Sim<P: Robot> {
    pub ex: Executor<P>,
    pub now: u64,
    pub seq: u64,
    /// Chunks in flight: (delivery time, chunk).
    pub inbox: Vec<(u64, ActionChunk)>,
    pub latency_ns: u64,
    /// Answer requests with this velocity; `None`: the policy is silent.
    pub policy_vel: Option<[f64; 3]>,
    pub rec: Vec<Rec>,
    pub rejected: Vec<Fault>,
}

pub fn mock_sim(cfg: ExecutorConfig) -> Sim<KinematicArm> {
    Sim::new(cfg, KinematicArm::new(0.001))
}

impl<P: Robot> Sim<P> {
    pub fn new(cfg: ExecutorConfig, plant: P) -> Self {
        Self::from_executor(Executor::new(cfg, plant, 1_000_000_000).unwrap())
    }

    /// Around an executor whose clock starts at 1 s.
    pub fn from_executor(ex: Executor<P>) -> Self {
        Self { ex, now: 1_000_000_000, seq: 1, inbox: Vec::new(), latency_ns: 30_000_000, policy_vel: Some([0.05, 0.0, 0.0]), rec: Vec::new(), rejected: Vec::new() }
    }

    /// Run `n` ticks.
    pub fn run(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    /// Run until `pred` or `max` ticks; returns whether `pred` held.
    pub fn run_until(&mut self, max: usize, mut pred: impl FnMut(&Self) -> bool) -> bool {
        for _ in 0..max {
            self.step();
            if pred(self) {
                return true;
            }
        }
        false
    }

    pub fn step(&mut self) {
        // deliver at most one chunk per tick, in arrival order
        if let Some(i) = self.inbox.iter().position(|(t, _)| *t <= self.now) {
            let (_, c) = self.inbox.remove(i);
            if let Err(f) = self.ex.offer_chunk(&c, self.now) {
                self.rejected.push(f);
            }
        }
        let info = self.ex.tick(self.now);
        if info.observation_due {
            let obs = *self.ex.observation();
            if obs.flags & OBS_FLAG_REQUEST_CHUNK != 0 && self.inbox.is_empty() {
                if let Some(v) = self.policy_vel {
                    let c = line_chunk(&obs, self.seq, v);
                    self.seq += 1;
                    self.inbox.push((self.now + self.latency_ns, c));
                }
            }
        }
        self.rec.push(Rec { t_ns: self.now, q: self.ex.command().q, state: info.state });
        self.now += self.ex.period_ns();
    }

    pub fn ee(&self) -> [f64; 3] {
        let p = self.ex.arm_state().ee.pos;
        [p.x, p.y, p.z]
    }
}

/// Finite-difference velocity, acceleration and jerk of the commanded stream stay within the
/// arm's limits (with a 0.1 % numerical margin); position within its range. Returns the worst
/// ratio to the limit of each derivative.
pub fn check_limits(rec: &[Rec], limits: &corridor_arm::ArmLimits, dt: f64) -> [f64; 4] {
    let mut worst = [0.0f64; 4];
    for r in rec {
        for j in 0..ARM_DOF {
            assert!(r.q[j] >= limits.q_min[j] - 1e-9 && r.q[j] <= limits.q_max[j] + 1e-9, "position limit joint {j} at {}", r.t_ns);
            let mid = 0.5 * (limits.q_max[j] + limits.q_min[j]);
            let half = 0.5 * (limits.q_max[j] - limits.q_min[j]);
            worst[0] = worst[0].max((r.q[j] - mid).abs() / half);
        }
    }
    for w in rec.windows(4) {
        for j in 0..ARM_DOF {
            let v = (w[3].q[j] - w[2].q[j]) / dt;
            let a = (w[3].q[j] - 2.0 * w[2].q[j] + w[1].q[j]) / (dt * dt);
            let jk = (w[3].q[j] - 3.0 * w[2].q[j] + 3.0 * w[1].q[j] - w[0].q[j]) / (dt * dt * dt);
            let rv = v.abs() / limits.qd_max[j];
            let ra = a.abs() / limits.qdd_max[j];
            let rj = jk.abs() / limits.qddd_max[j];
            assert!(rv <= 1.001, "velocity limit joint {j} at {}: {v}", w[3].t_ns);
            assert!(ra <= 1.001, "acceleration limit joint {j} at {}: {a}", w[3].t_ns);
            assert!(rj <= 1.001, "jerk limit joint {j} at {}: {jk}", w[3].t_ns);
            worst[1] = worst[1].max(rv);
            worst[2] = worst[2].max(ra);
            worst[3] = worst[3].max(rj);
        }
    }
    worst
}
