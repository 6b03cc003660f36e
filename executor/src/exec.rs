//! The executor core: one `tick` per control period. Chunks are offered between ticks (the
//! runner polls its source once per tick and calls [`Executor::offer_chunk`]); the tick
//! advances the plan, checks the corridor at chunk-step boundaries, updates the motion
//! generator, commands the plant and says when an observation is due.
//!
//! # Hot-path contract
//! [`Executor::new`] allocates (the plant's kinematics, the workspaces). [`Executor::tick`],
//! [`Executor::offer_chunk`], [`Executor::observation`] and [`Executor::telemetry`] allocate
//! nothing, lock nothing and format nothing: events go to a fixed queue a logger drains off the
//! hot path ([`Executor::drain_events`]). `tests/no_alloc.rs` proves it over 100,000+ ticks.

use corridor::msg::{OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK};
use corridor::{ActionChunk, ChunkLimits, CorridorMonitor, Observation, StepCheck, Telemetry, Verdict, K_MAX, T_MAX, V3};
use heapless::Deque;
use nalgebra::{UnitQuaternion, Vector3};
use sim_bridge::{Ik, IkStatus, Kinematics, Plant, PlantState, Pose, Task, ARM_DOF};

use crate::config::ExecutorConfig;
use crate::events::{Event, Fault, State, FAULT_CLASSES};
use crate::motion::Motion;
use crate::stats::Histogram;

/// A start-up problem.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// The configuration is inconsistent.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The plant's timestep does not divide the control period.
    #[error("plant timestep {timestep_s} s does not divide the control period {period_s} s")]
    Timestep {
        /// Plant timestep.
        timestep_s: f64,
        /// Control period.
        period_s: f64,
    },
    /// The plant refused a command at start-up.
    #[error("plant: {0}")]
    Plant(#[from] sim_bridge::CommandError),
}

const OBS_RING: usize = 128;
const EVENTS: usize = 256;

/// What the executor remembers of a published observation.
#[derive(Debug, Clone, Copy)]
struct ObsRecord {
    seq: u64,
    time_ns: u64,
    /// The *commanded* EE pose at that time (FK of the joint command), not the measured one:
    /// a chunk's deltas are integrated from it, so a splice continues the reference the arm is
    /// tracking instead of jumping back by the tracking lag.
    pose: Pose,
}

/// The chunk being executed, resolved to world-frame waypoints and joint targets.
struct Plan {
    active: bool,
    seq: u64,
    t: usize,
    period_ns: u64,
    /// Time step 0 starts; step i is due (its waypoint reached) at `start_ns + (i+1)·period`,
    /// except after a start from standstill, where the plan's clock ramps up (`ramp_ns`).
    start_ns: u64,
    /// Duration of the linear speed ramp from rest (0 when the plan starts in motion).
    ramp_ns: u64,
    /// When the chunk was spliced in.
    splice_ns: u64,
    first: usize,
    /// Index of the step being executed (its waypoint is the motion target).
    next: usize,
    target_set: bool,
    pos: [Vector3<f64>; T_MAX],
    rot: [UnitQuaternion<f64>; T_MAX],
    grip: [f64; T_MAX],
    q: [[f64; ARM_DOF]; T_MAX],
    /// Waypoints `first..solved` have joint targets; `ik_q` is the partial solution of `solved`.
    solved: usize,
    ik_q: [f64; ARM_DOF],
    q_before: [f64; ARM_DOF],
    dp: [V3; T_MAX],
    anchors: [V3; K_MAX],
    k: usize,
    monitor_loaded: bool,
    /// First step the monitor checks (later than `first + 1` after a start from standstill).
    monitor_from: usize,
    delta: f64,
}

impl Plan {
    fn new() -> Self {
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
            pos: [Vector3::zeros(); T_MAX],
            rot: [UnitQuaternion::identity(); T_MAX],
            grip: [-1.0; T_MAX],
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
        }
    }
    fn due(&self, i: usize) -> u64 {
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
    fn end_ns(&self) -> u64 {
        self.due(self.t.saturating_sub(1))
    }
}

/// What one tick did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInfo {
    /// An observation is due: publish [`Executor::observation`].
    pub observation_due: bool,
    /// State after the tick.
    pub state: State,
    /// A corridor check ran at a chunk-step boundary this tick.
    pub check: Option<StepCheck>,
}

