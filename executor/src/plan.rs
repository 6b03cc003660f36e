//! The plan: the accepted chunk resolved to world-frame waypoints, their due times, and joint
//! targets solved ahead within a per-tick IK budget. Sized at compile time (T_MAX waypoints);
//! nothing here allocates.

use corridor::msg::PLAN_COLS;
use corridor::{ActionChunk, K_MAX, T_MAX, V3};
use corridor_arm::{pose::rot_exp, ArmLimits, Ik, IkStatus, Kinematics, Pose, ARM_DOF};
use nalgebra::{UnitQuaternion, Vector3};

use crate::fault::Fault;
use corridor::FaultClass;

/// How far each joint may move between consecutive waypoints: its velocity limit times the
/// chunk step, where the arm has a velocity envelope the envelope's speed at the end of the
/// move nearer the limit it moves toward (the slowest point of the move).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepLimit {
    limits: ArmLimits,
    step_s: f64,
}

impl StepLimit {
    /// `step_s` seconds of motion within `limits`.
    pub fn new(limits: &ArmLimits, step_s: f64) -> Self {
        Self { limits: *limits, step_s }
    }

    /// The same limits over `steps` chunk steps.
    pub fn times(&self, steps: f64) -> Self {
        Self { step_s: self.step_s * steps, ..*self }
    }

    /// Whether the joint waypoint `b` follows `a` within the limit. A larger jump is an IK
    /// branch flip or a motion the joints cannot follow; either would reach the motion
    /// generator as a dash at the limits (or a stop at a joint limit).
    pub fn allows(&self, a: &[f64; ARM_DOF], b: &[f64; ARM_DOF]) -> bool {
        (0..ARM_DOF).all(|j| {
            let d = b[j] - a[j];
            let speed = if d >= 0.0 { self.limits.qd_bounds_at(j, a[j].max(b[j])).1 } else { -self.limits.qd_bounds_at(j, a[j].min(b[j])).0 };
            d.abs() <= speed * self.step_s
        })
    }
}

/// A chunk about to replace the plan: waypoints integrated and the first joint targets solved,
/// but nothing committed. Built in place in the executor's scratch space.
#[derive(Debug, Clone)]
pub struct Draft {
    /// Steps.
    pub t: usize,
    /// Steps dropped as past (the plan starts at this one).
    pub skip: usize,
    /// Time step 0 starts (ns).
    pub start_ns: u64,
    /// The plan starts in motion (a splice), not from standstill.
    pub moving: bool,
    /// The pose the waypoints are integrated from (where step 0 starts).
    pub base: Pose,
    /// World-frame waypoint positions.
    pub pos: [Vector3<f64>; T_MAX],
    /// World-frame waypoint orientations.
    pub rot: [UnitQuaternion<f64>; T_MAX],
    /// Joint targets of the first one or two waypoints from `skip`.
    pub q_first: [[f64; ARM_DOF]; 2],
    /// How many of `q_first` are solved.
    pub n_first: usize,
    /// The planned Δp (T×3) and the anchors (K×3) as f64.
    pub dp: [V3; T_MAX],
    /// Anchors.
    pub anchors: [V3; K_MAX],
    /// Anchor count.
    pub k: usize,
}

impl Draft {
    /// An empty draft (the executor keeps one for its lifetime).
    pub fn new() -> Self {
        Self {
            t: 0,
            skip: 0,
            start_ns: 0,
            moving: false,
            base: Pose::identity(),
            pos: [Vector3::zeros(); T_MAX],
            rot: [UnitQuaternion::identity(); T_MAX],
            q_first: [[0.0; ARM_DOF]; 2],
            n_first: 0,
            dp: [[0.0; 3]; T_MAX],
            anchors: [[0.0; 3]; K_MAX],
            k: 0,
        }
    }

