//! The loop around [`Executor::tick`]: absolute deadlines on an injected [`Clock`], one poll of
//! the chunk source per tick, observations and telemetry at the chunk-step rate, timing
//! statistics (owned here, not by the executor), and a logger thread that formats events off
//! the hot path. `corridor-executor`, `bench-jitter` and the examples all run this loop.

use std::sync::atomic::{AtomicBool, Ordering};

use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::{ActionChunk, Observation, Telemetry};
use corridor_arm::Robot;
use heapless::spsc::{Consumer, Producer, Queue};

use crate::clock::{monotonic_ns, Clock};
use crate::fault::Fault;
use crate::log_event::Event;
use crate::exec::Executor;
use crate::stats::Histogram;

/// What a chunk source knows of the policy behind it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyLink {
    /// Not known (no policy seen yet, or a source that cannot tell).
    Unknown,
    /// A policy is publishing: its process is alive.
    Connected,
    /// The policy that was there is gone (its process died or it left) and no other came.
    Gone,
}

/// Where chunks come from. `poll`, `link` and `take_lost` must not block or allocate.
pub trait ChunkSource {
    /// Offer every chunk that arrived since the last poll to `f`, oldest first (at most the
    /// queue's capacity: bounded work). Each is offered to the executor in turn, so a flood of
    /// invalid chunks is rejected and counted while a valid one among them is still taken: no
    /// flood of one class can starve the policy by pushing it out one chunk per tick.
    fn poll(&mut self, f: &mut dyn FnMut(&ActionChunk));
    /// The last poll found the queue at its capacity: chunks beyond it may have been dropped
    /// (the executor declares a flood when this lasts, see `ExecutorConfig::flood_ticks`).
    fn overflowed(&self) -> bool {
        false
    }
    /// The policy's state now. Default: [`PolicyLink::Unknown`] (a source that cannot tell;
    /// then only `stale_after_ms`, and in lockstep unanswered requests, notice a dead one).
    fn link(&self) -> PolicyLink {
        PolicyLink::Unknown
    }
    /// Whether a policy was lost since the last call: true once per loss, so a loss is handed
    /// to the executor once however many runs (episodes) the source outlives. Default: never.
    fn take_lost(&mut self) -> bool {
        false
    }
}

/// Where observations and telemetry go. Must not block or allocate.
pub trait Sink {
    /// Publish an observation.
    fn observation(&mut self, o: &Observation);
    /// Publish telemetry.
    fn telemetry(&mut self, t: &Telemetry);
}

/// A source with nothing in it.
#[derive(Debug, Default)]
pub struct NoChunks;
impl ChunkSource for NoChunks {
    fn poll(&mut self, _f: &mut dyn FnMut(&ActionChunk)) {}
}

/// A sink that drops everything.
#[derive(Debug, Default)]
pub struct NullSink;
impl Sink for NullSink {
    fn observation(&mut self, _o: &Observation) {}
    fn telemetry(&mut self, _t: &Telemetry) {}
}

/// How a run goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// Keep going.
    Continue,
    /// End the run.
    Stop,
}

/// What drives the executor from outside: the application around the arm (episodes, success
/// checks, an operator). Called from the control loop, so it must not block or allocate.
pub trait Supervisor<R: Robot> {
    /// Fill the task fields of an observation about to be published (`task_id`, `goal`,
    /// `object`): a simulation's ground truth, a perception module's estimate. Default: none.
    fn observe(&mut self, _robot: &R, _obs: &mut Observation) {}
    /// After each tick: keep going or stop. May act on the executor between ticks (an
    /// operator's latch reset).
    fn after_tick(&mut self, ex: &mut Executor<R>, now_ns: u64) -> Stop;
}

/// A [`Supervisor`] from a closure that only decides when to stop.
#[derive(Debug)]
pub struct Until<F>(pub F);
impl<R: Robot, F: FnMut(&mut Executor<R>, u64) -> Stop> Supervisor<R> for Until<F> {
    fn after_tick(&mut self, ex: &mut Executor<R>, now_ns: u64) -> Stop {
        (self.0)(ex, now_ns)
    }
}