/// The fixed-rate action-chunk executor over a [`Plant`].
pub struct Executor<P: Plant> {
    cfg: ExecutorConfig,
    limits: ChunkLimits,
    plant: P,
    ps: PlantState,
    kin: Box<dyn Kinematics + Send>,
    ik: Ik,
    motion: Motion,
    monitor: CorridorMonitor,
    state: State,
    period_ns: u64,
    substeps: usize,
    plan: Plan,
    last_seq: Option<u64>,
    last_accept_obs_ns: u64,
    last_accept_ns: u64,
    obs: Observation,
    obs_seq: u64,
    next_obs_ns: u64,
    ring: [ObsRecord; OBS_RING],
    episode_start: bool,
    task: Task,
    latch_times: [u64; 16],
    latch_n: usize,
    latch_pending: bool,
    faults: [u64; FAULT_CLASSES],
    transitions: [u64; 8],
    chunks_accepted: u64,
    last_check: Option<StepCheck>,
    events: Deque<Event, EVENTS>,
    events_dropped: u64,
    telemetry: Telemetry,
    /// Tick lateness against the ideal schedule (ns), recorded by the runner.
    pub lateness: Histogram,
    /// Tick compute time (ns), recorded by the runner.
    pub compute: Histogram,
    /// Ticks whose compute ran past the period.
    pub overruns: u64,
    ticks: u64,
}

impl<P: Plant> core::fmt::Debug for Executor<P> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Executor").field("state", &self.state).field("ticks", &self.ticks).finish()
    }
}

impl<P: Plant> Executor<P> {
    /// An executor driving `plant` at rest in its current posture; time starts at `now_ns`.
    pub fn new(cfg: ExecutorConfig, plant: P, now_ns: u64) -> Result<Self, ExecError> {
        cfg.check()?;
        let period_s = 1.0 / cfg.rate_hz;
        let period_ns = (1e9 / cfg.rate_hz).round() as u64;
        let ts = plant.timestep();
        let substeps = (period_s / ts).round() as usize;
        if substeps == 0 || ((substeps as f64) * ts - period_s).abs() > 1e-9 {
            return Err(ExecError::Timestep { timestep_s: ts, period_s });
        }
        let mut ps = PlantState::default();
        plant.read(&mut ps);
        let limits = *plant.limits();
        let monitor = CorridorMonitor::new(cfg.monitor.monitor()).map_err(|_| crate::config::ConfigError::Invalid("monitor".into()))?;
        let motion = Motion::new(period_s, &limits, cfg.limit_scale, &ps.q);
        let kin = plant.make_kinematics();
        // No null-space pull toward a rest posture: joint-space interpolation between two
        // solutions that differ in the null space leaves the Cartesian line between waypoints.
        // Warm-started minimum-norm steps keep the posture continuous instead.
        let ik = Ik::new(sim_bridge::IkConfig { nullspace_gain: 0.0, ..sim_bridge::IkConfig::default() }, limits, plant.home());
        let mut ex = Self {
            limits: cfg.chunk.limits(),
            cfg,
            plant,
            ps,
            kin,
            ik,
            motion,
            monitor,
            state: State::Idle,
            period_ns,
            substeps,
            plan: Plan::new(),
            last_seq: None,
            last_accept_obs_ns: now_ns,
            last_accept_ns: now_ns,
            obs: Observation::zeroed(),
            obs_seq: 0,
            next_obs_ns: now_ns,
            ring: [ObsRecord { seq: u64::MAX, time_ns: 0, pose: Pose::identity() }; OBS_RING],
            episode_start: true,
            task: ps.task,
            latch_times: [0; 16],
            latch_n: 0,
            latch_pending: false,
            faults: [0; FAULT_CLASSES],
            transitions: [0; 8],
            chunks_accepted: 0,
            last_check: None,
            events: Deque::new(),
            events_dropped: 0,
            telemetry: Telemetry::zeroed(),
            lateness: Histogram::new(),
            compute: Histogram::new(),
            overruns: 0,
            ticks: 0,
        };
        let q = ex.ps.q;
        ex.plant.write_joint_targets(&q)?;
        Ok(ex)
    }