    /// World-frame waypoints of `c` integrated from `from` (LIBERO-style deltas: position
    /// added, rotation left-multiplied in the world frame).
    pub fn integrate(&mut self, c: &ActionChunk, from: &Pose) {
        self.t = c.t as usize;
        let (t, k) = c.planned_and_anchors(&mut self.dp, &mut self.anchors);
        self.k = k;
        self.base = *from;
        let mut pos = from.pos;
        let mut rot = from.rot;
        for i in 0..t {
            let d = c.dpos(i);
            let r = c.drot(i);
            pos += Vector3::new(d[0], d[1], d[2]);
            rot = rot_exp(&Vector3::new(r[0], r[1], r[2])) * rot;
            self.pos[i] = pos;
            self.rot[i] = rot;
        }
    }

    /// IK for the first one or two waypoints from `skip`, warm-started at `seed`, within
    /// `budget` iterations each. A start that needs more iterations is kept as progressing (its
    /// target is set when it converges); an unreachable one refuses the chunk.
    /// `max_step`: the largest joint change per chunk step.
    pub fn solve_first<K: Kinematics + ?Sized>(&mut self, ik: &mut Ik, kin: &mut K, seed: &[f64; ARM_DOF], budget: usize, max_step: &StepLimit) -> Result<(), Fault> {
        self.n_first = if self.skip + 1 < self.t { 2 } else { 1 };
        // Only converged solutions are waypoints to compare (a partial one is on its way).
        let mut base_converged = true; // the seed: the command in force
        for j in 0..self.n_first {
            let s = if j == 0 { *seed } else { self.q_first[0] };
            let target = Pose { pos: self.pos[self.skip + j], rot: self.rot[self.skip + j] };
            let converged = match ik.solve_with_budget(kin, &target, &s, &mut self.q_first[j], budget) {
                Ok(rep) if rep.status == IkStatus::Converged => true,
                Ok(rep) if rep.status == IkStatus::Progressing => false,
                _ => return Err(Fault::Class(FaultClass::IkFailure)),
            };
            // The first waypoint is compared with the command in force now, which has moved on
            // since the observation the chunk was integrated from: allow the steps in between
            // (the ones dropped as past, plus the one in progress).
            let steps = if j == 0 { (self.skip + 2) as f64 } else { 1.0 };
            if converged && base_converged && !max_step.times(steps).allows(&s, &self.q_first[j]) {
                return Err(Fault::Class(FaultClass::IkDiscontinuity));
            }
            base_converged = converged;
        }
        Ok(())
    }
}

impl Default for Draft {
    fn default() -> Self {
        Self::new()
    }
}

/// The chunk being executed.
#[derive(Debug, Clone)]
pub struct Plan {
    /// A chunk is being executed.
    pub active: bool,
    /// Its sequence number.
    pub seq: u64,
    /// Steps.
    pub t: usize,
    period_ns: u64,
    /// Time step 0 starts; step i is due (its waypoint reached) at `start_ns + (i+1)·period`,
    /// except after a start from standstill, where the plan's clock ramps up (`ramp_ns`).
    start_ns: u64,
    /// Duration of the linear speed ramp from rest (0 when the plan starts in motion).
    ramp_ns: u64,
    /// When the chunk was spliced in.
    splice_ns: u64,
    /// First step executed.
    pub first: usize,
    /// Index of the step being executed (its waypoint is the motion target).
    pub next: usize,
    /// The motion generator tracks step `next`.
    pub target_set: bool,
    /// The pose step 0 starts from (the waypoints are integrated from it).
    base: Pose,
    pos: [Vector3<f64>; T_MAX],
    rot: [UnitQuaternion<f64>; T_MAX],
    grip: [f64; T_MAX],
    /// The chunk's rows as it sent them (columns `..PLAN_COLS`): what observations report of
    /// the plan, and what a real-time-chunking chunk's frozen steps are checked against.
    rows: [[f32; PLAN_COLS]; T_MAX],
    q: [[f64; ARM_DOF]; T_MAX],
    /// Waypoints `first..solved` have joint targets; `ik_q` is the partial solution of `solved`.
    solved: usize,
    ik_q: [f64; ARM_DOF],
    q_before: [f64; ARM_DOF],
    /// Planned Δp, for the corridor monitor.
    pub dp: [V3; T_MAX],
    /// Anchors, for the corridor monitor.
    pub anchors: [V3; K_MAX],
    /// Anchor count.
    pub k: usize,
    /// The monitor has this chunk loaded.
    pub monitor_loaded: bool,
    /// First step the monitor checks (later than `first + 1` after a start from standstill).
    pub monitor_from: usize,
    /// δ_chunk (m).
    pub delta: f64,
    /// Largest joint change between consecutive waypoints.
    max_step: StepLimit,
}

