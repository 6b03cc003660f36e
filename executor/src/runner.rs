//! The loop around [`Executor::tick`]: absolute deadlines on an injected [`Clock`], one poll of
//! the chunk source per tick, observations and telemetry at the chunk-step rate, timing
//! statistics, and a logger thread that formats events off the hot path.

use std::sync::atomic::{AtomicBool, Ordering};

use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::{ActionChunk, Observation, Telemetry};
use heapless::spsc::{Consumer, Producer, Queue};
use sim_bridge::Plant;

use crate::clock::{monotonic_ns, Clock};
use crate::events::{Event, Fault};
use crate::exec::Executor;

/// Where chunks come from. `poll` hands at most one chunk to `f` and must not block or
/// allocate.
pub trait ChunkSource {
    /// Offer the next available chunk, if any, to `f`.
    fn poll(&mut self, f: &mut dyn FnMut(&ActionChunk));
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
    loop {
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
        Event::Transition { from, to, time_ns } => tracing::info!(from = from.name(), to = to.name(), t_s = time_ns as f64 * 1e-9, "state"),
    }
}

impl EventLog {
    /// Move the executor's queued events to the logger (no allocation, no lock).
    pub fn forward<P: Plant>(&mut self, ex: &mut Executor<P>) {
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

/// How a run ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// Keep going.
    Continue,
    /// End the run.
    Stop,
}

/// Run the fixed-rate loop until `until` says stop (checked once per tick, after it; it may
/// also act on the executor, e.g. an operator reset) or
/// `shutdown` is set. Lateness is measured against the ideal schedule `t0 + k·period`;
/// after an overrun the schedule skips the missed deadlines rather than bursting to catch up.
pub fn run<P: Plant, C: Clock>(
    ex: &mut Executor<P>,
    clock: &mut C,
    source: &mut dyn ChunkSource,
    sink: &mut dyn Sink,
    log: &mut EventLog,
    shutdown: &AtomicBool,
    until: &mut dyn FnMut(&mut Executor<P>, u64) -> Stop,
) {
    let period = ex.period_ns();
    let t0 = clock.now_ns();
    let mut k: u64 = 0;
    loop {
        let deadline = t0 + k * period;
        clock.sleep_until(deadline);
        let wake = clock.now_ns();
        let start = monotonic_ns();
        ex.lateness.record(wake.saturating_sub(deadline));
        source.poll(&mut |c| {
            let _ = ex.offer_chunk(c, wake);
        });
        let info = ex.tick(wake);
        if info.observation_due {
            sink.observation(ex.observation());
            let t = *ex.telemetry(wake);
            sink.telemetry(&t);
        }
        let spent = monotonic_ns().saturating_sub(start);
        ex.compute.record(spent);
        log.forward(ex);
        k += 1;
        let now = clock.now_ns();
        if now > t0 + k * period {
            ex.overruns += 1;
            k = (now - t0) / period + 1;
        }
        if shutdown.load(Ordering::Relaxed) || until(ex, wake) == Stop::Stop {
            break;
        }
    }
}

/// Lockstep in simulated time: like [`run`], but when an observation asks for a chunk the
/// clock stands still until one arrives (or `wait` of wall time passes), so evaluation is
/// deterministic given the policy's answers and as fast as the compute allows.
#[allow(clippy::too_many_arguments)]
pub fn run_lockstep<P: Plant>(
    ex: &mut Executor<P>,
    clock: &mut crate::clock::SimClock,
    source: &mut dyn ChunkSource,
    sink: &mut dyn Sink,
    log: &mut EventLog,
    shutdown: &AtomicBool,
    wait: std::time::Duration,
    until: &mut dyn FnMut(&mut Executor<P>, u64) -> Stop,
) {
    let period = ex.period_ns();
    loop {
        let now = clock.now_ns();
        let start = monotonic_ns();
        source.poll(&mut |c| {
            let _ = ex.offer_chunk(c, now);
        });
        let info = ex.tick(now);
        ex.lateness.record(0);
        if info.observation_due {
            sink.observation(ex.observation());
            let t = *ex.telemetry(now);
            sink.telemetry(&t);
            if ex.observation().flags & OBS_FLAG_REQUEST_CHUNK != 0 {
                // Asking: wait (wall time) for the answer before simulated time moves on, so
                // the chunk is spliced at the time of the observation it was computed from.
                let until_wall = std::time::Instant::now() + wait;
                let mut got = false;
                while !got && std::time::Instant::now() < until_wall && !shutdown.load(Ordering::Relaxed) {
                    source.poll(&mut |c| {
                        got = true;
                        let _ = ex.offer_chunk(c, now);
                    });
                    if !got {
                        std::thread::sleep(std::time::Duration::from_micros(100));
                    }
                }
            }
        }
        ex.compute.record(monotonic_ns().saturating_sub(start));
        log.forward(ex);
        clock.sleep_until(now + period);
        if shutdown.load(Ordering::Relaxed) || until(ex, now) == Stop::Stop {
            break;
        }
    }
}