    /// The control period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }
    /// Current state.
    pub fn state(&self) -> State {
        self.state
    }
    /// The plant (for tests, reports and success checks).
    pub fn plant(&self) -> &P {
        &self.plant
    }
    /// Mutable plant access (to inject disturbances in tests). Not for the control path.
    pub fn plant_mut(&mut self) -> &mut P {
        &mut self.plant
    }
    /// Last plant state read by the tick.
    pub fn plant_state(&self) -> &PlantState {
        &self.ps
    }
    /// The commanded joint state of the last tick.
    pub fn command(&self) -> &crate::motion::JointState {
        self.motion.state()
    }
    /// Fault counters (index map: [`Fault::index`] / [`Fault::name_of`]).
    pub fn faults(&self) -> &[u64; FAULT_CLASSES] {
        &self.faults
    }
    /// Count of one fault class.
    pub fn fault_count(&self, f: Fault) -> u64 {
        self.faults[f.index()]
    }
    /// Transitions into each state (indexed by `State as usize`).
    pub fn transitions(&self) -> &[u64; 8] {
        &self.transitions
    }
    /// Chunks accepted so far.
    pub fn chunks_accepted(&self) -> u64 {
        self.chunks_accepted
    }
    /// Sequence of the chunk being executed, if any.
    pub fn current_chunk(&self) -> Option<u64> {
        self.plan.active.then_some(self.plan.seq)
    }
    /// The last corridor check.
    pub fn last_check(&self) -> Option<StepCheck> {
        self.last_check
    }
    /// δ_chunk and tolerance of the chunk being executed.
    pub fn corridor(&self) -> Option<(f64, f64)> {
        self.monitor.current().map(|a| (a.delta, a.tolerance))
    }
    /// Events dropped because the queue was full (the logger fell behind).
    pub fn events_dropped(&self) -> u64 {
        self.events_dropped
    }
    /// Hand queued events to `f` (call off the hot path).
    pub fn drain_events(&mut self, mut f: impl FnMut(Event)) {
        while let Some(e) = self.events.pop_front() {
            f(e);
        }
    }

    fn event(&mut self, e: Event) {
        if self.events.push_back(e).is_err() {
            self.events_dropped += 1;
        }
    }

    fn set_state(&mut self, to: State, now_ns: u64) {
        if to != self.state {
            let from = self.state;
            self.state = to;
            self.transitions[to as usize] += 1;
            self.event(Event::Transition { from, to, time_ns: now_ns });
        }
    }

    fn count(&mut self, f: Fault) {
        self.faults[f.index()] += 1;
    }

    /// Start a new episode: reset the plant to `task`'s scene from `seed`, at rest, Idle.
    pub fn reset_episode(&mut self, task: Task, seed: u64, now_ns: u64) -> Result<sim_bridge::Scene, sim_bridge::CommandError> {
        let scene = self.plant.reset(task, seed)?;
        self.plant.read(&mut self.ps);
        self.task = task;
        let q = self.ps.q;
        self.motion.reset(&q);
        self.monitor.reset();
        self.plan.active = false;
        self.latch_pending = false;
        self.last_seq = None;
        self.episode_start = true;
        self.last_accept_obs_ns = now_ns;
        self.last_accept_ns = now_ns;
        self.next_obs_ns = now_ns;
        self.set_state(State::Idle, now_ns);
        Ok(scene)
    }

    /// Explicit reset out of Latched (operator action): to Holding, fault history cleared.
    pub fn reset_latch(&mut self, now_ns: u64) {
        if self.state == State::Latched {
            self.latch_n = 0;
            let q = self.motion.state().q;
            self.motion.reset(&q);
            self.set_state(State::Holding, now_ns);
        }
    }

    /// Whether a new chunk would be used now (lockstep: request one). Idle/Holding always;
    /// Nominal once at most `request_threshold` of the plan is left.
    pub fn wants_chunk(&self) -> bool {
        match self.state {
            State::Idle | State::Holding => true,
            State::Nominal => {
                let left = self.plan.t.saturating_sub(self.plan.next) as f64;
                left <= self.cfg.request_threshold * self.plan.t as f64
            }
            State::Stopping | State::Latched => false,
        }
    }

    fn obs_pose(&self, seq: u64) -> Option<ObsRecord> {
        let r = self.ring[(seq % OBS_RING as u64) as usize];
        (r.seq == seq).then_some(r)
    }

