//! The executor: a thin composition of its steps, one `tick` per control period.
//!
//! * [`crate::accept`]: stateless checks, sequence, the observation a chunk came from;
//! * the chunk's own corridor (the monitor's δ ceiling), then [`crate::plan`]: stitching,
//!   waypoints, IK scheduling, due times;
//! * [`crate::motion`]: Ruckig (rsruckig) tracking within the arm's limits, or braking;
//! * the corridor monitor at chunk-step boundaries; [`crate::fallback`]: the state machine.
//!
//! Chunks are offered between ticks (the runner polls its source once per tick and calls
//! [`Executor::offer_chunk`]); the tick advances the plan, checks the corridor, updates the
//! motion generator, commands the robot and says when an observation is due. The executor
//! knows arms, chunks and time: episodes, scenes and task goals belong to whoever drives it
//! (a simulation fills the observation's task fields through [`Executor::observation_mut`]).
//!
//! # Hot-path contract
//! [`Executor::new`] allocates (the robot's kinematics, the workspaces, the fault-time ring).
//! [`Executor::tick`], [`Executor::offer_chunk`], [`Executor::observation`] and
//! [`Executor::telemetry`] allocate nothing, lock nothing and format nothing: events go to a
//! fixed queue a logger drains off the hot path ([`Executor::drain_events`]).
//! `tests/no_alloc.rs` proves it over 100,000+ ticks.

use corridor::msg::{EXECUTOR_STATES, OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK, OBS_FLAG_SIM_CLOCK, PLAN_COLS};
use corridor::{ActionChunk, CorridorMonitor, MonitorError, Observation, StepCheck, Telemetry, Verdict};
use corridor_arm::{ArmState, Ik, IkConfig, Kinematics, Robot, ARM_DOF};
use heapless::Deque;

use crate::accept::{Acceptance, PlanRef, Rejection};
use crate::config::ExecutorConfig;
use crate::fallback::State;
use crate::fault::{Fault, FAULT_CLASSES};
use crate::log_event::Event;
use corridor::FaultClass;
use crate::fallback::{Fallback, Transition};
use crate::motion::{Motion, MotionError};
use crate::plan::{Draft, Plan};

/// A start-up problem.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// The configuration is inconsistent.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The robot's timestep does not divide the control period.
    #[error("robot timestep {timestep_s} s does not divide the control period {period_s} s")]
    Timestep {
        /// Robot timestep.
        timestep_s: f64,
        /// Control period.
        period_s: f64,
    },
    /// The robot refused a command at start-up.
    #[error("robot: {0}")]
    Robot(#[from] corridor_arm::CommandError),
    /// The trajectory-prefetch thread could not be started (`prefetch_ticks = 0` runs without).
    #[error("starting the trajectory prefetch thread: {0}")]
    Prefetch(std::io::Error),
}

const EVENTS: usize = 256;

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

/// The fixed-rate action-chunk executor over a [`Robot`].
///
/// # Example
/// The executor on the mock arm, ticked by hand in simulated time (the [`runner`](crate::runner)
/// loop does this at a fixed rate and publishes what is due):
/// ```rust
/// use corridor::msg::{layout, ActionChunk};
/// use corridor_arm::KinematicArm;
/// use corridor_executor::{Executor, ExecutorConfig, State};
///
/// let t0 = 1_000_000_000; // ns
/// let mut ex = Executor::new(ExecutorConfig::default(), KinematicArm::new(0.001), t0)?;
/// let period = ex.period_ns(); // 1 ms at the default 1 kHz
/// // The first tick has an observation to publish; with no plan the arm stays idle.
/// let info = ex.tick(t0);
/// assert!(info.observation_due);
/// assert_eq!(info.state, State::Idle);
///
/// // The policy's answer to that observation: 20 steps of 2 mm along x, 50 ms each.
/// let mut c = ActionChunk::zeroed();
/// c.seq = 1;
/// c.answer(ex.observation());
/// (c.t, c.d, c.k) = (20, layout::D_MIN as u32, 2);
/// c.step_period_ns = 50_000_000;
/// for row in &mut c.actions[..20] {
///     row[layout::DPOS.start] = 0.002;
///     row[layout::GRIPPER] = -1.0;
///     row[layout::DP.start] = 0.002;
/// }
/// c.anchors[..2].fill([0.002, 0.0, 0.0]);
/// let x0 = ex.arm_state().ee.pos.x;
/// assert!(ex.offer_chunk(&c, t0 + period).is_ok());
///
/// // Half a second of ticks: the arm executes the chunk along x.
/// for i in 1..=500 {
///     ex.tick(t0 + i * period);
/// }
/// assert_eq!(ex.chunks_accepted(), 1);
/// assert!(ex.arm_state().ee.pos.x > x0 + 0.005);
/// // A chunk must answer an observation the executor published: a replay is refused.
/// assert!(ex.offer_chunk(&c, t0 + 501 * period).is_err());
/// # Ok::<(), corridor_executor::ExecError>(())
/// ```
pub struct Executor<R: Robot> {
    cfg: ExecutorConfig,
    robot: R,
    arm: ArmState,
    kin: Box<dyn Kinematics + Send>,
    ik: Ik,
    motion: Motion,
    monitor: CorridorMonitor,
    fsm: Fallback,
    accept: Acceptance,
    plan: Plan,
    draft: Draft,
    period_ns: u64,
    substeps: usize,
    last_accept_obs_ns: u64,
    last_accept_ns: u64,
    obs: Observation,
    /// `obs.digest()` once computed; `None` while `obs` may still change (it is refilled, or
    /// the driver holds it through `observation_mut`).
    obs_digest: Option<u64>,
    next_obs_ns: u64,
    episode_start: bool,
    /// The observation that asked for a chunk (`seq`, `time_ns`) and is not answered yet: no
    /// other asks while it is, so a slow policy is not asked again for every observation that
    /// arrives while it computes.
    request: Option<(u64, u64)>,
    /// Observations are stamped in simulated time ([`OBS_FLAG_SIM_CLOCK`]).
    sim_clock: bool,
    faults: [u64; FAULT_CLASSES],
    chunks_accepted: u64,
    last_check: Option<StepCheck>,
    events: Deque<Event, EVENTS>,
    events_dropped: u64,
    telemetry: Telemetry,
    usage: LimitUse,
    /// The arm refused the last write: a run of refusals (a robot in an error state refuses
    /// every one) is one `plant_error`.
    write_refused: bool,
    flood: Flood,
    ticks: u64,
}