/// Timing statistics of a loop: lateness against the ideal schedule, compute per tick, and
/// ticks whose compute ran past the period. HDR histograms sized at construction.
#[derive(Debug)]
pub struct LoopStats {
    /// Wake time minus deadline (ns).
    pub lateness: Histogram,
    /// Work per tick: poll, offer, tick, publish (ns). In lockstep, without the wait for the
    /// policy's answer.
    pub compute: Histogram,
    /// Ticks whose compute ran past the next deadline.
    pub overruns: u64,
}

impl Default for LoopStats {
    fn default() -> Self {
        Self { lateness: Histogram::new(), compute: Histogram::new(), overruns: 0 }
    }
}

impl LoopStats {
    /// Add the loop's timing to a telemetry record.
    pub fn fill(&self, t: &mut Telemetry) {
        t.overruns = self.overruns;
        t.lateness_ns = self.lateness.summary();
        t.compute_ns = self.compute.summary();
    }
}

const LOG_QUEUE: usize = 1024;

/// The RT side of the event log: a lock-free single-producer queue.
pub struct EventLog {
    tx: Producer<'static, Event>,
    /// Events lost because the logger fell behind.
    pub dropped: u64,
}

impl core::fmt::Debug for EventLog {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("EventLog").field("dropped", &self.dropped).finish()
    }
}

/// Start the logger thread (allocates once, here) and return the RT side.
pub fn spawn_logger(stop: &'static AtomicBool) -> std::io::Result<(EventLog, std::thread::JoinHandle<()>)> {
    let q: &'static mut Queue<Event, LOG_QUEUE> = Box::leak(Box::new(Queue::new()));
    let (tx, rx) = q.split();
    let h = std::thread::Builder::new().name("executor-log".into()).spawn(move || log_loop(rx, stop))?;
    Ok((EventLog { tx, dropped: 0 }, h))
}

fn log_loop(mut rx: Consumer<'static, Event>, stop: &'static AtomicBool) {
    let mut off = crate::rt::OffControlCpu::new();
    loop {
        off.check();
        while let Some(e) = rx.dequeue() {
            log_event(&e);
        }
        if stop.load(Ordering::Relaxed) {
            while let Some(e) = rx.dequeue() {
                log_event(&e);
            }
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Format one event as a log line.
pub fn log_event(e: &Event) {
    match *e {
        Event::Accepted { seq, skipped, delta } => tracing::debug!(seq, skipped, delta_mm = delta * 1e3, "chunk accepted"),
        Event::Rejected { seq, fault, detail } => match detail {
            Some(d) => tracing::warn!(seq, reason = Fault::name_of(fault.index()), detail = %d, "chunk rejected"),
            None => tracing::warn!(seq, reason = Fault::name_of(fault.index()), "chunk rejected"),
        },
        Event::Fault { fault, seq, check: Some(c) } => tracing::warn!(
            chunk = seq,
            fault = Fault::name_of(fault.index()),
            step = c.step,
            increment_mm = c.increment_distance * 1e3,
            tolerance_mm = c.tolerance * 1e3,
            drift_mm = c.drift.map(|d| d * 1e3),
            drift_tolerance_mm = c.drift_tolerance * 1e3,
            "fault: stopping the arm"
        ),
        Event::Fault { fault, seq, check: None } => tracing::warn!(chunk = seq, fault = Fault::name_of(fault.index()), "fault: stopping the arm"),
        Event::PolicyGone { seq, finishing: true } => tracing::warn!(chunk = seq, fault = "policy_gone", "no policy: finishing the accepted plan, then holding (on_policy_lost = finish_chunk)"),
        Event::PolicyGone { finishing: false, .. } => tracing::warn!(fault = "policy_gone", "no policy: the arm stays at rest"),
        Event::Transition { from, to, time_ns } => tracing::info!(from = from.name(), to = to.name(), t_s = time_ns as f64 * 1e-9, "state"),
    }
}

impl EventLog {
    /// Move the executor's queued events to the logger (no allocation, no lock).
    pub fn forward<R: Robot>(&mut self, ex: &mut Executor<R>) {
        let mut dropped = 0;
        let tx = &mut self.tx;
        ex.drain_events(|e| {
            if tx.enqueue(e).is_err() {
                dropped += 1;
            }
        });
        self.dropped += dropped;
    }
}

/// Everything one loop iteration touches besides the executor.
pub struct Io<'a, R: Robot> {
    /// Chunks in.
    pub source: &'a mut dyn ChunkSource,
    /// Observations and telemetry out.
    pub sink: &'a mut dyn Sink,
    /// The event log.
    pub log: &'a mut EventLog,
    /// The application around the arm.
    pub supervisor: &'a mut dyn Supervisor<R>,
    /// Set (e.g. by a signal handler) to end the run after the current tick.
    pub shutdown: &'a AtomicBool,
}

impl<R: Robot> core::fmt::Debug for Io<'_, R> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Io").finish_non_exhaustive()
    }
}