    /// Offer a chunk (at most one per tick). A rejected chunk changes nothing but its counter.
    pub fn offer_chunk(&mut self, c: &ActionChunk, now_ns: u64) -> Result<(), Fault> {
        let r = self.try_accept(c, now_ns);
        match r {
            Ok(skipped) => {
                self.chunks_accepted += 1;
                let delta = self.plan.delta as f32;
                self.event(Event::Accepted { seq: c.seq, skipped: skipped as u16, delta });
                Ok(())
            }
            Err((fault, detail)) => {
                self.count(fault);
                self.event(Event::Rejected { seq: c.seq, fault, detail });
                Err(fault)
            }
        }
    }

    fn try_accept(&mut self, c: &ActionChunk, now_ns: u64) -> Result<usize, (Fault, Option<corridor::ChunkError>)> {
        if matches!(self.state, State::Latched | State::Stopping) {
            return Err((Fault::WhileLatched, None));
        }
        c.validate(&self.limits).map_err(|e| (Fault::Invalid(e.class() as u8), Some(e)))?;
        if let Some(last) = self.last_seq {
            if c.seq == last {
                return Err((Fault::SeqDuplicate, None));
            }
            if c.seq < last {
                return Err((Fault::SeqRegression, None));
            }
        }
        if c.obs_seq >= self.obs_seq {
            return Err((Fault::ObsFromFuture, None));
        }
        let rec = self.obs_pose(c.obs_seq).ok_or((Fault::ObsUnknown, None))?;
        if rec.time_ns != c.obs_time_ns {
            return Err((Fault::ObsUnknown, None));
        }
        let age = now_ns.saturating_sub(rec.time_ns);
        if age as f64 > self.cfg.max_obs_age_ms * 1e6 {
            return Err((Fault::ObsTooOld, None));
        }
        // The chunk's own corridor: the monitor's ceiling.
        let mut dp = [[0.0; 3]; T_MAX];
        let mut anchors = [[0.0; 3]; K_MAX];
        let (t, k) = c.planned_and_anchors(&mut dp, &mut anchors);
        let assessment = self.monitor.assess(&dp[..t], &anchors[..k]).map_err(|_| (Fault::CorridorCeiling, None))?;

        // Stitching: which step to start at, and on which time base.
        let period = c.step_period_ns;
        let moving = self.state == State::Nominal && self.plan.active;
        let (skip, start_ns) = if moving {
            // Drop the steps whose time has passed, but never more than the current plan
            // covered: steps after its end were executed by nobody.
            let horizon = now_ns.min(self.plan.end_ns().max(rec.time_ns));
            let passed = (horizon.saturating_sub(rec.time_ns) / period) as usize;
            let passed_now = (now_ns.saturating_sub(rec.time_ns) / period) as usize;
            let start = if passed_now > passed { now_ns - passed as u64 * period } else { rec.time_ns };
            (passed, start)
        } else {
            (0, now_ns) // from standstill: the first step, starting now
        };
        if skip >= t {
            return Err((Fault::ObsTooOld, None));
        }
        // World-frame waypoints from the observed pose (LIBERO-style deltas, integrated).
        let mut pos = rec.pose.pos;
        let mut rot = rec.pose.rot;
        let mut wp_pos = [Vector3::zeros(); T_MAX];
        let mut wp_rot = [UnitQuaternion::identity(); T_MAX];
        for i in 0..t {
            let d = c.dpos(i);
            let r = c.drot(i);
            pos += Vector3::new(d[0], d[1], d[2]);
            rot = sim_bridge::pose::rot_exp(&Vector3::new(r[0], r[1], r[2])) * rot;
            wp_pos[i] = pos;
            wp_rot[i] = rot;
        }
        // IK for the first two waypoints now (the rest is amortized over the ticks); an
        // unreachable start rejects the chunk before anything changes.
        let seed = self.motion.state().q;
        let mut qs = [[0.0; ARM_DOF]; 2];
        let n_first = if skip + 1 < t { 2 } else { 1 };
        // A bounded budget: this runs inside a tick. Far-off targets are refused at once by
        // the IK's reach check; a start that needs more iterations continues in the following
        // ticks (its target is set when it converges).
        let budget = 3 * self.cfg.ik_iters_per_tick;
        for j in 0..n_first {
            let s = if j == 0 { seed } else { qs[0] };
            let target = Pose { pos: wp_pos[skip + j], rot: wp_rot[skip + j] };
            match self.ik.solve_with_budget(&mut self.kin, &target, &s, &mut qs[j], budget) {
                Ok(rep) if rep.status == IkStatus::Converged || rep.status == IkStatus::Progressing => {}
                _ => return Err((Fault::IkFailure, None)),
            }
        }
        let [q0, q1] = qs;
        // Accepted: commit.
        let p = &mut self.plan;
        p.active = true;
        p.seq = c.seq;
        p.t = t;
        p.period_ns = period;
        p.start_ns = start_ns;
        p.ramp_ns = if moving { 0 } else { (self.cfg.start_ramp_ms * 1e6) as u64 };
        p.splice_ns = now_ns;
        p.first = skip;
        p.next = skip;
        p.target_set = false;
        p.pos = wp_pos;
        p.rot = wp_rot;
        for i in 0..t {
            p.grip[i] = c.actions[i][corridor::msg::layout::GRIPPER] as f64;
        }
        p.q[skip] = q0;
        if n_first == 2 {
            p.q[skip + 1] = q1;
        }
        p.solved = skip + n_first;
        p.ik_q = if n_first == 2 { q1 } else { q0 };
        p.q_before = seed;
        p.dp = dp;
        p.anchors = anchors;
        p.k = k;
        p.monitor_loaded = false;
        // The step in progress at a splice is partial, so checks start at the next one; from
        // standstill the arm also needs a few steps to reach the plan's speed within its
        // acceleration and jerk limits, which the plan (written for an arm in motion) ignores.
        p.monitor_from = skip + 1 + if moving { 0 } else { self.cfg.start_grace_steps };
        p.delta = assessment.delta;
        self.last_seq = Some(c.seq);
        self.last_accept_obs_ns = rec.time_ns;
        self.last_accept_ns = now_ns;
        self.set_target(now_ns);
        self.set_state(State::Nominal, now_ns);
        Ok(skip)
    }