/// A motion target for the step in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Joint waypoint.
    pub q: [f64; ARM_DOF],
    /// Joint velocity at the waypoint.
    pub qd: [f64; ARM_DOF],
    /// Time left to reach it (s), at least one control period.
    pub remaining_s: f64,
    /// Gripper command of the step.
    pub grip: f64,
}

impl Plan {
    /// No chunk.
    pub fn new() -> Self {
        Self {
            active: false,
            seq: 0,
            t: 0,
            period_ns: 1,
            start_ns: 0,
            ramp_ns: 0,
            splice_ns: 0,
            first: 0,
            next: 0,
            target_set: false,
            base: Pose::identity(),
            pos: [Vector3::zeros(); T_MAX],
            rot: [UnitQuaternion::identity(); T_MAX],
            grip: [-1.0; T_MAX],
            rows: [[0.0; PLAN_COLS]; T_MAX],
            q: [[0.0; ARM_DOF]; T_MAX],
            solved: 0,
            ik_q: [0.0; ARM_DOF],
            q_before: [0.0; ARM_DOF],
            dp: [[0.0; 3]; T_MAX],
            anchors: [[0.0; 3]; K_MAX],
            k: 0,
            monitor_loaded: false,
            monitor_from: 0,
            delta: 0.0,
            max_step: StepLimit::new(&ArmLimits::panda(), 0.0),
        }
    }

    /// When step `i`'s waypoint is due (ns).
    pub fn due(&self, i: usize) -> u64 {
        if self.ramp_ns == 0 || i < self.first {
            return self.start_ns + (i as u64 + 1) * self.period_ns;
        }
        // From rest, the plan's own clock s(t) accelerates linearly to real time over the ramp
        // (s = t²/2T_r, then t − T_r/2), so the first waypoints do not demand a speed step the
        // arm's acceleration limits cannot give; past the ramp the plan runs T_r/2 late.
        let head = self.first as u64 * self.period_ns;
        let s = ((i - self.first) as u64 + 1) * self.period_ns;
        let tr = self.ramp_ns as f64;
        let t = if (s as f64) <= tr / 2.0 { (2.0 * tr * s as f64).sqrt() } else { s as f64 + tr / 2.0 };
        self.start_ns + head + t as u64
    }

    /// When the last waypoint is due (ns).
    pub fn end_ns(&self) -> u64 {
        self.due(self.t.saturating_sub(1))
    }

    /// Stitching: the step a chunk computed from the observation at `obs_ns` starts at, and
    /// its time base. In motion, the steps whose time has passed are dropped, but never more
    /// than the current plan covered (steps after its end were executed by nobody); from
    /// standstill, the first step, starting now.
    pub fn splice_point(&self, moving: bool, obs_ns: u64, now_ns: u64, period: u64) -> (usize, u64) {
        if !moving {
            return (0, now_ns);
        }
        let horizon = now_ns.min(self.end_ns().max(obs_ns));
        let passed = (horizon.saturating_sub(obs_ns) / period) as usize;
        let passed_now = (now_ns.saturating_sub(obs_ns) / period) as usize;
        let start = if passed_now > passed { now_ns - passed as u64 * period } else { obs_ns };
        (passed, start)
    }