/// One iteration's work at `now`: poll once, tick, publish what is due. Returns whether an
/// observation asking for a chunk went out.
///
/// `telemetry_due`: `None` publishes the telemetry record on the observation's own tick;
/// `Some(flag)` publishes it on the tick after (the wall-clock loop): an observation tick is
/// the loop's heaviest after a waypoint switch, with which it mostly coincides, and the record's
/// timing percentiles cost microseconds, which the next (plain) tick has to spare.
fn iterate<R: Robot>(ex: &mut Executor<R>, io: &mut Io<'_, R>, stats: &LoopStats, now: u64, telemetry_due: Option<&mut bool>, mut held: Option<&mut Held>) -> bool {
    match held.as_deref_mut() {
        Some(h) => {
            h.release(ex, now);
            io.source.poll(&mut |c| h.take(ex, c, now));
        }
        None => io.source.poll(&mut |c| {
            let _ = ex.offer_chunk(c, now);
        }),
    }
    ex.chunk_queue(io.source.overflowed());
    let info = ex.tick(now);
    let mut asked = false;
    let publish = |ex: &mut Executor<R>, io: &mut Io<'_, R>| {
        let mut t = *ex.telemetry(now);
        stats.fill(&mut t);
        io.sink.telemetry(&t);
    };
    let deferred = match telemetry_due {
        Some(due) => {
            if core::mem::replace(due, info.observation_due) {
                publish(ex, io);
            }
            true
        }
        None => false,
    };
    if info.observation_due {
        let (robot, obs) = ex.observation_mut();
        io.supervisor.observe(robot, obs);
        io.sink.observation(ex.observation());
        asked = ex.observation().flags & OBS_FLAG_REQUEST_CHUNK != 0;
        if !deferred {
            publish(ex, io);
        }
    }
    asked
}

/// Lockstep: the longest a chunk is held for its stamped arrival after its observation
/// (simulated ns). A stamp beyond it is not a simulated latency (a policy stamping its host's
/// monotonic clock, say): such a chunk is offered as it comes.
pub const HOLD_MAX_NS: u64 = 60_000_000_000;

/// Lockstep: a chunk that answers before its policy's simulated latency has passed (its
/// `send_time_ns`, in simulated time, is later than now), held until simulated time reaches it
/// so that the arm keeps executing while the policy "thinks". One slot: a policy asked once
/// per request has at most one answer in flight.
#[derive(Debug)]
pub struct Held {
    chunk: ActionChunk,
    full: bool,
}

impl Default for Held {
    fn default() -> Self {
        Self { chunk: ActionChunk::zeroed(), full: false }
    }
}

impl Held {
    /// Offer `c` now, or hold it until its stamp.
    fn take<R: Robot>(&mut self, ex: &mut Executor<R>, c: &ActionChunk, now: u64) {
        let due = c.send_time_ns;
        if due <= now || due.saturating_sub(c.obs_time_ns) > HOLD_MAX_NS {
            let _ = ex.offer_chunk(c, now);
            return;
        }
        if self.full {
            // A second answer in flight: the older one is offered now rather than lost.
            let _ = ex.offer_chunk(&self.chunk, now);
        }
        self.chunk = *c;
        self.full = true;
    }

    /// Offer the held chunk once simulated time has reached its stamp.
    fn release<R: Robot>(&mut self, ex: &mut Executor<R>, now: u64) {
        if self.full && self.chunk.send_time_ns <= now {
            self.full = false;
            let _ = ex.offer_chunk(&self.chunk, now);
        }
    }