    /// Point the motion generator at the current step's waypoint.
    fn set_target(&mut self, now_ns: u64) {
        let p = &self.plan;
        let i = p.next;
        if i >= p.t || i >= p.solved {
            return; // IK still behind: keep the previous target this tick
        }
        let mut qd = [0.0; ARM_DOF];
        if i + 1 < p.t && i + 1 < p.solved {
            // Central difference over the waypoints' actual due times (which the start ramp
            // stretches); before the first waypoint comes the command at the splice.
            let (q_prev, t_prev) = if i > p.first { (&p.q[i - 1], p.due(i - 1)) } else { (&p.q_before, p.splice_ns) };
            let span = p.due(i + 1).saturating_sub(t_prev).max(1) as f64 * 1e-9;
            for j in 0..ARM_DOF {
                qd[j] = (p.q[i + 1][j] - q_prev[j]) / span;
            }
        }
        // At least one control period: a waypoint already due (IK was late) gets a smooth
        // catch-up, not a time-optimal dash at the limits.
        let remaining = (p.due(i).saturating_sub(now_ns).max(self.period_ns)) as f64 * 1e-9;
        let q = p.q[i];
        self.motion.track(&q, &qd, remaining);
        self.plan.target_set = true;
        let g = self.plan.grip[i];
        if self.plant.write_gripper(g).is_err() {
            self.count(Fault::Plant);
        }
    }

    /// Solve upcoming waypoints within the per-tick IK budget.
    fn solve_ahead(&mut self) -> Result<(), Fault> {
        let p = &mut self.plan;
        if p.solved >= p.t {
            return Ok(());
        }
        let i = p.solved;
        let target = Pose { pos: p.pos[i], rot: p.rot[i] };
        let seed = p.ik_q;
        let mut out = [0.0; ARM_DOF];
        match self.ik.solve_with_budget(&mut self.kin, &target, &seed, &mut out, self.cfg.ik_iters_per_tick) {
            Ok(rep) => match rep.status {
                IkStatus::Converged => {
                    let p = &mut self.plan;
                    p.q[i] = out;
                    p.ik_q = out;
                    p.solved += 1;
                    Ok(())
                }
                IkStatus::Progressing => {
                    self.plan.ik_q = out;
                    Ok(())
                }
                IkStatus::Unreachable(_) => Err(Fault::IkFailure),
            },
            Err(_) => Err(Fault::IkFailure),
        }
    }

