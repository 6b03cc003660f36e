//! The command stream at the joint limits, under attack: seeded sequences of valid chunks,
//! each re-planned at every observation against the direction of the last, at the largest
//! step the chunk bounds allow, from postures next to the joint limits, with latches and the
//! operator's resets. The arm behind it lags (second order, ωn = 80 rad/s, 2 ms delay) and
//! refuses every write outside its position limits, as the `Robot` trait asks of real arms.
//!
//! What it proves, for the Panda's limits and for the FR3's (position-dependent velocity
//! bounds included): no write is refused, and the velocity, acceleration and jerk of the
//! accepted command stream, by finite differences at the command period, stay within the
//! arm's limits at every tick, every transition (stop, hold, resume, latch, reset) included.
//!
//! The default run (debug, in `cargo test --workspace`) is 50,000 ticks per arm;
//! `CORRIDOR_LIMIT_TICKS=N` sets the ticks per arm, and `make test` runs it again in release
//! with N = 1,000,000 (docs/limits.md has that run's figures).
#![allow(clippy::unwrap_used)]

use corridor::{ActionChunk, AnchorSelector, ChunkLimits, Observation, SelectionMode, T_MAX};
use corridor_arm::{check_gripper, check_joint_targets, ArmLimits, ArmState, CommandError, Kinematics, PandaDh, Pose, Robot, ARM_DOF, PANDA_HOME};
use corridor_executor::{Executor, ExecutorConfig, Fault, State};
use corridor::FaultClass;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT: f64 = 0.001;
/// The arm's delay (ticks) and tracking bandwidth.
const DELAY: usize = 2;
const OMEGA: f64 = 80.0;

/// A lagging arm that refuses out-of-limit writes and records the stream it accepted.
struct LagArm {
    limits: ArmLimits,
    kin: PandaDh,
    time: f64,
    q: [f64; ARM_DOF],
    qd: [f64; ARM_DOF],
    q_cmd: [f64; ARM_DOF],
    /// Accepted commands, newest last; the arm tracks the one `DELAY` ticks old.
    pipe: [[f64; ARM_DOF]; DELAY + 1],
    gripper: f64,
    ee: Pose,
    /// Every accepted joint command, one per tick (since the last `clear`).
    stream: Vec<[f64; ARM_DOF]>,
    refused: u64,
    /// Runs of consecutive refusals (the executor counts each run once).
    refusal_runs: u64,
    last_refused: bool,
    first_refusal: Option<(usize, CommandError)>,
}

impl LagArm {
    fn new(limits: ArmLimits, q0: [f64; ARM_DOF]) -> Self {
        Self {
            limits,
            kin: PandaDh::default(),
            time: 0.0,
            q: q0,
            qd: [0.0; ARM_DOF],
            q_cmd: q0,
            pipe: [q0; DELAY + 1],
            gripper: -1.0,
            ee: PandaDh::default().ee_pose(&q0),
            stream: Vec::with_capacity(1 << 16),
            refused: 0,
            refusal_runs: 0,
            last_refused: false,
            first_refusal: None,
        }
    }
}