    /// A chunk is held.
    pub fn holding(&self) -> bool {
        self.full
    }
}

/// The fixed-rate loop: run until the supervisor says stop or `shutdown` is set. Lateness is
/// measured against the ideal schedule `t0 + k·period`; after an overrun the schedule skips the
/// missed deadlines rather than bursting to catch up. How the loop waits is the clock's
/// business ([`crate::clock::WallClock`]: `clock_nanosleep(TIMER_ABSTIME)` plus a short spin).
///
/// The executor's time is the schedule: each tick runs at its deadline `t0 + k·period`, not
/// at the instant it woke (wake − deadline is the lateness, recorded). Its motion generator
/// advances one period per tick whatever the wake jitter, so waypoint arrival times are on
/// the same grid, and the tick a waypoint switches on is known ahead (trajectory prefetch).
///
/// # Example
/// Half a second of the fixed-rate loop on the mock arm in simulated time, without a policy:
/// ```rust
/// use std::sync::atomic::AtomicBool;
///
/// use corridor_arm::KinematicArm;
/// use corridor_executor::clock::SimClock;
/// use corridor_executor::runner::{self, Io, LoopStats, NoChunks, NullSink, Stop, Until};
/// use corridor_executor::{Executor, ExecutorConfig, State};
///
/// static LOGGER_STOP: AtomicBool = AtomicBool::new(false);
///
/// let t0 = 1_000_000_000;
/// let mut ex = Executor::new(ExecutorConfig::default(), KinematicArm::new(0.001), t0)?;
/// let (mut log, _logger) = runner::spawn_logger(&LOGGER_STOP)?;
/// let end = t0 + 500_000_000;
/// let mut until = Until(|_: &mut Executor<KinematicArm>, now: u64| if now >= end { Stop::Stop } else { Stop::Continue });
/// let shutdown = AtomicBool::new(false);
/// let mut io = Io { source: &mut NoChunks, sink: &mut NullSink, log: &mut log, supervisor: &mut until, shutdown: &shutdown };
/// let mut stats = LoopStats::default();
/// runner::run(&mut ex, &mut SimClock::new(t0), &mut io, &mut stats);
///
/// assert_eq!(ex.ticks(), 501); // t0, t0 + 1 ms, …, t0 + 500 ms
/// assert_eq!(ex.state(), State::Idle); // no chunk: the arm never moved
/// assert_eq!(stats.overruns, 0); // simulated time waits for the compute
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn run<R: Robot, C: Clock>(ex: &mut Executor<R>, clock: &mut C, io: &mut Io<'_, R>, stats: &mut LoopStats) {
    let period = ex.period_ns();
    let t0 = clock.now_ns();
    let mut k: u64 = 0;
    let mut telemetry_due = false;
    loop {
        let deadline = t0 + k * period;
        clock.sleep_until(deadline);
        let wake = clock.now_ns();
        let start = monotonic_ns();
        stats.lateness.record(wake.saturating_sub(deadline));
        // A policy known dead stops the arm now (within the source's detection period) rather
        // than after `stale_after_ms` of executing a plan nobody will correct. One atomic
        // load per tick; whoever watches the policy does the slow part on its own thread.
        if io.source.take_lost() {
            ex.policy_lost(deadline);
        }
        iterate(ex, io, stats, deadline, Some(&mut telemetry_due), None);
        stats.compute.record(monotonic_ns().saturating_sub(start));
        io.log.forward(ex);
        k += 1;
        let now = clock.now_ns();
        if now > t0 + k * period {
            stats.overruns += 1;
            k = (now - t0) / period + 1;
        }
        if io.shutdown.load(Ordering::Relaxed) || io.supervisor.after_tick(ex, deadline) == Stop::Stop {
            break;
        }
    }
}