    /// Stop the arm: brake within the limits, then hold (or latch after repeated faults).
    fn fallback(&mut self, f: Fault, now_ns: u64) {
        self.count(f);
        if f == Fault::Stale {
            // The chunk stream died (policy killed or stalled): a restarted policy may number
            // its chunks from the start again.
            self.last_seq = None;
        }
        let seq = self.plan.seq;
        let check = if f == Fault::CorridorViolation { self.last_check } else { None };
        self.event(Event::Fault { fault: f, seq, check });
        // latch bookkeeping: faults within the window
        let window = (self.cfg.fallback.latch_window_s * 1e9) as u64;
        let n = self.latch_n.min(self.latch_times.len());
        let mut recent = 1u32;
        for &t in &self.latch_times[..n] {
            if now_ns.saturating_sub(t) <= window {
                recent += 1;
            }
        }
        self.latch_times[self.latch_n % self.latch_times.len()] = now_ns;
        self.latch_n += 1;
        self.latch_pending = recent >= self.cfg.fallback.latch_after;
        self.plan.active = false;
        self.monitor.reset();
        self.motion.brake();
        self.set_state(State::Stopping, now_ns);
    }

    /// One control period.
    pub fn tick(&mut self, now_ns: u64) -> TickInfo {
        self.ticks += 1;
        self.plant.read(&mut self.ps);
        let mut check = None;

        if self.state == State::Nominal {
            if now_ns.saturating_sub(self.last_accept_ns) as f64 > self.cfg.stale_after_ms * 1e6 {
                self.fallback(Fault::Stale, now_ns);
            } else if let Err(f) = self.solve_ahead() {
                self.fallback(f, now_ns);
            }
        }
        if self.state == State::Nominal {
            if !self.plan.target_set {
                self.set_target(now_ns);
            }
            // Chunk-step boundaries that have passed: check the corridor, move the target on.
            while self.state == State::Nominal && self.plan.next < self.plan.t && now_ns >= self.plan.due(self.plan.next) {
                let ee = [self.ps.ee.pos.x, self.ps.ee.pos.y, self.ps.ee.pos.z];
                if self.cfg.corridor_enabled {
                    let p = &self.plan;
                    if !p.monitor_loaded {
                        // Not checked yet (see `monitor_from`): load the chunk so that checks
                        // start with the step that begins now.
                        let (t, k, next) = (p.t, p.k, p.next + 1);
                        if next >= p.monitor_from && next < t {
                            let (dp, anc) = (p.dp, p.anchors);
                            if self.monitor.load(&dp[..t], &anc[..k], next, ee).is_err() {
                                self.fallback(Fault::CorridorCeiling, now_ns);
                                break;
                            }
                            self.plan.monitor_loaded = true;
                        }
                    } else if let Ok(c) = self.monitor.observe(ee) {
                        check = Some(c);
                        self.last_check = Some(c);
                        if c.verdict == Verdict::Sustained {
                            self.fallback(Fault::CorridorViolation, now_ns);
                            break;
                        }
                    }
                }
                self.plan.next += 1;
                self.plan.target_set = false;
                self.set_target(now_ns);
            }
            if self.state == State::Nominal && self.plan.next >= self.plan.t && self.motion.finished() {
                // The queue ran dry: the last waypoint has zero velocity, so the arm is at rest.
                self.plan.active = false;
                self.monitor.reset();
                let q = self.motion.state().q;
                self.motion.reset(&q);
                self.set_state(State::Holding, now_ns);
            }
        }

        if self.motion.update().is_err() {
            if self.state == State::Stopping {
                // Even the brake failed: hold the last command (the plant keeps it) and latch.
                // This is the one path that can stop the command abruptly; it needs Ruckig to
                // fail on a plain velocity-to-zero problem, which the oracle test never saw.
                self.count(Fault::Motion);
                let q = self.motion.state().q;
                self.motion.reset(&q);
                self.plan.active = false;
                self.set_state(State::Latched, now_ns);
            } else {
                // Tracking failed: brake from the current state, within the limits.
                self.fallback(Fault::Motion, now_ns);
                self.latch_pending = true;
                if self.motion.update().is_err() {
                    let q = self.motion.state().q;
                    self.motion.reset(&q);
                    self.set_state(State::Latched, now_ns);
                }
            }
        }
        if self.state == State::Stopping && self.motion.at_rest(self.cfg.fallback.rest_velocity) {
            let q = self.motion.state().q;
            self.motion.reset(&q);
            let to = if self.latch_pending { State::Latched } else { State::Holding };
            self.set_state(to, now_ns);
        }
        let q = self.motion.state().q;
        if self.plant.write_joint_targets(&q).is_err() {
            self.count(Fault::Plant);
            if self.state == State::Nominal {
                self.fallback(Fault::Plant, now_ns);
            }
        }
        for _ in 0..self.substeps {
            self.plant.step();
        }

        let observation_due = now_ns >= self.next_obs_ns;
        if observation_due {
            self.next_obs_ns += (self.cfg.obs_period_ms * 1e6) as u64;
            if self.next_obs_ns <= now_ns {
                self.next_obs_ns = now_ns + (self.cfg.obs_period_ms * 1e6) as u64;
            }
            self.make_observation(now_ns);
        }
        TickInfo { observation_due, state: self.state, check }
    }