/// Where a chunk with frozen steps joins the plan ([`Executor::frozen_splice`]).
#[derive(Debug, Clone, Copy)]
struct FrozenSplice {
    /// The plan's step the chunk's step 0 is.
    first: usize,
    /// Chunk steps already begun.
    skip: usize,
    /// The chunk's time base.
    start_ns: u64,
}

/// Flood detection: which of the last 128 ticks found the chunk queue full (bit 0 this one).
#[derive(Debug, Clone, Copy, Default)]
struct Flood {
    full_now: bool,
    window: u128,
    on: bool,
}

/// The command stream's use of the arm's limits since the last telemetry record: the last three
/// commands written and the largest velocity, acceleration and jerk fractions seen (finite
/// differences at the control period, as an outside reader of the stream computes them).
#[derive(Debug, Clone, Copy)]
struct LimitUse {
    dt: f64,
    /// Written commands, newest first; `n` of them valid.
    last: [[f64; ARM_DOF]; 3],
    n: usize,
    /// Largest fractions of the velocity, acceleration and jerk limits, per joint.
    max: [[f64; ARM_DOF]; 3],
}

impl LimitUse {
    fn new(dt: f64) -> Self {
        Self { dt, last: [[0.0; ARM_DOF]; 3], n: 0, max: [[0.0; ARM_DOF]; 3] }
    }

    /// A command was written (and accepted).
    fn written(&mut self, q: &[f64; ARM_DOF], limits: &corridor_arm::ArmLimits) {
        let [p1, p2, p3] = self.last;
        let dt = self.dt;
        for j in 0..ARM_DOF {
            if self.n >= 1 {
                let v = (q[j] - p1[j]) / dt;
                let (lo, hi) = limits.qd_bounds_at(j, 0.5 * (q[j] + p1[j]));
                let bound = if v >= 0.0 { hi } else { -lo };
                let f = if v == 0.0 { 0.0 } else if bound > 0.0 { v.abs() / bound } else { f64::INFINITY };
                self.max[0][j] = self.max[0][j].max(f);
            }
            if self.n >= 2 {
                let a = (q[j] - 2.0 * p1[j] + p2[j]) / (dt * dt);
                self.max[1][j] = self.max[1][j].max(a.abs() / limits.qdd_max[j]);
            }
            if self.n >= 3 {
                let jk = (q[j] - 3.0 * p1[j] + 3.0 * p2[j] - p3[j]) / (dt * dt * dt);
                self.max[2][j] = self.max[2][j].max(jk.abs() / limits.qddd_max[j]);
            }
        }
        self.last = [*q, p1, p2];
        self.n = (self.n + 1).min(3);
    }

    /// The stream was broken from outside (the arm moved or was reset): start afresh.
    fn restart(&mut self) {
        self.n = 0;
    }

    /// Report into `t` and start a new window.
    fn report(&mut self, t: &mut Telemetry) {
        for j in 0..ARM_DOF {
            t.qd_use[j] = self.max[0][j] as f32;
            t.qdd_use[j] = self.max[1][j] as f32;
            t.qddd_use[j] = self.max[2][j] as f32;
        }
        self.max = [[0.0; ARM_DOF]; 3];
    }
}

impl<R: Robot> core::fmt::Debug for Executor<R> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Executor").field("state", &self.fsm.state()).field("ticks", &self.ticks).finish()
    }
}

