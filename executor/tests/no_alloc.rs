//! A control tick allocates nothing: a counting global allocator (corridor-testkit) sees zero allocations inside
//! `offer_chunk`, `tick`, `observation` and `telemetry` over more than 100,000 ticks that include
//! chunk switches, rejected chunks, starvation and a full fallback cycle (Nominal → Stopping →
//! Holding → Nominal).
mod common;

use common::line_chunk;
use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::ActionChunk;
use corridor_executor::{Executor, ExecutorConfig, Fault, State};
use corridor_arm::KinematicArm;
use corridor_testkit::{count, is_counting, CountingAlloc};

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
    assert!(ex.fault_count(Fault::Stale) >= 1, "a stale fault ran the fallback");
    assert!(stopping_seen && ex.transitions()[State::Holding as usize] >= 2);
    assert_eq!(in_hot, 0, "allocations on the control path over {ticks} ticks");
    // the counter is live
    assert!(is_counting());
}
