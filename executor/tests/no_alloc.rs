//! A control tick allocates nothing: a counting global allocator (corridor-testkit) sees zero allocations inside
//! `offer_chunk`, `tick`, `observation` and `telemetry` over more than 100,000 ticks that include
//! chunk switches (with trajectories prefetched on the helper thread and calculated at the
//! switch), rejected chunks, starvation and a full fallback cycle (Nominal → Stopping →
//! Holding → Nominal).
mod common;

use common::line_chunk;
use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::ActionChunk;
use corridor_executor::{Executor, ExecutorConfig, Fault, State};
use corridor_arm::KinematicArm;
use corridor_testkit::{count, is_counting, CountingAlloc};
use corridor::FaultClass;

#[global_allocator]
static A: CountingAlloc = CountingAlloc::new();

#[test]
fn ticks_allocate_nothing() {
    let cfg = ExecutorConfig { stale_after_ms: 1500.0, ..ExecutorConfig::default() };
    let mut now = 1_000_000_000u64;
    let mut ex = Executor::new(cfg, KinematicArm::new(0.001), now).unwrap();
    let period = ex.period_ns();
    let mut pending: Option<(u64, ActionChunk)> = None;
    let mut seq = 1u64;
    let mut in_hot = 0u64;
    let mut rejected = 0u64;
    let mut stopping_seen = false;
    let dirs = [[0.04, 0.0, 0.0], [0.0, 0.04, 0.0], [-0.04, 0.0, 0.0], [0.0, -0.04, 0.0]];
    let ticks = 110_000u64;
    for k in 0..ticks {
        let sec = k / 1000;
        // 0–40 s: normal; 40–45 s: silent (starvation → holding); 45–60 s: normal;
        // 60–75 s: one chunk then silence past stale_after (a stale fault: full fallback cycle)
        // 75–110 s: normal, with a bad chunk now and then
        let silent = (40..45).contains(&sec) || ((61..75).contains(&sec));
        if let Some((t, c)) = pending {
            if t <= now {
                let (r, n) = count(|| ex.offer_chunk(&c, now));
                in_hot += n.events();
                if r.is_err() {
                    rejected += 1;
                }
                pending = None;
            }
        }
        let ((info, obs), n) = count(|| {
            let info = ex.tick(now);
            let obs = *ex.observation();
            let _ = ex.telemetry(now);
            (info, obs)
        });
        in_hot += n.events();
        ex.drain_events(|_| {});
        // Let the trajectory prefetch thread answer (outside the count: its own thread), so
        // the ticks take the prefetched path, not only the calculate-at-the-switch one.
        while ex.prefetch_pending() {
            std::thread::yield_now();
        }
        stopping_seen |= info.state == State::Stopping;
        if info.observation_due && pending.is_none() && obs.flags & OBS_FLAG_REQUEST_CHUNK != 0 && !silent {
            let mut c = line_chunk(&obs, seq, dirs[((sec / 5) % 4) as usize]);
            seq += 1;
            if sec >= 75 && seq % 7 == 0 {
                c.actions[3][1] = f32::NAN; // rejected; the next request retries
            }
            pending = Some((now + 25_000_000, c));
        }
        // during 60–61 s the policy also answers without being asked: a late duplicate
        if sec == 60 && k % 1000 == 500 {
            let c = line_chunk(&obs, seq.saturating_sub(1), [0.0; 3]);
            let (r, n) = count(|| ex.offer_chunk(&c, now));
            if r.is_err() {
                rejected += 1;
            }
            in_hot += n.events();
        }
        now += period;
    }
    assert!(ex.chunks_accepted() > 30, "chunk switches: {}", ex.chunks_accepted());
    assert!(rejected >= 3, "rejected chunks: {rejected}");
    assert!(ex.fault_count(Fault::Class(FaultClass::StaleChunk)) >= 1, "a stale fault ran the fallback");
    assert!(stopping_seen && ex.transitions()[State::Holding as usize] >= 2);
    assert!(ex.prefetch_counts().0 > 500, "prefetched trajectories used: {:?}", ex.prefetch_counts());
    assert_eq!(in_hot, 0, "allocations on the control path over {ticks} ticks");
    // the counter is live
    assert!(is_counting());
}