    /// Replace the plan with `d` (accepted chunk `c`). `q_before`: the command at the splice;
    /// `ramp_ns`: the speed ramp from standstill; `grace`: steps not checked after it.
    #[allow(clippy::too_many_arguments)]
    pub fn load(&mut self, c: &ActionChunk, d: &Draft, now_ns: u64, q_before: &[f64; ARM_DOF], ramp_ns: u64, grace: usize, delta: f64, max_step: &StepLimit) {
        self.max_step = *max_step;
        let (t, skip) = (d.t, d.skip);
        self.active = true;
        self.seq = c.seq;
        self.t = t;
        self.period_ns = c.step_period_ns;
        self.start_ns = d.start_ns;
        self.ramp_ns = if d.moving { 0 } else { ramp_ns };
        self.splice_ns = now_ns;
        self.first = skip;
        self.next = skip;
        self.target_set = false;
        self.base = d.base;
        self.pos[..t].copy_from_slice(&d.pos[..t]);
        self.rot[..t].copy_from_slice(&d.rot[..t]);
        for i in 0..t {
            self.grip[i] = c.actions[i][corridor::msg::layout::GRIPPER] as f64;
            self.rows[i].copy_from_slice(&c.actions[i][..PLAN_COLS]);
        }
        self.q[skip] = d.q_first[0];
        if d.n_first == 2 {
            self.q[skip + 1] = d.q_first[1];
        }
        self.solved = skip + d.n_first;
        self.ik_q = d.q_first[d.n_first - 1];
        self.q_before = *q_before;
        self.dp[..t].copy_from_slice(&d.dp[..t]);
        self.anchors[..d.k].copy_from_slice(&d.anchors[..d.k]);
        self.k = d.k;
        self.monitor_loaded = false;
        // The step in progress at a splice is partial, so checks start at the next one; from
        // standstill the arm also needs a few steps to reach the plan's speed within its
        // acceleration and jerk limits, which the plan (written for an arm in motion) ignores.
        self.monitor_from = skip + 1 + if d.moving { 0 } else { grace };
        self.delta = delta;
    }

    /// The pose step `i` starts from: the waypoint of step `i − 1`, or the base for step 0.
    pub fn start_of(&self, i: usize) -> Pose {
        match i.checked_sub(1) {
            Some(j) if j < self.t => Pose { pos: self.pos[j], rot: self.rot[j] },
            _ => self.base,
        }
    }

    /// Row `i` of the chunk as it was sent (columns `..PLAN_COLS`).
    pub fn row(&self, i: usize) -> &[f32; PLAN_COLS] {
        &self.rows[i]
    }

    /// The chunk step period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Steps left after the one in progress, as a fraction of the chunk.
    pub fn left_fraction(&self) -> f64 {
        self.t.saturating_sub(self.next) as f64 / self.t.max(1) as f64
    }

    /// The motion target for step `next` at `now_ns`, or `None` while its IK is still behind.
    pub fn target(&self, now_ns: u64, control_period_ns: u64) -> Option<Target> {
        self.target_at(self.next, now_ns, control_period_ns)
    }

    /// [`Plan::target`] for waypoint `i` (a prediction of the target the plan will set then).
    pub fn target_at(&self, i: usize, now_ns: u64, control_period_ns: u64) -> Option<Target> {
        if i >= self.t || i >= self.solved {
            return None;
        }
        let mut qd = [0.0; ARM_DOF];
        if i + 1 < self.t && i + 1 < self.solved {
            // Central difference over the waypoints' actual due times (which the start ramp
            // stretches); before the first waypoint comes the command at the splice.
            let (q_prev, t_prev) = if i > self.first { (&self.q[i - 1], self.due(i - 1)) } else { (&self.q_before, self.splice_ns) };
            let span = self.due(i + 1).saturating_sub(t_prev).max(1) as f64 * 1e-9;
            for j in 0..ARM_DOF {
                qd[j] = (self.q[i + 1][j] - q_prev[j]) / span;
            }
        }
        // At least one control period: a waypoint already due (IK was late) gets a smooth
        // catch-up, not a time-optimal dash at the limits.
        let remaining_s = (self.due(i).saturating_sub(now_ns).max(control_period_ns)) as f64 * 1e-9;
        Some(Target { q: self.q[i], qd, remaining_s, grip: self.grip[i] })
    }