/// The robot paces the loop: a real arm whose state packets are the clock (its
/// [`Robot::step`] sends the command and waits for the next state). `clock` reads the robot's
/// time (it never sleeps), and each tick runs at that time, so trajectories are sampled at the
/// robot's time: after a cycle the robot ran without us, the next command is the one for the
/// robot's new time, not a step behind ([`Executor::advance_motion`]). Lateness records how far
/// the robot's time ran past the next cycle (missed cycles × period); overruns count the ticks
/// that missed one. Compute includes the wait for the robot's next state.
pub fn run_paced<R: Robot, C: Clock>(ex: &mut Executor<R>, clock: &mut C, io: &mut Io<'_, R>, stats: &mut LoopStats) {
    let period = ex.period_ns();
    let mut expected = clock.now_ns();
    let mut telemetry_due = false;
    loop {
        let now = clock.now_ns();
        let start = monotonic_ns();
        stats.lateness.record(now.saturating_sub(expected));
        if now > expected {
            stats.overruns += 1;
            // The robot extrapolated those cycles: the motion continues from where that put it
            // (a second's worth at most; beyond that the robot has long stopped itself).
            ex.advance_motion(((now - expected) / period).min(1000));
        }
        if io.source.take_lost() {
            ex.policy_lost(now);
        }
        iterate(ex, io, stats, now, Some(&mut telemetry_due), None);
        stats.compute.record(monotonic_ns().saturating_sub(start));
        io.log.forward(ex);
        expected = now + period;
        if io.shutdown.load(Ordering::Relaxed) || io.supervisor.after_tick(ex, now) == Stop::Stop {
            break;
        }
    }
}

/// What a lockstep run does about its policy ([`run_lockstep_with`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lockstep {
    /// Wall time to wait for each requested chunk.
    pub wait: std::time::Duration,
    /// After this many requests in a row went unanswered for `wait`, the policy counts as lost
    /// (a live process that stopped answering); 0: never. A policy whose process died or left
    /// is lost as soon as the source says so ([`ChunkSource::link`]), whatever this is.
    pub lost_after_misses: u32,
    /// What a lost policy leads to, once the arm is at rest.
    pub on_lost: OnLost,
}

/// What a lockstep run does once its policy is lost and the arm is at rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnLost {
    /// End the run ([`RunEnd::PolicyLost`]).
    End,
    /// Hold simulated time until a policy is back (a new one connects, or a chunk arrives),
    /// then go on.
    WaitForNew,
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// The supervisor said stop, or `shutdown` was set.
    Finished,
    /// The policy was lost and the arm brought to rest ([`OnLost::End`]).
    PolicyLost,
}

fn publish_telemetry<R: Robot>(ex: &mut Executor<R>, io: &mut Io<'_, R>, stats: &LoopStats, now: u64) {
    let mut t = *ex.telemetry(now);
    stats.fill(&mut t);
    io.sink.telemetry(&t);
}

/// Lockstep in simulated time: like [`run`], but when an observation asks for a chunk the
/// clock stands still until one arrives (or `wait` of wall time passes), so evaluation is
/// deterministic given the policy's answers and as fast as the compute allows. Observations
/// carry `OBS_FLAG_SIM_CLOCK`; a chunk stamped to arrive later in simulated time (the
/// policy's latency, `send_time_ns`) is [`Held`] until then while the arm executes on. Lateness is
/// zero by construction; compute excludes the wait for the policy. A policy the source reports
/// gone ends the run once the arm is at rest ([`run_lockstep_with`] for the other options).
pub fn run_lockstep<R: Robot>(ex: &mut Executor<R>, clock: &mut crate::clock::SimClock, io: &mut Io<'_, R>, stats: &mut LoopStats, wait: std::time::Duration) -> RunEnd {
    run_lockstep_with(ex, clock, io, stats, Lockstep { wait, lost_after_misses: 0, on_lost: OnLost::End })
}