impl Robot for LagArm {
    fn timestep(&self) -> f64 {
        DT
    }
    fn limits(&self) -> &ArmLimits {
        &self.limits
    }
    fn home(&self) -> [f64; ARM_DOF] {
        PANDA_HOME
    }
    fn read(&self, out: &mut ArmState) {
        out.time = self.time;
        out.q = self.q;
        out.qd = self.qd;
        out.q_cmd = self.q_cmd;
        out.gripper_cmd = self.gripper;
        out.gripper_width = 0.04 * (1.0 - self.gripper);
        out.ee = self.ee;
    }
    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        match check_joint_targets(q, &self.limits) {
            Ok(q) => {
                self.q_cmd = q;
                self.stream.push(q);
                self.last_refused = false;
                Ok(())
            }
            Err(e) => {
                self.refused += 1;
                if !self.last_refused {
                    self.refusal_runs += 1;
                }
                self.last_refused = true;
                if self.first_refusal.is_none() {
                    self.first_refusal = Some((self.stream.len(), e.clone()));
                }
                // The arm holds its last accepted command: that is the stream it sees.
                self.stream.push(self.q_cmd);
                Err(e)
            }
        }
    }
    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        self.gripper = check_gripper(cmd)?;
        Ok(())
    }
    fn step(&mut self) {
        self.pipe.rotate_left(1);
        self.pipe[DELAY] = self.q_cmd;
        let target = self.pipe[0];
        for j in 0..ARM_DOF {
            // Second-order tracking, critically damped, semi-implicit Euler.
            let acc = OMEGA * OMEGA * (target[j] - self.q[j]) - 2.0 * OMEGA * self.qd[j];
            self.qd[j] += acc * DT;
            self.q[j] += self.qd[j] * DT;
        }
        self.ee = self.kin.ee_pose(&self.q);
        self.time += DT;
    }
    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        Box::new(self.kin.clone())
    }
}

/// Worst ratios to the limits of one run, and where the worst velocity happened.
#[derive(Debug, Default, Clone, Copy)]
struct Worst {
    velocity: f64,
    acceleration: f64,
    jerk: f64,
    ticks: usize,
    /// Closest approach of any joint to a position limit [rad].
    closest: f64,
}

impl Worst {
    /// The largest fractions a telemetry record reports.
    fn fold(&mut self, t: &corridor::Telemetry) {
        let max = |a: &[f32]| a.iter().fold(0.0f64, |m, &x| m.max(x as f64));
        self.velocity = self.velocity.max(max(&t.qd_use));
        self.acceleration = self.acceleration.max(max(&t.qdd_use));
        self.jerk = self.jerk.max(max(&t.qddd_use));
    }

    fn merge(&mut self, o: &Worst) {
        self.velocity = self.velocity.max(o.velocity);
        self.acceleration = self.acceleration.max(o.acceleration);
        self.jerk = self.jerk.max(o.jerk);
        self.ticks += o.ticks;
        self.closest = self.closest.min(o.closest);
    }
}

/// Finite differences of the accepted stream against `limits` (velocity against the
/// position-dependent bound where the arm has one, at the midpoint of each interval).
fn measure(stream: &[[f64; ARM_DOF]], limits: &ArmLimits) -> Worst {
    let mut w = Worst { ticks: stream.len(), closest: f64::INFINITY, ..Worst::default() };
    // Where a joint can still move: its position limit, or where its envelope closes.
    let (mut lo, mut hi) = (limits.q_min, limits.q_max);
    if let Some(env) = &limits.envelope {
        for j in 0..ARM_DOF {
            let e = &env[j];
            let shut = e.offset * e.offset / (2.0 * e.deceleration);
            lo[j] = lo[j].max(e.lower + shut);
            hi[j] = hi[j].min(e.upper - shut);
        }
    }
    for q in stream {
        for j in 0..ARM_DOF {
            w.closest = w.closest.min(q[j] - lo[j]).min(hi[j] - q[j]);
        }
    }
    for win in stream.windows(4) {
        for j in 0..ARM_DOF {
            let v = (win[3][j] - win[2][j]) / DT;
            let a = (win[3][j] - 2.0 * win[2][j] + win[1][j]) / (DT * DT);
            let jk = (win[3][j] - 3.0 * win[2][j] + 3.0 * win[1][j] - win[0][j]) / (DT * DT * DT);
            let mid = 0.5 * (win[3][j] + win[2][j]);
            let (lo, hi) = limits.qd_bounds_at(j, mid);
            let rv = if v >= 0.0 { v / hi.max(1e-12) } else { v / lo.min(-1e-12) };
            // At rest a closed bound is no violation.
            let rv = if v.abs() < 1e-12 { 0.0 } else { rv };
            w.velocity = w.velocity.max(rv);
            w.acceleration = w.acceleration.max(a.abs() / limits.qdd_max[j]);
            w.jerk = w.jerk.max(jk.abs() / limits.qddd_max[j]);
        }
    }
    w
}