    /// Solve the next unsolved waypoint within `iters` IK iterations (called once per tick).
    /// `Err(IkDiscontinuity)` truncates the plan before that waypoint (keep executing);
    /// `Err(IkFailure)` means stop.
    pub fn solve_ahead<K: Kinematics + ?Sized>(&mut self, ik: &mut Ik, kin: &mut K, iters: usize) -> Result<(), Fault> {
        if self.solved >= self.t {
            return Ok(());
        }
        let i = self.solved;
        let target = Pose { pos: self.pos[i], rot: self.rot[i] };
        let seed = self.ik_q;
        let mut out = [0.0; ARM_DOF];
        match ik.solve_with_budget(kin, &target, &seed, &mut out, iters) {
            Ok(rep) => match rep.status {
                IkStatus::Converged => {
                    let prev = if i > self.first { self.q[i - 1] } else { self.q_before };
                    if !self.max_step.allows(&prev, &out) {
                        // The plan ends at the last waypoint the joints can follow: it has no
                        // successor, so the arm comes to rest there (or the next chunk takes
                        // over) instead of dashing at its limits.
                        self.t = i;
                        return Err(Fault::Class(FaultClass::IkDiscontinuity));
                    }
                    self.q[i] = out;
                    self.ik_q = out;
                    self.solved += 1;
                    Ok(())
                }
                IkStatus::Progressing => {
                    self.ik_q = out;
                    Ok(())
                }
                IkStatus::Unreachable(_) => Err(Fault::Class(FaultClass::IkFailure)),
            },
            Err(_) => Err(Fault::Class(FaultClass::IkFailure)),
        }
    }
}

impl Default for Plan {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_step_limit_follows_the_velocity_envelope() {
        let panda = StepLimit::new(&ArmLimits::panda(), 0.05);
        let fr3 = StepLimit::new(&ArmLimits::fr3(), 0.05);
        let a = [0.0, 0.0, 0.0, -1.5, 0.0, 2.0, 0.0];
        let mut b = a;
        // Far from the limits: the constant limits (Panda 2.175, FR3 2.62 rad/s on joint 1).
        b[0] = 0.1;
        assert!(panda.allows(&a, &b) && fr3.allows(&a, &b));
        b[0] = 0.12;
        assert!(!panda.allows(&a, &b) && fr3.allows(&a, &b));
        assert!(panda.times(2.0).allows(&a, &b));
        // Into the FR3's joint 5 limit: at 2.70 rad its envelope allows about 1.58 rad/s.
        let (mut c, mut d) = (a, a);
        c[4] = 2.62;
        d[4] = 2.70;
        let speed = ArmLimits::fr3().qd_bounds_at(4, 2.70).1;
        assert!(speed < 0.08 / 0.05 && speed > 0.06 / 0.05, "{speed}");
        assert!(!fr3.allows(&c, &d), "0.08 rad in 50 ms toward the limit");
        assert!(fr3.allows(&d, &c), "the same move away from it");
        d[4] = 2.68;
        assert!(fr3.allows(&c, &d));
        // Where the envelope has closed, no move toward the limit at all.
        let e = ArmLimits::fr3().envelope.unwrap()[4];
        d[4] = e.upper - 0.5 * e.offset * e.offset / (2.0 * e.deceleration);
        c[4] = d[4] - 1e-4;
        assert!(!fr3.allows(&c, &d) && fr3.allows(&d, &c));
    }
}