impl<R: Robot> Executor<R> {
    /// An executor driving `robot` at rest in its current posture; time starts at `now_ns`.
    pub fn new(cfg: ExecutorConfig, robot: R, now_ns: u64) -> Result<Self, ExecError> {
        cfg.check()?;
        let period_s = 1.0 / cfg.rate_hz;
        let period_ns = (1e9 / cfg.rate_hz).round() as u64;
        let ts = robot.timestep();
        let substeps = (period_s / ts).round() as usize;
        if substeps == 0 || ((substeps as f64) * ts - period_s).abs() > 1e-9 {
            return Err(ExecError::Timestep { timestep_s: ts, period_s });
        }
        let mut arm = ArmState::default();
        robot.read(&mut arm);
        let limits = *robot.limits();
        let monitor = CorridorMonitor::new(cfg.monitor).map_err(|_| crate::config::ConfigError::Invalid { key: "monitor", value: "…".into(), domain: "tolerances must be finite and >= 0, sustain counts >= 1" })?;
        let mut motion = Motion::new(period_s, &limits, cfg.limit_scale, &arm.q);
        if cfg.prefetch_ticks > 0 {
            motion.start_prefetch().map_err(ExecError::Prefetch)?;
        }
        let kin = robot.make_kinematics();
        // No null-space pull toward a rest posture: joint-space interpolation between two
        // solutions that differ in the null space leaves the Cartesian line between waypoints.
        // Warm-started minimum-norm steps keep the posture continuous instead.
        let ik = Ik::new(IkConfig { nullspace_gain: 0.0, ..IkConfig::default() }, limits, robot.home());
        let mut ex = Self {
            accept: Acceptance::with_age(cfg.chunk.limits(), cfg.age_limit()),
            fsm: Fallback::new(&cfg.fallback),
            cfg,
            robot,
            arm,
            kin,
            ik,
            motion,
            monitor,
            plan: Plan::new(),
            draft: Draft::new(),
            period_ns,
            substeps,
            last_accept_obs_ns: now_ns,
            last_accept_ns: now_ns,
            obs: Observation::zeroed(),
            obs_digest: None,
            next_obs_ns: now_ns,
            episode_start: true,
            request: None,
            sim_clock: false,
            faults: [0; FAULT_CLASSES],
            chunks_accepted: 0,
            last_check: None,
            events: Deque::new(),
            events_dropped: 0,
            telemetry: Telemetry::zeroed(),
            usage: LimitUse::new(period_s),
            write_refused: false,
            flood: Flood::default(),
            ticks: 0,
        };
        let q = ex.arm.q;
        ex.robot.write_joint_targets(&q)?;
        ex.usage.written(&q, ex.robot.limits());
        Ok(ex)
    }