    fn make_observation(&mut self, now_ns: u64) {
        self.plant.read(&mut self.ps);
        let wants = self.wants_chunk();
        let ps = &self.ps;
        let o = &mut self.obs;
        o.seq = self.obs_seq;
        o.time_ns = now_ns;
        o.task_id = ps.task as u32;
        o.n_joints = ARM_DOF as u32;
        o.q[..ARM_DOF].copy_from_slice(&ps.q);
        o.qd[..ARM_DOF].copy_from_slice(&ps.qd);
        o.ee_pos = [ps.ee.pos.x, ps.ee.pos.y, ps.ee.pos.z];
        o.ee_quat = ps.ee.quat_wxyz();
        o.gripper = ps.gripper_cmd;
        o.gripper_width = ps.gripper_width();
        o.goal = [ps.goal.x, ps.goal.y, ps.goal.z];
        o.object = [ps.object.pos.x, ps.object.pos.y, ps.object.pos.z];
        // FK of the command: recorded for splicing (see `ObsRecord`) and published.
        let q_cmd = self.motion.state().q;
        let pose = self.kin.ee_pose(&q_cmd);
        o.ee_cmd_pos = [pose.pos.x, pose.pos.y, pose.pos.z];
        o.ee_cmd_quat = pose.quat_wxyz();
        let mut flags = 0;
        if self.episode_start {
            flags |= OBS_FLAG_EPISODE_START;
            o.episode += 1;
            self.episode_start = false;
        }
        if wants {
            flags |= OBS_FLAG_REQUEST_CHUNK;
        }
        o.flags = flags;
        self.ring[(self.obs_seq % OBS_RING as u64) as usize] = ObsRecord { seq: self.obs_seq, time_ns: now_ns, pose };
        self.obs_seq += 1;
    }

    /// The latest observation (valid after a tick that reported `observation_due`).
    pub fn observation(&self) -> &Observation {
        &self.obs
    }

    /// Fill and return the telemetry record.
    pub fn telemetry(&mut self, now_ns: u64) -> &Telemetry {
        let t = &mut self.telemetry;
        t.seq += 1;
        t.time_ns = now_ns;
        t.ticks = self.ticks;
        t.overruns = self.overruns;
        t.lateness_ns = self.lateness.summary();
        t.compute_ns = self.compute.summary();
        t.chunk_seq = if self.plan.active { self.plan.seq } else { 0 };
        t.chunk_age_ns = now_ns.saturating_sub(self.last_accept_obs_ns);
        t.chunks_accepted = self.chunks_accepted;
        t.state = self.state as u32;
        t.consecutive_outside = self.monitor.consecutive_outside();
        if let Some(a) = self.monitor.current() {
            t.delta_chunk = a.delta as f32;
            t.tolerance = a.tolerance as f32;
        }
        if let Some(c) = self.last_check {
            t.increment_distance = c.increment_distance as f32;
            if let Some(d) = c.drift {
                t.drift = d as f32;
            }
        }
        t.faults[..FAULT_CLASSES].copy_from_slice(&self.faults);
        t.transitions_into.copy_from_slice(&self.transitions);
        &self.telemetry
    }
}