/// A posture with a few joints next to a limit (the rest anywhere in their middle half).
fn posture_near_limits(rng: &mut ChaCha8Rng, limits: &ArmLimits) -> [f64; ARM_DOF] {
    let mut q = PANDA_HOME;
    for j in 0..ARM_DOF {
        let (lo, hi) = (limits.q_min[j], limits.q_max[j]);
        let span = hi - lo;
        q[j] = (q[j] + rng.random_range(-0.3..0.3)).clamp(lo + 0.25 * span, hi - 0.25 * span);
    }
    for _ in 0..rng.random_range(1..=3) {
        let j = rng.random_range(0..ARM_DOF);
        let room = rng.random_range(0.005..0.15);
        q[j] = if rng.random_bool(0.5) { limits.q_min[j] + room } else { limits.q_max[j] - room };
    }
    q
}

fn unit(rng: &mut ChaCha8Rng) -> [f64; 3] {
    loop {
        let v: [f64; 3] = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if n > 0.2 && n <= 1.0 {
            return [v[0] / n, v[1] / n, v[2] / n];
        }
    }
}

/// The Cartesian direction in which the EE moves when the joint closest to a limit (relative
/// to its range) moves into it.
fn into_nearest_limit(kin: &mut PandaDh, q: &[f64; ARM_DOF], limits: &ArmLimits) -> Option<[f64; 3]> {
    let mut jac = corridor_arm::Jacobian::zeros();
    kin.ee_pose_and_jacobian(q, &mut jac);
    let (mut best, mut room_best) = (None, f64::INFINITY);
    for j in 0..ARM_DOF {
        let span = limits.q_max[j] - limits.q_min[j];
        for (room, sign) in [((q[j] - limits.q_min[j]) / span, -1.0), ((limits.q_max[j] - q[j]) / span, 1.0)] {
            let d = [sign * jac[(0, j)], sign * jac[(1, j)], sign * jac[(2, j)]];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if room < room_best && n > 0.05 {
                room_best = room;
                best = Some([d[0] / n, d[1] / n, d[2] / n]);
            }
        }
    }
    best
}

/// A valid chunk answering `obs`: `t` steps of `speed` m per step, starting opposite `from`
/// and blending linearly into `to`; planned Δp = commanded Δpos; anchors at the first and
/// the last step (`k` ≤ 2), or `k` where the monitor's selection puts them.
#[allow(clippy::too_many_arguments)]
fn reversing_chunk(obs: &Observation, seq: u64, t: usize, k: usize, step_ns: u64, speed: f64, from: [f64; 3], to: [f64; 3], grip: f32) -> ActionChunk {
    let mut c = corridor_executor::scripted::answering(obs, seq, step_ns, t);
    c.session = 0x5eed;
    for i in 0..t {
        let s = if t > 1 { i as f64 / (t - 1) as f64 } else { 0.0 };
        let mut d = [0.0; 3];
        for a in 0..3 {
            d[a] = (1.0 - s) * -from[a] + s * to[a];
        }
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
        for a in 0..3 {
            let x = (speed * d[a] / n) as f32;
            c.actions[i][a] = x;
            c.actions[i][7 + a] = x;
        }
        c.actions[i][6] = grip;
    }
    if k <= 2 || t <= k {
        c.k = t.min(2) as u32;
        for (a, i) in [0, t - 1].into_iter().take(c.k as usize).enumerate() {
            c.anchors[a] = [c.actions[i][7], c.actions[i][8], c.actions[i][9]];
        }
    } else {
        // Anchors where the monitor's own selection puts them.
        let dp: Vec<[f64; 3]> = (0..t).map(|i| [c.actions[i][7] as f64, c.actions[i][8] as f64, c.actions[i][9] as f64]).collect();
        let sel = AnchorSelector::new().select(&dp, k, SelectionMode::Rdp { epsilon: 0.001 }).unwrap();
        c.k = k as u32;
        for (a, &i) in sel.indices().iter().enumerate() {
            c.anchors[a] = [c.actions[i as usize][7], c.actions[i as usize][8], c.actions[i as usize][9]];
        }
    }
    c
}

