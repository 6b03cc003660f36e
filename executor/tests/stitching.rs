//! Chunk switches: no jump in the commanded position; velocity, acceleration and jerk within
//! the arm's limits across switches — from a cold start, with late, early, duplicate and
//! out-of-order chunks — and the arm goes where the chunks say.
mod common;

use common::*;
use corridor_executor::{ExecutorConfig, Fault, State};
use corridor_arm::Robot;
use corridor::FaultClass;

#[test]
fn cold_start_and_continuous_chunks_stay_within_limits() {
    let mut s = mock_sim(ExecutorConfig::default());
    let q0 = s.ex.command().q;
    let p0 = s.ee();
    s.run(6000); // 6 s: several chunk switches at 0.05 m/s along +x
    let first = s.rec[0].q;
    for j in 0..7 {
        assert!((first[j] - q0[j]).abs() < 1e-6, "cold start: no jump");
    }
    assert!(s.ex.chunks_accepted() >= 4, "chunks were switched: {}", s.ex.chunks_accepted());
    assert!(s.rejected.is_empty(), "{:?}", s.rejected);
    let worst = check_limits(&s.rec, s.ex.robot().limits(), 1e-3);
    eprintln!("worst ratio to limits (pos, vel, acc, jerk): {worst:?}");
    assert!(worst[1] > 0.0, "the arm moved");
    let p = s.ee();
    // about 6 s · 0.05 m/s minus the start-up latency
    assert!(p[0] - p0[0] > 0.2 && p[0] - p0[0] < 0.32, "moved {:.3} m along x", p[0] - p0[0]);
    assert!((p[1] - p0[1]).abs() < 0.01 && (p[2] - p0[2]).abs() < 0.01);
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::CorridorViolation)), 0);
    assert_eq!(s.ex.state(), State::Nominal);
}

/// Jumps: the largest change of the commanded position between two ticks.
fn max_step(rec: &[Rec]) -> f64 {
    rec.windows(2).map(|w| (0..7).map(|j| (w[1].q[j] - w[0].q[j]).abs()).fold(0.0, f64::max)).fold(0.0, f64::max)
}

#[test]
fn late_early_duplicate_and_out_of_order_chunks() {
    for latency_ms in [0u64, 20, 120, 400] {
        let mut s = mock_sim(ExecutorConfig::default());
        s.latency_ns = latency_ms * 1_000_000;
        s.run(3000);
        // re-deliver an old chunk (duplicate) and an older one (out of order)
        let obs = *s.ex.observation();
        let cur = s.ex.current_chunk().expect("executing a chunk");
        let dup = line_chunk(&obs, cur, [0.05, 0.0, 0.0]);
        assert_eq!(s.ex.offer_chunk(&dup, s.now), Err(Fault::Class(FaultClass::SeqDuplicate)), "latency {latency_ms}");
        let old = line_chunk(&obs, cur - 1, [0.05, 0.0, 0.0]);
        assert_eq!(s.ex.offer_chunk(&old, s.now), Err(Fault::Class(FaultClass::SeqRegression)));
        s.run(3000);
        let named: Vec<_> = s.ex.faults().iter().enumerate().filter(|(_, n)| **n > 0).map(|(i, n)| (Fault::name_of(i), *n)).collect();
        assert!(s.rejected.is_empty(), "latency {latency_ms}: {:?} {named:?}", s.rejected);
        assert!(s.ex.chunks_accepted() >= 3, "latency {latency_ms}");
        check_limits(&s.rec, s.ex.robot().limits(), 1e-3);
        // no jump: one tick never moves a joint more than its velocity limit allows
        assert!(max_step(&s.rec) <= 2.61 * 1e-3, "latency {latency_ms}");
        assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::CorridorViolation)), 0, "latency {latency_ms}");
    }
}

#[test]
fn a_late_chunk_drops_the_passed_steps_but_not_more_than_the_overlap() {
    let mut s = mock_sim(ExecutorConfig::default());
    s.policy_vel = None;
    // cold start: a chunk computed 120 ms ago still starts at its first step
    s.run(200);
    let obs0 = *s.ex.observation();
    s.run(120);
    let c = line_chunk(&obs0, 1, [0.05, 0.0, 0.0]);
    s.ex.offer_chunk(&c, s.now).unwrap();
    let mut skipped = None;
    s.ex.drain_events(|e| {
        if let corridor_executor::Event::Accepted { skipped: k, .. } = e {
            skipped = Some(k)
        }
    });
    assert_eq!(skipped, Some(0), "from standstill: start at the first step");
    // while moving: a chunk from an observation 160–210 ms old (the latest observation is up to
    // one observation period old when read) drops the 3–4 steps that passed
    s.run(1000);
    let obs1 = *s.ex.observation();
    s.run(160);
    let passed = ((s.now - obs1.time_ns) / STEP_NS) as u16;
    assert!((3..=4).contains(&passed), "{passed}");
    let c = line_chunk(&obs1, 2, [0.05, 0.0, 0.0]);
    s.ex.offer_chunk(&c, s.now).unwrap();
    let mut skipped = None;
    s.ex.drain_events(|e| {
        if let corridor_executor::Event::Accepted { skipped: k, .. } = e {
            skipped = Some(k)
        }
    });
    assert_eq!(skipped, Some(passed));
    s.run(500);
    check_limits(&s.rec, s.ex.robot().limits(), 1e-3);
    // a chunk whose observation is older than max_obs_age is refused
    let obs2 = *s.ex.observation();
    s.run(600);
    let c = line_chunk(&obs2, 3, [0.05, 0.0, 0.0]);
    assert_eq!(s.ex.offer_chunk(&c, s.now), Err(Fault::Class(FaultClass::ObsTooOld)));
}
