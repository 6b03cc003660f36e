//! Trajectory prefetch changes nothing but where the work is done: the same scripted chunks
//! (turning lines, requests answered 30 ms later, a brake and restart in the middle) through
//! an executor that calculates every waypoint's trajectory at the switch and through one that
//! has them calculated ahead on its helper thread give bitwise the same commanded joint
//! states on every tick; the second really used its prefetched trajectories (non-vacuity),
//! and a run whose prefetches all arrive late (never waited for) is the same again.
mod common;

use common::line_chunk;
use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor::ActionChunk;
use corridor_arm::KinematicArm;
use corridor_executor::motion::JointState;
use corridor_executor::{Executor, ExecutorConfig};

#[derive(Clone, Copy, PartialEq, Eq)]
enum Wait {
    /// Let each prefetch finish before the next tick (the helper thread is never late).
    ForPrefetch,
    /// Never wait: the helper races the ticks, most answers are late.
    Never,
}

fn run(prefetch_ticks: u32, wait: Wait, ticks: u64) -> (Vec<JointState>, (u64, u64), u64) {
    let cfg = ExecutorConfig { prefetch_ticks, ..ExecutorConfig::default() };
    let mut now = 1_000_000_000u64;
    let mut ex = Executor::new(cfg, KinematicArm::new(0.001), now).expect("executor");
    let period = ex.period_ns();
    let dirs = [[0.04, 0.0, 0.0], [0.0, 0.04, 0.0], [-0.03, 0.02, 0.0], [0.0, -0.04, 0.01]];
    let (mut pending, mut seq): (Option<(u64, ActionChunk)>, u64) = (None, 1);
    let mut out = Vec::with_capacity(ticks as usize);
    for k in 0..ticks {
        if let Some((t, c)) = pending {
            if t <= now {
                let _ = ex.offer_chunk(&c, now);
                pending = None;
            }
        }
        let info = ex.tick(now);
        if wait == Wait::ForPrefetch {
            while ex.prefetch_pending() {
                std::thread::yield_now();
            }
        }
        out.push(*ex.command());
        let obs = *ex.observation();
        // 6 s in: the operator moves the arm (a restart), the plan is dropped mid-waypoint.
        if k == 6_000 {
            ex.restart(now);
        }
        if info.observation_due && pending.is_none() && obs.flags & OBS_FLAG_REQUEST_CHUNK != 0 {
            let c = line_chunk(&obs, seq, dirs[(seq as usize / 3) % dirs.len()]);
            seq += 1;
            pending = Some((now + 30_000_000, c));
        }
        ex.drain_events(|_| {});
        now += period;
    }
    (out, ex.prefetch_counts(), ex.chunks_accepted())
}

#[test]
fn prefetched_trajectories_give_the_same_commands() {
    let ticks = 12_000;
    let (plain, counts0, chunks) = run(0, Wait::Never, ticks);
    assert_eq!(counts0, (0, 0), "prefetch off: no prefetch");
    assert!(chunks >= 8, "chunks accepted: {chunks}");
    let (pre, (hits, misses), chunks_pre) = run(5, Wait::ForPrefetch, ticks);
    assert_eq!(chunks_pre, chunks);
    for (k, (a, b)) in plain.iter().zip(&pre).enumerate() {
        assert!(a == b, "tick {k}: commands differ\n  at the switch: {a:?}\n  prefetched:    {b:?}");
    }
    // Most waypoint switches (every 50 ms over 12 s) took the prefetched trajectory; a few
    // follow a chunk splice or the restart, which no prediction sees coming.
    assert!(hits > 100, "prefetched trajectories used: {hits} (misses {misses})");
    assert!(misses * 10 < hits, "mispredictions: {misses} of {}", hits + misses);
    let (late, _, _) = run(5, Wait::Never, ticks);
    assert!(late == plain, "late prefetches changed the commands");
}