/// What one sequence did.
#[derive(Debug, Default)]
struct Outcome {
    worst: Worst,
    refused: u64,
    first_refusal: Option<(usize, String)>,
    accepted: u64,
    latches: u64,
    stops: u64,
    guarded: u64,
    faults: [u64; corridor::msg::FAULT_CLASSES],
}

/// One seeded sequence: `ticks` ticks from a posture near the limits.
fn sequence(limits: ArmLimits, seed: u64, ticks: usize) -> Outcome {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let q0 = posture_near_limits(&mut rng, &limits);
    let cfg = ExecutorConfig { prefetch_ticks: 0, corridor_enabled: rng.random_bool(0.7), ..ExecutorConfig::default() };
    let step_ms = [20u64, 50, 50, 100][rng.random_range(0..4)];
    let t = [8usize, 20, T_MAX][rng.random_range(0..3)];
    // The largest step the chunk bounds allow, or a fraction of it (the joints follow more
    // of the slower chunks, so more of them are accepted and reach the limits).
    let fraction = [1.0, 0.6, 0.3][rng.random_range(0..3)];
    let speed = fraction * 0.998 * ChunkLimits::default().max_step_translation * (step_ms as f64 / 50.0).min(1.0);
    let k = [2usize, 4][rng.random_range(0..2)];
    let mut ex = Executor::new(cfg, LagArm::new(limits, q0), 1_000_000_000).unwrap();
    let mut now = 1_000_000_000u64;
    let period = ex.period_ns();
    let mut seq = 1u64;
    let mut heading = unit(&mut rng);
    let mut pending: Option<(u64, ActionChunk)> = None;
    let mut reset_at: Option<u64> = None;
    let mut grip = -1.0f32;
    let push = rng.random_bool(0.5);
    let mut kin = PandaDh::default();
    let mut out = Outcome::default();
    let mut telemetry = Worst::default();
    for _ in 0..ticks {
        if let Some((at, c)) = pending {
            if now >= at {
                pending = None;
                if ex.offer_chunk(&c, now).is_ok() {
                    out.accepted += 1;
                }
            }
        }
        let info = ex.tick(now);
        if info.observation_due {
            let obs = *ex.observation();
            // Re-plan at every observation, against the direction the arm is heading in,
            // blending into a random direction or (in pushing sequences) the one that drives
            // the joint nearest its limit into it.
            let to = if push { into_nearest_limit(&mut kin, &ex.command().q, &limits).unwrap_or_else(|| unit(&mut rng)) } else { unit(&mut rng) };
            if rng.random_bool(0.05) {
                grip = -grip;
            }
            // Pushing sequences alternate reversals with straight pushes, so they drift into
            // the limit instead of dithering in place.
            let from = if push && rng.random_bool(0.5) { [-to[0], -to[1], -to[2]] } else { heading };
            let c = reversing_chunk(&obs, seq, t, k, step_ms * 1_000_000, speed, from, to, grip);
            heading = {
                // The chunk's first step is what the arm will follow next.
                let a = [c.actions[0][0] as f64, c.actions[0][1] as f64, c.actions[0][2] as f64];
                let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt().max(1e-12);
                [a[0] / n, a[1] / n, a[2] / n]
            };
            seq += 1;
            pending = Some((now + rng.random_range(1..=5) * 1_000_000, c));
        }
        if info.observation_due {
            telemetry.fold(ex.telemetry(now));
        }
        match (info.state, reset_at) {
            (State::Latched, None) => reset_at = Some(now + 100_000_000),
            (State::Latched, Some(at)) if now >= at => {
                ex.reset_latch(now);
                reset_at = None;
                out.latches += 1;
            }
            _ => {}
        }
        now += period;
    }
    telemetry.fold(ex.telemetry(now));
    out.stops = ex.transitions()[State::Stopping as usize];
    out.guarded = ex.fault_count(Fault::Class(FaultClass::JointLimit));
    out.faults = *ex.faults();
    let arm = ex.robot();
    out.worst = measure(&arm.stream, &limits);
    // The executor's own account of the stream, as its telemetry publishes it, is the same.
    for (what, mine, theirs) in [("velocity", out.worst.velocity, telemetry.velocity), ("acceleration", out.worst.acceleration, telemetry.acceleration), ("jerk", out.worst.jerk, telemetry.jerk)] {
        assert!((mine - theirs).abs() <= 1e-6 * mine.max(1.0), "seed {seed}: telemetry says {what} {theirs}, the stream {mine}");
    }
    out.refused = arm.refused;
    out.first_refusal = arm.first_refusal.as_ref().map(|(k, e)| (*k, e.to_string()));
    assert!(ex.fault_count(Fault::Class(FaultClass::PlantError)) >= arm.refusal_runs, "every run of refused writes is counted");
    out
}