    /// The control period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }
    /// Current state.
    pub fn state(&self) -> State {
        self.fsm.state()
    }
    /// The robot (for reports, success checks and tests).
    pub fn robot(&self) -> &R {
        &self.robot
    }
    /// Mutable robot access, between ticks only (to reset a simulation or inject a
    /// disturbance). Call [`Executor::restart`] after moving the arm from outside.
    pub fn robot_mut(&mut self) -> &mut R {
        &mut self.robot
    }
    /// The arm state read by the last tick.
    pub fn arm_state(&self) -> &ArmState {
        &self.arm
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
    pub fn transitions(&self) -> &[u64; EXECUTOR_STATES] {
        self.fsm.transitions()
    }
    /// Chunks accepted so far.
    pub fn chunks_accepted(&self) -> u64 {
        self.chunks_accepted
    }
    /// Ticks run so far.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }
    /// Sequence of the chunk being executed, if any.
    pub fn current_chunk(&self) -> Option<u64> {
        self.plan.active.then_some(self.plan.seq)
    }
    /// The chunk step being executed: the chunk's sequence number and the index of its row
    /// whose waypoint the arm is moving to (`None` without an active plan). What a recorder
    /// labels a frame with: the action the executor is carrying out at that moment.
    pub fn plan_step(&self) -> Option<(u64, usize)> {
        (self.plan.active && self.plan.next < self.plan.t).then_some((self.plan.seq, self.plan.next))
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

    fn transition(&mut self, t: Option<Transition>, now_ns: u64) {
        if let Some((from, to)) = t {
            self.event(Event::Transition { from, to, time_ns: now_ns });
        }
    }

    fn count(&mut self, f: Fault) {
        self.faults[f.index()] += 1;
    }

    fn hold_here(&mut self) {
        let q = self.motion.state().q;
        self.motion.reset(&q);
    }

    /// The robot was reset or moved from outside (a new episode in simulation, an operator
    /// moving the arm): forget the plan and the chunk sequence, re-read the arm and hold its
    /// posture, and flag the next observation as an episode start. Idle afterwards — unless
    /// latched: a latch outlives episodes until [`Executor::reset_latch`].
    pub fn restart(&mut self, now_ns: u64) {
        self.robot.read(&mut self.arm);
        let q = self.arm.q;
        self.restart_at(&q, now_ns);
    }

    /// [`Executor::restart`], holding the arm's last accepted command (`ArmState::q_cmd`)
    /// instead of its measured posture: for a real arm the application moved itself (to an
    /// episode's start posture), whose joint controller still lags its command. Holding the
    /// measured posture would step the command by that tracking error, which a real robot
    /// refuses as a velocity discontinuity.
    pub fn restart_holding_command(&mut self, now_ns: u64) {
        self.robot.read(&mut self.arm);
        let q = self.arm.q_cmd;
        self.restart_at(&q, now_ns);
    }

    fn restart_at(&mut self, q: &[f64; ARM_DOF], now_ns: u64) {
        self.motion.reset(q);
        self.usage.restart();
        self.monitor.reset();
        self.plan.active = false;
        self.accept.forget_sequence();
        self.request = None;
        self.episode_start = true;
        self.last_accept_obs_ns = now_ns;
        self.last_accept_ns = now_ns;
        self.next_obs_ns = now_ns;
        let t = self.fsm.restart();
        self.transition(t, now_ns);
    }

    /// Explicit reset out of Latched (the operator's action): to Holding, fault history
    /// cleared. Does nothing in any other state.
    pub fn reset_latch(&mut self, now_ns: u64) {
        if self.fsm.state() == State::Latched {
            self.hold_here();
            let t = self.fsm.reset_latch();
            self.transition(t, now_ns);
        }
    }

    /// Whether a new chunk would be used now (lockstep: request one). Idle/Holding always;
    /// Nominal once at most `request_threshold` of the plan is left.
    pub fn wants_chunk(&self) -> bool {
        match self.fsm.state() {
            State::Idle | State::Holding => true,
            State::Nominal => self.plan.left_fraction() <= self.cfg.request_threshold,
            State::Stopping | State::Latched => false,
        }
    }

    /// Observations are stamped in simulated time (lockstep): they carry
    /// [`OBS_FLAG_SIM_CLOCK`], and a chunk's `send_time_ns` is in that clock.
    pub fn set_simulated_clock(&mut self, on: bool) {
        self.sim_clock = on;
    }

    /// The outstanding chunk request went unanswered (a lockstep wait ran out): the next
    /// observation asks again.
    pub fn request_unanswered(&mut self) {
        self.request = None;
    }

    /// The delay measured between observations and the chunks answering them.
    pub fn delay(&self) -> &crate::accept::DelayEstimate {
        self.accept.delay()
    }

    /// The observation-age limit in force (ns), which follows the measured delay.
    pub fn max_obs_age_ns(&self) -> u64 {
        self.accept.max_obs_age_ns()
    }

    /// Offer a chunk (at most one per tick). A rejected chunk changes nothing but its counter.
    pub fn offer_chunk(&mut self, c: &ActionChunk, now_ns: u64) -> Result<(), Fault> {
        // Any answer to the outstanding request (or a later observation) ends it, taken or not.
        if self.request.is_some_and(|(seq, _)| c.obs_seq >= seq) {
            self.request = None;
        }
        match self.try_accept(c, now_ns) {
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

    /// What the chunk source saw this tick: whether it found its queue full (chunks beyond
    /// its depth may have been dropped). Call once per tick, before [`Executor::tick`].
    pub fn chunk_queue(&mut self, full: bool) {
        self.flood.full_now = full;
    }

    /// A flood of chunks is being refused.
    pub fn flooded(&self) -> bool {
        self.flood.on
    }

    /// Declare a flood when the queue was found full at `flood_ticks` of the last 128 ticks
    /// (valid chunks are being lost among the others: stop rather than run on whatever gets
    /// through; a policy that keeps up never fills it), and end it once the queue has not been
    /// full for 128 ticks.
    fn watch_flood(&mut self, now_ns: u64) {
        let f = &mut self.flood;
        f.window = (f.window << 1) | u128::from(core::mem::take(&mut f.full_now));
        let full = f.window.count_ones();
        if !f.on && full >= self.cfg.flood_ticks {
            f.on = true;
            match self.fsm.state() {
                State::Latched => self.count(Fault::Class(FaultClass::ChunkFlood)),
                _ => self.fallback(Fault::Class(FaultClass::ChunkFlood), now_ns),
            }
        } else if f.on && full == 0 {
            f.on = false;
        }
    }

    fn try_accept(&mut self, c: &ActionChunk, now_ns: u64) -> Result<usize, Rejection> {
        if self.flood.on {
            return Err((Fault::Class(FaultClass::ChunkFlood), None));
        }
        match self.fsm.state() {
            State::Latched => return Err((Fault::Class(FaultClass::ChunkWhileLatched), None)),
            State::Stopping => return Err((Fault::Class(FaultClass::ChunkWhileStopping), None)),
            _ => {}
        }
        // The latest observation's digest is computed here, once, when a chunk answers it: its
        // task fields are filled in by the driver after the tick that made it.
        let (obs, cached) = (&self.obs, &mut self.obs_digest);
        let rec = self.accept.check(c, now_ns, || *cached.get_or_insert_with(|| obs.digest()))?;
        // Real-time chunking: the frozen steps continue the plan in force, so the chunk is
        // integrated from where that plan's step `first` starts and runs on its time grid.
        let frozen = if c.frozen > 0 { Some(self.frozen_splice(c, &rec)?) } else { None };
        let from = frozen.map_or(rec.pose, |f| self.plan.start_of(f.first));
        // The chunk's own corridor (its planned Δp against its anchors): the monitor's ceiling.
        let d = &mut self.draft;
        d.integrate(c, &from);
        let (delta, tolerance) = match self.monitor.assess(&d.dp[..d.t], &d.anchors[..d.k]) {
            Ok(a) => (a.delta, Some(a.tolerance)),
            // With the corridor off nothing corridor-related refuses a chunk, a chunk that
            // leaves its own anchors included; malformed input still is refused.
            Err(MonitorError::CeilingExceeded { delta, .. }) if !self.cfg.corridor_enabled => (delta, None),
            Err(_) => return Err((Fault::Class(FaultClass::CorridorCeiling), None)),
        };
        let m = &self.cfg.monitor;
        if let (true, Some(tol)) = (self.cfg.corridor_enabled, tolerance) {
            let bounds = crate::accept::PlanBounds { step: tol, drift_min: m.drift_min, drift_frac: m.drift_frac, max: m.plan_max };
            if !crate::accept::plan_agrees(c, &d.dp[..d.t], &bounds) {
                return Err((Fault::Class(FaultClass::PlanMismatch), None));
            }
        }
        let moving = self.fsm.state() == State::Nominal && self.plan.active;
        let (skip, start_ns) = match frozen {
            Some(f) => (f.skip, f.start_ns),
            None => self.plan.splice_point(moving, rec.time_ns, now_ns, c.step_period_ns),
        };
        if skip >= d.t {
            return Err((Fault::Class(FaultClass::ObsTooOld), None));
        }
        d.skip = skip;
        d.start_ns = start_ns;
        d.moving = moving;
        // IK for the first waypoints now (the rest is amortized over the ticks) within a
        // bounded budget, since this runs inside a tick: an unreachable start rejects the chunk
        // before anything changes.
        let seed = self.motion.state().q;
        // No joint may have to move faster than its velocity limit (its envelope, where the arm
        // has one) between waypoints.
        let step_s = c.step_period_ns as f64 * 1e-9;
        let max_step = crate::plan::StepLimit::new(self.robot.limits(), step_s);
        d.solve_first(&mut self.ik, &mut self.kin, &seed, 3 * self.cfg.ik_iters_per_tick, &max_step).map_err(|f| (f, None))?;
        // Accepted: commit.
        let ramp_ns = (self.cfg.start_ramp_ms * 1e6) as u64;
        self.plan.load(c, &self.draft, now_ns, &seed, ramp_ns, self.cfg.start_grace_steps, delta, &max_step);
        self.accept.commit(c);
        self.last_accept_obs_ns = rec.time_ns;
        self.last_accept_ns = now_ns;
        // A start from standstill puts the plan on a time grid of its own: observations move to
        // it (the next one is made now, at the plan's start), so that each one is made at a step
        // boundary and the plan rows it reports start where a chunk answering it starts. A start
        // already on the observations' grid, and a splice in motion, keep it.
        let obs_period = (self.cfg.obs_period_ms * 1e6) as u64;
        if !moving && obs_period == c.step_period_ns && self.next_obs_ns.abs_diff(now_ns) % obs_period != 0 {
            self.next_obs_ns = now_ns;
        }
        self.set_target(now_ns);
        let t = self.fsm.accepted();
        self.transition(t, now_ns);
        Ok(skip)
    }

    /// Where a chunk with frozen steps joins the plan in force (see `ActionChunk::frozen`):
    /// the plan its observation reported must still be the one executing, in motion, with
    /// the chunk's step period; it must have had the frozen steps; and each frozen row must be
    /// that plan's row, bit for bit. Step `i` of the chunk is then the plan's step
    /// `first + i`, due when that one was; the steps already begun are skipped.
    fn frozen_splice(&self, c: &ActionChunk, rec: &crate::accept::ObsRecord) -> Result<FrozenSplice, Rejection> {
        let refuse = Err((Fault::Class(FaultClass::FrozenMismatch), None));
        let (f, p, r) = (c.frozen as usize, &self.plan, rec.plan);
        let continues = self.fsm.state() == State::Nominal && p.active && r.seq != 0 && p.seq == r.seq && p.period_ns() == c.step_period_ns;
        if !continues || f > r.steps || f > c.t as usize || r.first + f > p.t {
            return refuse;
        }
        if (0..f).any(|i| c.actions[i][..PLAN_COLS] != p.row(r.first + i)[..]) {
            return refuse;
        }
        let skip = p.next.saturating_sub(r.first);
        if skip >= c.t as usize {
            return Err((Fault::Class(FaultClass::ObsTooOld), None));
        }
        // Step i is due at the plan's due(first + i) = due(first) + i·period.
        let start_ns = p.due(r.first).saturating_sub(c.step_period_ns);
        Ok(FrozenSplice { first: r.first, skip, start_ns })
    }

    /// Point the motion generator at the current step's waypoint (kept while its IK is behind).
    fn set_target(&mut self, now_ns: u64) {
        let Some(tg) = self.plan.target(now_ns, self.period_ns) else { return };
        self.motion.track(&tg.q, &tg.qd, tg.remaining_s);
        self.plan.target_set = true;
        if self.robot.write_gripper(tg.grip).is_err() {
            self.count(Fault::Class(FaultClass::PlantError));
        }
    }

    /// Stop the arm: brake within the limits, then hold (or latch after repeated faults).
    fn fallback(&mut self, f: Fault, now_ns: u64) {
        self.count(f);
        self.stop_for(f, now_ns);
    }

    /// [`Executor::fallback`] for a fault already counted.
    fn stop_for(&mut self, f: Fault, now_ns: u64) {
        if f == Fault::Class(FaultClass::StaleChunk) {
            // The chunk stream died (policy killed or stalled): a restarted policy may number
            // its chunks from the start again.
            self.accept.forget_sequence();
        }
        let seq = self.plan.seq;
        let check = if f == Fault::Class(FaultClass::CorridorViolation) { self.last_check } else { None };
        self.event(Event::Fault { fault: f, seq, check });
        self.plan.active = false;
        self.monitor.reset();
        self.motion.brake();
        let t = self.fsm.fault(now_ns);
        self.transition(t, now_ns);
    }

    /// A robot that paces the loop ran `periods` cycles without a command from us: it
    /// extrapolated the last one at constant acceleration, per cycle on the command stream's
    /// backward differences (a Franka's documented model). The motion continues from there
    /// ([`Motion::extrapolate_stream`]), so that the next command follows on from what the robot
    /// did rather than steps behind its time (a step back is a velocity discontinuity to the
    /// robot) or on a profile it did not follow: its backward-difference acceleration and jerk
    /// stay those of a continuous stream (`executor/tests/extrapolation.rs`). Call between
    /// ticks. Allocates nothing.
    pub fn advance_motion(&mut self, periods: u64) {
        if periods == 0 {
            return;
        }
        let u = &mut self.usage;
        if u.n < 3 {
            self.motion.extrapolate(periods);
            return;
        }
        // The robot's model: the last command's backward differences, held at constant
        // acceleration and integrated per cycle. The written-command record goes on with the
        // commands it made up, so that the next one is differenced against them.
        let dt = u.dt;
        let [q0, q1, q2] = u.last;
        let (mut q, mut v, mut a) = ([0.0; ARM_DOF], [0.0; ARM_DOF], [0.0; ARM_DOF]);
        for j in 0..ARM_DOF {
            q[j] = q0[j];
            v[j] = (q0[j] - q1[j]) / dt;
            a[j] = (q0[j] - 2.0 * q1[j] + q2[j]) / (dt * dt);
        }
        self.motion.extrapolate_stream(&q, &v, &a, periods);
        // The command after m made-up cycles (m ≥ 0), or one of the last real ones.
        let at = |m: i64| -> [f64; ARM_DOF] {
            match m {
                -1 => q1,
                -2 => q2,
                _ => {
                    let m = m as f64;
                    core::array::from_fn(|j| q[j] + m * dt * v[j] + 0.5 * m * (m + 1.0) * a[j] * dt * dt)
                }
            }
        };
        let n = periods.min(i64::MAX as u64) as i64;
        u.last = [at(n), at(n - 1), at(n - 2)];
    }

    /// The robot reported an error of its own (a reflex, a user stop) and takes no commands
    /// until it is recovered: a stopping fault counted as `plant_error` (once, with the writes
    /// it refuses until then) that latches once the
    /// arm is at rest, whatever the fault count, since only the operator may clear a robot's
    /// error ([`Executor::reset_latch`], then the robot's own recovery). Call once per error,
    /// between ticks; nothing while latched. Allocates nothing.
    pub fn robot_error(&mut self, now_ns: u64) {
        if self.fsm.state() == State::Latched {
            return;
        }
        // The robot refusing the tick's write is how the error usually shows first: that was
        // this error's count.
        let f = Fault::Class(FaultClass::PlantError);
        if self.write_refused {
            if self.fsm.state() != State::Stopping {
                self.stop_for(f, now_ns);
            }
        } else {
            self.fallback(f, now_ns);
        }
        // The writes it refuses until it is recovered are this error's.
        self.write_refused = true;
        self.fsm.escalate();
    }

    /// The policy is known gone (its chunk publisher's process died or left; in lockstep, also
    /// requests left unanswered): call once per loss, between ticks. Counted as `policy_gone`
    /// in every state. Moving: with `on_policy_lost = "stop"` the arm brakes now, as for any
    /// stopping fault, instead of running on for `stale_after_ms`; with `"finish_chunk"` it
    /// completes the accepted plan, whose last waypoint is at rest, and holds there (the stale
    /// limit still stops it if the plan outlasts it). Allocates nothing.
    pub fn policy_lost(&mut self, now_ns: u64) {
        let moving = self.fsm.state() == State::Nominal;
        if moving && self.cfg.on_policy_lost == crate::config::OnPolicyLost::Stop {
            self.fallback(Fault::Class(FaultClass::PolicyGone), now_ns);
            return;
        }
        self.count(Fault::Class(FaultClass::PolicyGone));
        let seq = if self.plan.active { self.plan.seq } else { 0 };
        self.event(Event::PolicyGone { seq, finishing: moving });
    }

    /// Chunk-step boundaries that have passed: check the corridor, move the target on.
    fn advance_plan(&mut self, now_ns: u64) -> Option<StepCheck> {
        let mut check = None;
        while self.fsm.state() == State::Nominal && self.plan.next < self.plan.t && now_ns >= self.plan.due(self.plan.next) {
            let ee = [self.arm.ee.pos.x, self.arm.ee.pos.y, self.arm.ee.pos.z];
            if self.cfg.corridor_enabled {
                let p = &self.plan;
                if !p.monitor_loaded {
                    // Not checked yet (see `Plan::monitor_from`): load the chunk so that checks
                    // start with the step that begins now.
                    let (t, k, next) = (p.t, p.k, p.next + 1);
                    if next >= p.monitor_from && next < t {
                        if self.monitor.load(&p.dp[..t], &p.anchors[..k], next, ee).is_err() {
                            self.fallback(Fault::Class(FaultClass::CorridorCeiling), now_ns);
                            break;
                        }
                        self.plan.monitor_loaded = true;
                    }
                } else if let Ok(c) = self.monitor.observe(ee) {
                    check = Some(c);
                    self.last_check = Some(c);
                    if c.verdict == Verdict::Sustained {
                        self.fallback(Fault::Class(FaultClass::CorridorViolation), now_ns);
                        break;
                    }
                }
            }
            self.plan.next += 1;
            self.plan.target_set = false;
            self.set_target(now_ns);
        }
        if self.fsm.state() == State::Nominal && self.plan.next >= self.plan.t && self.motion.finished() {
            // The queue ran dry: the last waypoint has zero velocity, so the arm is at rest.
            self.plan.active = false;
            self.monitor.reset();
            self.hold_here();
            let t = self.fsm.ran_dry();
            self.transition(t, now_ns);
        }
        check
    }

    /// When the next waypoint switch is `prefetch_ticks` ticks away, have its trajectory
    /// calculated off this thread (see [`Motion::prefetch`]): the target the plan will set
    /// then, at the tick time it will be set. Ticks are `now + k·period` (the loop's clock
    /// is its schedule), so the prediction holds unless something changes the plan first.
    fn prefetch_next(&mut self, now_ns: u64) {
        let ahead = self.cfg.prefetch_ticks as u64;
        if ahead == 0 || self.fsm.state() != State::Nominal || !self.plan.target_set || self.plan.next >= self.plan.t {
            return;
        }
        let due = self.plan.due(self.plan.next);
        // The switch happens on the first tick at or after `due`.
        let ticks = due.saturating_sub(now_ns).div_ceil(self.period_ns);
        if ticks != ahead {
            return;
        }
        let switch_ns = now_ns + ticks * self.period_ns;
        if let Some(tg) = self.plan.target_at(self.plan.next + 1, switch_ns, self.period_ns) {
            self.motion.prefetch(ticks as u32, &tg.q, &tg.qd, tg.remaining_s);
        }
    }

    /// Prefetched trajectories used, and ones calculated at the switch despite a prefetch.
    pub fn prefetch_counts(&self) -> (u64, u64) {
        self.motion.prefetch_counts()
    }

    /// A trajectory prefetch is still being calculated (tests wait on this between ticks).
    pub fn prefetch_pending(&self) -> bool {
        self.motion.prefetch_pending()
    }

    /// Update the motion generator; a failure brakes, and a failing brake latches.
    fn update_motion(&mut self, now_ns: u64) {
        let err = match self.motion.update() {
            Ok(_) => return,
            Err(e) => e,
        };
        if matches!(err, MotionError::NoRoom { .. } | MotionError::PositionLimits) && self.fsm.state() != State::Stopping {
            // The step was refused before it was commanded (or no trajectory to the target
            // stays within the position limits): brake from the last command, which still
            // leaves every joint its room. A stopping fault, not a failure of the generator.
            self.fallback(Fault::Class(FaultClass::JointLimit), now_ns);
            if self.motion.update().is_err() {
                self.count(Fault::Class(FaultClass::MotionError));
                self.hold_here();
                let t = self.fsm.latch_now();
                self.transition(t, now_ns);
            }
            return;
        }
        if self.fsm.state() == State::Stopping {
            // Even the brake failed: hold the last command (the robot keeps it) and latch.
            // This is the one path that can stop the command abruptly; it needs Ruckig to
            // fail on a plain velocity-to-zero problem, which the oracle test never saw.
            self.count(Fault::Class(FaultClass::MotionError));
            self.hold_here();
            self.plan.active = false;
            let t = self.fsm.latch_now();
            self.transition(t, now_ns);
        } else {
            // Tracking failed: brake from the current state, within the limits.
            self.fallback(Fault::Class(FaultClass::MotionError), now_ns);
            self.fsm.escalate();
            if self.motion.update().is_err() {
                self.hold_here();
                let t = self.fsm.latch_now();
                self.transition(t, now_ns);
            }
        }
    }

    /// One control period.
    pub fn tick(&mut self, now_ns: u64) -> TickInfo {
        self.ticks += 1;
        self.robot.read(&mut self.arm);
        self.watch_flood(now_ns);

        if self.fsm.state() == State::Nominal {
            if now_ns.saturating_sub(self.last_accept_ns) as f64 > self.cfg.stale_after_ms * 1e6 {
                self.fallback(Fault::Class(FaultClass::StaleChunk), now_ns);
            } else {
                match self.plan.solve_ahead(&mut self.ik, &mut self.kin, self.cfg.ik_iters_per_tick) {
                    Ok(()) => {}
                    Err(Fault::Class(FaultClass::IkDiscontinuity)) => {
                        // The chunk's tail is refused; what comes before it still runs.
                        self.count(Fault::Class(FaultClass::IkDiscontinuity));
                        self.event(Event::Rejected { seq: self.plan.seq, fault: Fault::Class(FaultClass::IkDiscontinuity), detail: None });
                    }
                    Err(f) => self.fallback(f, now_ns),
                }
            }
        }
        let mut check = None;
        if self.fsm.state() == State::Nominal {
            if !self.plan.target_set {
                self.set_target(now_ns);
            }
            check = self.advance_plan(now_ns);
        }
        self.update_motion(now_ns);
        self.prefetch_next(now_ns);
        if self.fsm.state() == State::Stopping && self.motion.at_rest(self.cfg.fallback.rest_velocity) {
            self.hold_here();
            let t = self.fsm.at_rest();
            self.transition(t, now_ns);
        }
        let q = self.motion.state().q;
        if self.robot.write_joint_targets(&q).is_ok() {
            let Self { usage, robot, .. } = self;
            usage.written(&q, robot.limits());
            self.write_refused = false;
        } else {
            // The arm keeps its last accepted command: so does the motion, from rest there,
            // so that whatever follows (the brake, a hold, a resume) continues from what the
            // arm was actually commanded.
            if self.fsm.state() == State::Nominal {
                self.fallback(Fault::Class(FaultClass::PlantError), now_ns);
            } else if !self.write_refused {
                self.count(Fault::Class(FaultClass::PlantError));
            }
            self.write_refused = true;
            self.robot.read(&mut self.arm);
            let q_cmd = self.arm.q_cmd;
            self.motion.reset(&q_cmd);
            if self.fsm.state() == State::Stopping {
                let t = self.fsm.at_rest();
                self.transition(t, now_ns);
            }
        }
        for _ in 0..self.substeps {
            self.robot.step();
        }

        let observation_due = now_ns >= self.next_obs_ns;
        if observation_due {
            let obs_period = (self.cfg.obs_period_ms * 1e6) as u64;
            self.next_obs_ns += obs_period;
            if self.next_obs_ns <= now_ns {
                self.next_obs_ns = now_ns + obs_period;
            }
            self.make_observation(now_ns);
        }
        TickInfo { observation_due, state: self.fsm.state(), check }
    }

    /// Fill the arm's part of the observation; the task fields (`task_id`, `goal`, `object`)
    /// are left as they were, for the driver to fill ([`Executor::observation_mut`]).
    fn make_observation(&mut self, now_ns: u64) {
        // The previous observation is final now (published as it is): seal its digest before
        // its content is overwritten, so chunks answering it are held to what was published.
        if self.accept.next_obs_seq() > 0 {
            let d = self.obs_digest.take().unwrap_or_else(|| self.obs.digest());
            self.accept.seal(self.obs.seq, d);
        }
        self.obs_digest = None;
        self.robot.read(&mut self.arm);
        let wants = self.wants_chunk();
        let a = &self.arm;
        let o = &mut self.obs;
        o.time_ns = now_ns;
        o.n_joints = ARM_DOF as u32;
        o.q[..ARM_DOF].copy_from_slice(&a.q);
        o.qd[..ARM_DOF].copy_from_slice(&a.qd);
        o.ee_pos = [a.ee.pos.x, a.ee.pos.y, a.ee.pos.z];
        o.ee_quat = a.ee.quat_wxyz();
        o.gripper = a.gripper_cmd;
        o.gripper_width = a.gripper_width;
        // FK of the command: recorded for splicing (see `accept::ObsRecord`) and published.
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
        if self.sim_clock {
            flags |= OBS_FLAG_SIM_CLOCK;
        }
        // A request whose answer could no longer be accepted is given up: ask again.
        let max_age = self.accept.max_obs_age_ns();
        if self.request.is_some_and(|(_, t)| now_ns.saturating_sub(t) > max_age) {
            self.request = None;
        }
        let ask = wants && self.request.is_none();
        if ask {
            flags |= OBS_FLAG_REQUEST_CHUNK;
        }
        o.flags = flags;
        // The rest of the plan, for a policy that continues it (real-time chunking).
        let p = &self.plan;
        let plan = if p.active && self.fsm.state() == State::Nominal && p.next < p.t { PlanRef { seq: p.seq, first: p.next, steps: p.t - p.next } } else { PlanRef::NONE };
        o.plan_seq = plan.seq;
        o.plan_steps = plan.steps as u32;
        for (i, row) in o.plan.iter_mut().enumerate() {
            *row = if i < plan.steps { *p.row(plan.first + i) } else { [0.0; PLAN_COLS] };
        }
        o.delay_steps = self.accept.delay().steps();
        o.seq = self.accept.publish(now_ns, pose, plan);
        if ask {
            self.request = Some((o.seq, now_ns));
        }
    }

    /// The latest observation (valid after a tick that reported `observation_due`).
    pub fn observation(&self) -> &Observation {
        &self.obs
    }

    /// The latest observation, to fill in its task fields (`task_id`, `goal`, `object`:
    /// the executor knows none of them) before it is published; with the robot, whose
    /// world a simulation reads them from.
    pub fn observation_mut(&mut self) -> (&R, &mut Observation) {
        self.obs_digest = None;
        (&self.robot, &mut self.obs)
    }

    /// Fill and return the telemetry record (without the loop's timing statistics, which the
    /// runner owns and adds: `runner::LoopStats::fill`).
    pub fn telemetry(&mut self, now_ns: u64) -> &Telemetry {
        let t = &mut self.telemetry;
        t.seq += 1;
        t.time_ns = now_ns;
        t.ticks = self.ticks;
        t.chunk_seq = if self.plan.active { self.plan.seq } else { 0 };
        t.chunk_age_ns = now_ns.saturating_sub(self.last_accept_obs_ns);
        t.chunks_accepted = self.chunks_accepted;
        t.state = self.fsm.state() as u32;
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
        t.transitions_into.copy_from_slice(self.fsm.transitions());
        let m = self.motion.state();
        t.q_cmd[..ARM_DOF].copy_from_slice(&self.usage.last[0]);
        t.qd_cmd[..ARM_DOF].copy_from_slice(&m.qd);
        self.usage.report(t);
        &self.telemetry
    }
}
