//! A flood of invalid chunks cannot starve the legitimate policy: every tick the runner drains
//! the whole (bounded) queue and offers each chunk, so the policy's chunk among 50 invalid ones
//! per tick (50,000 chunks/s) is still taken and the arm stays Nominal. The queue is modelled
//! as iceoryx2's: bounded, dropping the oldest when full.
mod common;

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::sync::atomic::AtomicBool;

use common::line_chunk;
use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::{ActionChunk, Observation, Telemetry};
use corridor_arm::KinematicArm;
use corridor_executor::clock::SimClock;
use corridor_executor::runner::{self, ChunkSource, Io, LoopStats, Sink, Stop, Until};
use corridor_executor::{Executor, ExecutorConfig, State};
use corridor::FaultClass;
use rand::{Rng, SeedableRng};

/// Invalid chunks per tick: 50 (50,000 chunks/s) or, for the overflow test, 538 (the rate a
/// sole publisher reached across processes).
const FLOOD_PER_TICK: usize = 50;
const OVERFLOW_PER_TICK: usize = 538;

struct World {
    now: u64,
    /// Queue depth; and whether the source drains it every tick (else one chunk per tick).
    depth: usize,
    drain_all: bool,
    per_tick: usize,
    /// Chunks were dropped since the last poll (the queue overflowed).
    overflowed: bool,
    queue: VecDeque<ActionChunk>,
    /// The policy's answer in flight: (delivery time, chunk).
    pending: Option<(u64, ActionChunk)>,
    seq: u64,
    flooded: u64,
    dropped: u64,
    rng: rand_chacha::ChaCha8Rng,
    /// The four kinds of invalid chunk, answering the latest observation.
    bad: Option<[ActionChunk; 4]>,
}

impl World {
    fn push(&mut self, c: ActionChunk) {
        if self.queue.len() == self.depth {
            self.queue.pop_front();
            self.dropped += 1;
            self.overflowed = true;
        }
        self.queue.push_back(c);
    }
}

struct Shared(Rc<RefCell<World>>);

impl ChunkSource for Shared {
    fn poll(&mut self, f: &mut dyn FnMut(&ActionChunk)) {
        let mut w = self.0.borrow_mut();
        w.now += 1_000_000; // one tick of the SimClock-driven loop
        // The flood arrives spread over the tick, the policy's chunk somewhere among it.
        w.overflowed = false;
        let per_tick = w.per_tick;
        let legit_at = w.rng.random_range(0..per_tick);
        for i in 0..per_tick {
            if i == legit_at {
                if let Some((t, c)) = w.pending {
                    if t <= w.now {
                        w.pending = None;
                        w.push(c);
                    }
                }
            }
            if let Some(bad) = w.bad {
                let kind = w.rng.random_range(0..4);
                w.flooded += 1;
                w.push(bad[kind]);
            }
        }
        while let Some(c) = w.queue.pop_front() {
            f(&c);
            if !w.drain_all {
                break;
            }
        }
    }
    fn overflowed(&self) -> bool {
        self.0.borrow().overflowed
    }
}

impl Sink for Shared {
    fn observation(&mut self, o: &Observation) {
        let mut w = self.0.borrow_mut();
        let mut bad = [line_chunk(o, 1, [0.0; 3]); 4];
        bad[0].actions[3][1] = f32::NAN;
        bad[1].t = 0;
        bad[2].obs_seq += 1_000_000;
        bad[3].actions[7][0] = 0.5;
        w.bad = Some(bad);
        if o.flags & OBS_FLAG_REQUEST_CHUNK != 0 && w.pending.is_none() {
            let c = line_chunk(o, w.seq, if (w.seq / 4) % 2 == 0 { [0.04, 0.0, 0.0] } else { [-0.04, 0.0, 0.0] });
            w.seq += 1;
            w.pending = Some((o.time_ns + 30_000_000, c));
        }
    }
    fn telemetry(&mut self, _t: &Telemetry) {}
}

struct Outcome {
    flooded: u64,
    dropped: u64,
    rejected: u64,
    accepted: u64,
    nominal_fraction: f64,
    final_state: State,
    flood_counted: u64,
    /// Chunks accepted after the first flood was declared.
    accepted_in_flood: u64,
    /// The arm's largest joint speed once the flood was declared and the brake had 0.5 s.
    speed_after: f64,
}

fn flood(depth: usize, drain_all: bool) -> Outcome {
    flood_at(depth, drain_all, FLOOD_PER_TICK)
}