fn ticks_per_arm() -> usize {
    std::env::var("CORRIDOR_LIMIT_TICKS").ok().and_then(|s| s.parse().ok()).unwrap_or(50_000)
}

fn run(name: &str, limits: ArmLimits, seed0: u64) {
    const PER_SEQUENCE: usize = 2_000;
    let n = ticks_per_arm().div_ceil(PER_SEQUENCE);
    let mut worst = Worst { closest: f64::INFINITY, ..Worst::default() };
    let mut at_limit = 0;
    let (mut refused, mut accepted, mut latches, mut stops, mut guarded) = (0, 0, 0, 0, 0);
    let mut faults = [0u64; corridor::msg::FAULT_CLASSES];
    let mut failures = Vec::new();
    for s in 0..n as u64 {
        let o = sequence(limits, seed0 + s, PER_SEQUENCE);
        worst.merge(&o.worst);
        at_limit += (o.worst.closest < 0.02) as usize;
        refused += o.refused;
        accepted += o.accepted;
        latches += o.latches;
        stops += o.stops;
        guarded += o.guarded;
        for (t, f) in faults.iter_mut().zip(o.faults) {
            *t += f;
        }
        let over = o.worst.velocity > 1.0 || o.worst.acceleration > 1.0 || o.worst.jerk > 1.0;
        if o.refused > 0 || over {
            failures.push(format!("seed {}: refused {} (first {:?}), worst v/a/j {:.3}/{:.3}/{:.3}", seed0 + s, o.refused, o.first_refusal, o.worst.velocity, o.worst.acceleration, o.worst.jerk));
        }
    }
    eprintln!(
        "{name}: {n} sequences, {} ticks, {accepted} chunks accepted, {stops} stops ({guarded} joint_limit), {latches} latches reset; refused writes {refused}; worst velocity {:.3}, acceleration {:.3}, jerk {:.3} of the limits",
        worst.ticks, worst.velocity, worst.acceleration, worst.jerk
    );
    let counted: Vec<String> = faults.iter().enumerate().filter(|(_, &n)| n > 0).map(|(i, n)| format!("{} {n}", Fault::name_of(i))).collect();
    eprintln!("{name}: faults {}; {at_limit} sequences came within 20 mrad of a limit (closest {:.2e} rad)", counted.join(", "), worst.closest);
    assert!(failures.is_empty(), "{name}: {} of {n} sequences failed:\n{}", failures.len(), failures.iter().take(10).cloned().collect::<Vec<_>>().join("\n"));
    // The attack must reach the limits, or it proves nothing.
    assert!(at_limit * 10 >= n && guarded > 0, "{name}: too few sequences drove a joint to its limit ({at_limit} of {n}; {guarded} joint_limit stops)");
}

#[test]
fn panda_command_stream_stays_within_the_limits_under_reversing_chunks() {
    run("panda", ArmLimits::panda(), 0x9a4da_0000);
}

#[test]
fn fr3_command_stream_stays_within_the_limits_and_its_velocity_envelope() {
    run("fr3", ArmLimits::fr3(), 0xf3_0000);
}