/// The whole loop allocates nothing either, not only `tick`: `runner::run` polling its source,
/// offering every chunk, ticking, filling the observation through the supervisor, publishing
/// observation and telemetry (with the loop's HDR statistics) and forwarding events to the
/// logger's queue, over 20,000 ticks with chunk switches (the logger thread formats on its
/// own thread, which this thread-local count excludes by design).
#[test]
fn the_whole_runner_loop_allocates_nothing() {
    use std::sync::atomic::AtomicBool;

    use corridor::{Observation, Telemetry};
    use corridor_executor::clock::SimClock;
    use corridor_executor::runner::{self, ChunkSource, Io, LoopStats, Sink, Stop, Supervisor};

    /// A policy in the loop's own thread: answers requests after 30 ms, from fixed storage.
    struct Loopback {
        pending: Option<(u64, ActionChunk)>,
        seq: u64,
        now: u64,
    }
    struct Src<'a>(&'a std::cell::RefCell<Loopback>);
    impl ChunkSource for Src<'_> {
        fn poll(&mut self, f: &mut dyn FnMut(&ActionChunk)) {
            let mut p = self.0.borrow_mut();
            p.now += 1_000_000;
            if let Some((t, c)) = p.pending {
                if t <= p.now {
                    p.pending = None;
                    drop(p);
                    f(&c);
                }
            }
        }
    }
    impl Sink for Src<'_> {
        fn observation(&mut self, o: &Observation) {
            let mut p = self.0.borrow_mut();
            if o.flags & OBS_FLAG_REQUEST_CHUNK != 0 && p.pending.is_none() {
                let v = if (p.seq / 3) % 2 == 0 { [0.04, 0.0, 0.0] } else { [0.0, 0.04, 0.0] };
                let c = line_chunk(o, p.seq, v);
                p.seq += 1;
                p.pending = Some((o.time_ns + 30_000_000, c));
            }
        }
        fn telemetry(&mut self, _t: &Telemetry) {}
    }
    struct Sup {
        ticks: u64,
        counted_from: u64,
        counting: Option<corridor_testkit::AllocScope>,
        allocs: u64,
    }
    impl Supervisor<KinematicArm> for Sup {
        fn observe(&mut self, _r: &KinematicArm, o: &mut Observation) {
            o.task_id = 0;
            o.goal = [0.5, 0.0, 0.3];
        }
        fn after_tick(&mut self, _ex: &mut Executor<KinematicArm>, _now: u64) -> Stop {
            self.ticks += 1;
            if self.ticks == self.counted_from {
                // Warm-up done (first chunks, logger queue, histograms touched): count from here.
                self.counting = Some(corridor_testkit::AllocScope::start());
            }
            if self.ticks >= 22_000 {
                if let Some(s) = self.counting.take() {
                    self.allocs = s.thread().events();
                }
                return Stop::Stop;
            }
            Stop::Continue
        }
    }

    assert!(is_counting());
    let t0 = 1_000_000_000;
    let policy = std::cell::RefCell::new(Loopback { pending: None, seq: 1, now: t0 - 1_000_000 });
    let mut ex = Executor::new(ExecutorConfig::default(), KinematicArm::new(0.001), t0).expect("executor");
    let (mut log, _h) = runner::spawn_logger(Box::leak(Box::new(AtomicBool::new(false)))).expect("logger");
    let (mut source, mut sink) = (Src(&policy), Src(&policy));
    let mut sup = Sup { ticks: 0, counted_from: 2_000, counting: None, allocs: u64::MAX };
    let shutdown = AtomicBool::new(false);
    let mut stats = LoopStats::default();
    {
        let mut io = Io { source: &mut source, sink: &mut sink, log: &mut log, supervisor: &mut sup, shutdown: &shutdown };
        runner::run(&mut ex, &mut SimClock::new(t0), &mut io, &mut stats);
    }
    assert!(ex.chunks_accepted() >= 10, "chunk switches happened: {}", ex.chunks_accepted());
    assert_eq!(sup.allocs, 0, "allocations in 20,000 loop iterations");
}