/// [`run_lockstep`] with its policy options. A lost policy (the source reports it gone, or
/// `lost_after_misses` requests in a row went unanswered) is handed to the executor once
/// ([`Executor::policy_lost`]: the arm brakes, or finishes its plan); no request waits for a
/// dead policy, so simulated time runs on until the arm is at rest; then the run ends or holds
/// for a new policy (`on_lost`). Not a real-time loop: it logs from this thread.
pub fn run_lockstep_with<R: Robot>(ex: &mut Executor<R>, clock: &mut crate::clock::SimClock, io: &mut Io<'_, R>, stats: &mut LoopStats, opts: Lockstep) -> RunEnd {
    use crate::fallback::State;
    let period = ex.period_ns();
    // A loss reported in an earlier run (episode) still holds until a policy is back.
    let mut lost = io.source.link() == PolicyLink::Gone;
    let mut misses = 0u32;
    ex.set_simulated_clock(true);
    let mut held = Held::default();
    loop {
        let now = clock.now_ns();
        let start = monotonic_ns();
        if io.source.take_lost() {
            ex.policy_lost(now);
            lost = true;
        }
        let asked = iterate(ex, io, stats, now, None, Some(&mut held));
        let mut spent = monotonic_ns().saturating_sub(start);
        stats.lateness.record(0);
        if asked && !lost {
            // Wait (wall time) for the answer before simulated time moves on, so the chunk is
            // spliced at the time of the observation it was computed from.
            let until_wall = std::time::Instant::now() + opts.wait;
            let mut got = false;
            while !got && std::time::Instant::now() < until_wall && !io.shutdown.load(Ordering::Relaxed) && io.source.link() != PolicyLink::Gone {
                io.source.poll(&mut |c| {
                    got = true;
                    let t = monotonic_ns();
                    held.take(ex, c, now);
                    spent += monotonic_ns().saturating_sub(t);
                });
                if !got {
                    std::thread::sleep(std::time::Duration::from_micros(100));
                }
            }
            if got {
                misses = 0;
            } else if io.source.link() != PolicyLink::Gone && !io.shutdown.load(Ordering::Relaxed) {
                ex.request_unanswered();
                misses += 1;
                let wait_ms = opts.wait.as_millis() as u64;
                if opts.lost_after_misses > 0 && misses >= opts.lost_after_misses {
                    tracing::warn!(misses, wait_ms, "lockstep: the policy left {misses} chunk requests in a row unanswered: lost");
                    ex.policy_lost(now);
                    lost = true;
                } else {
                    tracing::warn!(misses, of = opts.lost_after_misses, wait_ms, "lockstep: no chunk within the wait (--chunk-wait-ms); asking again");
                }
            }
        }
        stats.compute.record(spent);
        io.log.forward(ex);
        clock.sleep_until(now + period);
        if io.shutdown.load(Ordering::Relaxed) {
            break;
        }
        if lost && !matches!(ex.state(), State::Nominal | State::Stopping) {
            // Telemetry goes out with observations only; whoever watches sees the arm at rest.
            publish_telemetry(ex, io, stats, now);
            match opts.on_lost {
                OnLost::End => {
                    tracing::error!(state = ex.state().name(), "lockstep: the policy is lost and the arm is at rest: ending the run");
                    return RunEnd::PolicyLost;
                }
                OnLost::WaitForNew => {
                    tracing::warn!(state = ex.state().name(), "lockstep: the policy is lost and the arm is at rest: holding simulated time until a policy connects");
                    let mut seen_gone = io.source.link() == PolicyLink::Gone;
                    let mut chunk = false;
                    let mut last_tel = std::time::Instant::now();
                    while !io.shutdown.load(Ordering::Relaxed) && !chunk {
                        if last_tel.elapsed() >= std::time::Duration::from_millis(100) {
                            // Still here, still holding: for whoever watches the telemetry.
                            publish_telemetry(ex, io, stats, now);
                            last_tel = std::time::Instant::now();
                        }
                        let l = io.source.link();
                        seen_gone |= l == PolicyLink::Gone;
                        if seen_gone && l == PolicyLink::Connected {
                            break;
                        }
                        io.source.poll(&mut |c| {
                            chunk = true;
                            let _ = ex.offer_chunk(c, now);
                        });
                        io.log.forward(ex);
                        std::thread::sleep(std::time::Duration::from_millis(1));
                    }
                    // The loss was handed over already; a later one is a new loss.
                    let _ = io.source.take_lost();
                    tracing::info!("lockstep: a policy is back; going on");
                    lost = false;
                    misses = 0;
                }
            }
        }
        if io.supervisor.after_tick(ex, now) == Stop::Stop {
            break;
        }
    }
    RunEnd::Finished
}