fn flood_at(depth: usize, drain_all: bool, per_tick: usize) -> Outcome {
    let t0 = 1_000_000_000;
    let world = Rc::new(RefCell::new(World {
        now: t0 - 1_000_000, // the source adds one period per poll, before the executor's tick
        depth,
        drain_all,
        per_tick,
        overflowed: false,
        queue: VecDeque::with_capacity(depth + 1),
        pending: None,
        seq: 1,
        flooded: 0,
        dropped: 0,
        rng: rand_chacha::ChaCha8Rng::seed_from_u64(5),
        bad: None,
    }));
    let mut ex = Executor::new(ExecutorConfig::default(), KinematicArm::new(0.001), t0).expect("executor");
    let (mut log, _h) = runner::spawn_logger(Box::leak(Box::new(AtomicBool::new(false)))).expect("logger");
    let mut source = Shared(Rc::clone(&world));
    let mut sink = Shared(Rc::clone(&world));
    let (mut nominal_ticks, mut after_start) = (0u64, 0u64);
    let (mut declared_at, mut accepted_at_flood, mut speed_after) = (None::<u64>, 0u64, 0.0f64);
    let end = t0 + 4_000_000_000;
    let mut until = Until(|ex: &mut Executor<KinematicArm>, now: u64| {
        if ex.chunks_accepted() > 0 {
            after_start += 1;
            nominal_ticks += u64::from(ex.state() == State::Nominal);
        }
        if declared_at.is_none() && ex.flooded() {
            declared_at = Some(now);
            accepted_at_flood = ex.chunks_accepted();
        }
        if declared_at.is_some_and(|t| now >= t + 500_000_000) {
            speed_after = ex.command().qd.iter().fold(speed_after, |m, v| m.max(v.abs()));
        }
        if now >= end {
            Stop::Stop
        } else {
            Stop::Continue
        }
    });
    let shutdown = AtomicBool::new(false);
    let mut io = Io { source: &mut source, sink: &mut sink, log: &mut log, supervisor: &mut until, shutdown: &shutdown };
    runner::run(&mut ex, &mut SimClock::new(t0), &mut io, &mut LoopStats::default());
    drop(io);
    let w = world.borrow();
    Outcome {
        flooded: w.flooded,
        dropped: w.dropped,
        rejected: ex.faults().iter().sum(),
        accepted: ex.chunks_accepted(),
        nominal_fraction: nominal_ticks as f64 / after_start.max(1) as f64,
        final_state: ex.state(),
        flood_counted: ex.fault_count(corridor_executor::Fault::Class(FaultClass::ChunkFlood)),
        accepted_in_flood: declared_at.map_or(0, |_| ex.chunks_accepted() - accepted_at_flood),
        speed_after,
    }
}

#[test]
fn a_flood_of_invalid_chunks_does_not_starve_the_policy() {
    let o = flood(128, true);
    assert!(o.flooded >= 199_000, "a flood of ≥ 50 k chunks/s: {} in 4 s", o.flooded);
    assert_eq!(o.dropped, 0, "the bounded queue never overflowed");
    assert_eq!(o.rejected, o.flooded, "every invalid chunk rejected and counted, nothing else");
    // 50-step chunks refreshed at half their length: one every 1.25 s.
    assert!(o.accepted >= 3, "the policy's chunks were taken: {}", o.accepted);
    assert!(o.nominal_fraction >= 0.99, "Nominal {:.3} of the time", o.nominal_fraction);
    assert_eq!(o.final_state, State::Nominal);
    assert_eq!(o.flood_counted, 0, "a queue that keeps up is no flood");
    // Non-vacuity: one chunk per tick from the old 4-deep queue (what the executor did) loses
    // the policy's chunks in the same flood.
    let old = flood(4, false);
    assert!(old.accepted < o.accepted && old.nominal_fraction < 0.9, "the old way starves: {} accepted, Nominal {:.3}", old.accepted, old.nominal_fraction);
}

/// A flood the queue cannot hold (538 invalid chunks per tick into iceoryx2's 4-deep queue):
/// valid chunks are lost among the invalid ones, so the executor does not run on whatever gets
/// through. After `flood_ticks` (20) full polls within 128 ticks it declares a flood (`chunk_flood`),
/// brakes the arm to rest and refuses every chunk while the flood lasts.
#[test]
fn a_flood_that_overflows_the_queue_brings_the_arm_to_rest_under_its_own_counter() {
    let o = flood_at(4, true, OVERFLOW_PER_TICK);
    assert!(o.flooded >= 4 * OVERFLOW_PER_TICK as u64 * 990, "the flood ran: {}", o.flooded);
    assert!(o.dropped > 0, "the queue overflowed");
    assert!(o.flood_counted > 0, "the flood is declared and counted");
    assert_eq!(o.accepted_in_flood, 0, "no chunk is taken while the flood lasts");
    assert!(matches!(o.final_state, State::Holding | State::Latched), "the arm is at rest: {:?}", o.final_state);
    assert!(o.speed_after < 1e-3, "and stays there: joint speed {} rad/s", o.speed_after);
}

/// In lockstep the loop waits (wall time) for the policy's answer to a request; that wait is
/// not the executor's compute and is not recorded as such (a policy that never answers made
/// the compute maximum the full wait).
#[test]
fn lockstep_compute_excludes_the_wait_for_the_policy() {
    let t0 = 1_000_000_000;
    let mut ex = Executor::new(ExecutorConfig::default(), KinematicArm::new(0.001), t0).expect("executor");
    let (mut log, _h) = runner::spawn_logger(Box::leak(Box::new(AtomicBool::new(false)))).expect("logger");
    let (mut source, mut sink) = (runner::NoChunks, runner::NullSink);
    let mut asked = 0;
    let mut until = Until(|ex: &mut Executor<KinematicArm>, _now: u64| {
        asked += u64::from(ex.observation().flags & OBS_FLAG_REQUEST_CHUNK != 0 && ex.ticks() % 50 == 1);
        if ex.ticks() >= 160 {
            Stop::Stop
        } else {
            Stop::Continue
        }
    });
    let shutdown = AtomicBool::new(false);
    let mut io = Io { source: &mut source, sink: &mut sink, log: &mut log, supervisor: &mut until, shutdown: &shutdown };
    let mut stats = LoopStats::default();
    let wait = std::time::Duration::from_millis(200);
    let started = std::time::Instant::now();
    runner::run_lockstep(&mut ex, &mut SimClock::new(t0), &mut io, &mut stats, wait);
    drop(io);
    let waited = started.elapsed();
    assert!(asked >= 3 && waited >= 3 * wait, "the loop did wait for answers: {asked} requests, {waited:?}");
    // Against the wait measured in the same run: the compute of one tick is a tiny part of it.
    assert!((stats.compute.max() as u128) < wait.as_nanos() / 2, "compute max {} ns includes a wait of {wait:?}", stats.compute.max());
}
