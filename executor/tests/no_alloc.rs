//! A control tick allocates nothing: a counting global allocator (corridor-testkit) sees zero allocations inside
//! `offer_chunk`, `tick`, `observation` and `telemetry` over more than 100,000 ticks that include
//! chunk switches (with trajectories prefetched on the helper thread and calculated at the
//! switch), rejected chunks, starvation and a full fallback cycle (Nominal → Stopping →
//! Holding → Nominal). The wake-up notification that goes with each observation published
//! (`corridor_ipc::wake`) adds no allocation to the publish, with and without a listener.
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

/// The executor's sink sends each observation with corridor-ipc's observation publisher, which
/// notifies `{prefix}/wake` after the send (what wakes a blocked policy). The notification
/// allocates nothing: an observation publish allocates exactly what a telemetry publish (no
/// notifier) does, with no listener (what the wake-up costs when no policy blocks on it), with a
/// listener that takes every wake-up, and with one that takes none (the notifier sends nothing
/// more once a wake-up is pending, so the publisher never waits on a full socket: 5,000 sends
/// return and the listener then finds one wake-up, not 5,000). Only the first send after a port
/// joins (subscriber, listener) connects it, outside the counts, as in any iceoryx2 publisher.
///
/// The baseline is not zero: iceoryx2 0.10 allocates the shared state of every sample it loans
/// (a 48-byte reference-counted cell, `ChunkMutSharedState`), so each publish allocates once.
/// That is the publish's own, measured here so that the day it goes the test still holds.
#[test]
fn an_observations_wake_up_adds_no_allocation_to_its_publish() {
    use std::time::Duration;

    use corridor::{Observation, Telemetry};
    use corridor_ipc::{Message, Publisher, Services, Subscriber};

    const N: u64 = 5_000;
    let prefix = format!("no-alloc-wake-{}-{}", std::process::id(), corridor_ipc::time::monotonic_ns());
    let services = Services::builder().prefix(prefix).node_name("no-alloc-wake").open().expect("services");
    let observations = (services.observation_publisher().expect("observation publisher"), services.observation_subscriber().expect("observation subscriber"));
    let telemetry = (services.telemetry_publisher().expect("telemetry publisher"), services.telemetry_subscriber().expect("telemetry subscriber"));
    /// Send one message; the allocation events of the send.
    fn send<T: Message>((publisher, subscriber): &(Publisher<T>, Subscriber<T>), msg: &T) -> u64 {
        let (r, n) = count(|| publisher.send_copy(msg));
        assert_eq!(r.expect("send"), 1, "the subscriber got the message");
        while subscriber.try_receive().expect("receive").is_some() {}
        n.events()
    }
    let (obs, tel) = (Observation::zeroed(), Telemetry::zeroed());
    // The first sends connect the subscribers.
    send(&observations, &obs);
    send(&telemetry, &tel);

    let baseline: u64 = (0..N).map(|_| send(&telemetry, &tel)).sum();
    let alone: u64 = (0..N).map(|_| send(&observations, &obs)).sum();

    // A listener that takes every wake-up.
    let wake = services.wake_listener().expect("wake listener");
    send(&observations, &obs); // connects the listener
    assert!(wake.wait(Duration::from_secs(5)).expect("wait"), "the connecting send woke the listener");
    let mut woken = 0u64;
    let mut with_listener = 0u64;
    for _ in 0..N {
        with_listener += send(&observations, &obs);
        woken += u64::from(wake.wait(Duration::from_secs(5)).expect("wait"));
    }

    // A listener that takes none.
    let ignored: u64 = (0..N).map(|_| send(&observations, &obs)).sum();
    assert!(wake.wait(Duration::ZERO).expect("wait"), "woken by the ignored sends");
    assert!(!wake.wait(Duration::ZERO).expect("wait"), "all of them one wake-up, taken");

    assert!(is_counting());
    assert_eq!(woken, N, "every observation woke the listener");
    assert_eq!(observations.0.wake_errors(), 0, "no notification failed");
    assert_eq!(
        (alone, with_listener, ignored),
        (baseline, baseline, baseline),
        "allocations in {N} observation publishes (no listener, a listener taking each wake-up, one taking none) against {N} telemetry publishes"
    );
}
