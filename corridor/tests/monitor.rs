//! The run-time monitor: accepts a chunk's own planned path, flags a path that leaves the
//! corridor only after the configured number of checks, rejects chunks over the ceiling.
#![allow(clippy::unwrap_used, clippy::type_complexity)]
mod common;

use common::{cases, rng, trajectory};
use corridor::{CorridorMonitor, MonitorConfig, MonitorError, Verdict, V3};
use rand::Rng;

/// A smooth chunk and anchor increments predicted from it (its own Δp at the anchor steps).
fn chunk(r: &mut rand_chacha::ChaCha8Rng, t: usize) -> (Vec<V3>, Vec<V3>) {
    let dp = trajectory(r, t);
    let s = corridor::AnchorSelector::new().select(&dp, 3, corridor::SelectionMode::Rdp { epsilon: 0.001 }).unwrap();
    let anchors = s.indices().iter().map(|&i| dp[i as usize]).collect();
    (dp, anchors)
}

#[test]
fn accepts_its_own_planned_path() {
    let mut r = rng(20);
    for case in 0..cases(200) {
        let t = r.random_range(3..=64);
        let (dp, anchors) = chunk(&mut r, t);
        let mut m = CorridorMonitor::new(MonitorConfig { delta_ceiling: 1.0, ..MonitorConfig::default() }).unwrap();
        let start = [0.3, -0.2, 0.5];
        let a = m.load(&dp, &anchors, 0, start).unwrap();
        assert!(a.tolerance >= a.delta, "α ≥ 1 keeps the plan's own worst step inside");
        let mut p = start;
        for (i, d) in dp.iter().enumerate() {
            p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
            let c = m.observe(p).unwrap();
            assert_eq!(c.step, i);
            assert_eq!(c.verdict, Verdict::Inside, "case {case} step {i}: {c:?}");
            if let Some(d) = c.drift {
                assert!(d < 1e-9, "planned path has no drift: {d}");
            }
        }
        assert_eq!(m.observe(p), Err(MonitorError::PastEnd));
    }
}

#[test]
fn flags_a_blocked_path_only_after_the_configured_checks() {
    let mut r = rng(21);
    for case in 0..cases(100) {
        let n = r.random_range(1..=5u32);
        // drift tolerance out of the way: this test is about the increment check's count
        let cfg = MonitorConfig { sustain_checks: n, delta_ceiling: 1.0, delta_min: 0.004, drift_min: 1.0, ..MonitorConfig::default() };
        let mut m = CorridorMonitor::new(cfg).unwrap();
        // a straight, fast chunk: 1 cm per step along +x
        let dp = vec![[0.01, 0.0, 0.0]; 20];
        let anchors = vec![[0.01, 0.0, 0.0]; 3];
        m.load(&dp, &anchors, 0, [0.0; 3]).unwrap();
        let blocked_from = r.random_range(0..10);
        let mut p = [0.0; 3];
        let mut outside_run = 0;
        for i in 0..20 {
            // the arm stops at `blocked_from` (an obstacle): the realized increment is ~0,
            // 1 cm from the anchor polyline, beyond max(δ_min, α·δ_chunk) = 4 mm
            if i < blocked_from {
                p[0] += 0.01;
            }
            let c = m.observe(p).unwrap();
            if i < blocked_from {
                assert_eq!(c.verdict, Verdict::Inside, "case {case} step {i}");
            } else {
                outside_run += 1;
                if outside_run < n {
                    assert_eq!(c.verdict, Verdict::Outside { consecutive: outside_run }, "case {case} step {i}");
                } else {
                    assert_eq!(c.verdict, Verdict::Sustained, "case {case} step {i}");
                }
            }
        }
    }
}

#[test]
fn drift_at_anchor_steps_is_checked() {
    // every increment inside the increment corridor, but a slow accumulation of error that the
    // cumulative check (the run-time L_cons) catches at the anchor steps
    let cfg = MonitorConfig { delta_min: 0.005, drift_min: 0.002, drift_frac: 0.0, drift_every: 0, sustain_checks: 1, delta_ceiling: 1.0, ..MonitorConfig::default() };
    let mut m = CorridorMonitor::new(cfg).unwrap();
    let dp = vec![[0.01, 0.0, 0.0]; 30];
    let a = m.load(&dp, &[[0.01, 0.0, 0.0]; 3], 0, [0.0; 3]).unwrap();
    let steps = a.anchor_steps().to_vec();
    let mut p = [0.0; 3];
    let mut flagged_at = None;
    for i in 0..30 {
        p[0] += 0.01;
        p[1] += 0.001; // 1 mm sideways per step: inside the 5 mm increment tolerance
        let c = m.observe(p).unwrap();
        assert!(c.increment_distance < 0.005);
        if c.verdict == Verdict::Sustained && flagged_at.is_none() {
            flagged_at = Some(i);
            assert!(c.drift.is_some(), "only an anchor-step check can flag this");
        }
    }
    let at = flagged_at.expect("drift was flagged");
    assert!(steps.contains(&(at as u16)));
}

#[test]
fn violations_reset_on_inside_and_carry_across_chunk_loads() {
    let cfg = MonitorConfig { sustain_checks: 3, delta_ceiling: 1.0, delta_min: 0.004, drift_min: 1.0, ..MonitorConfig::default() };
    let mut m = CorridorMonitor::new(cfg).unwrap();
    let dp = vec![[0.01, 0.0, 0.0]; 10];
    let anchors = [[0.01, 0.0, 0.0]; 2];
    m.load(&dp, &anchors, 0, [0.0; 3]).unwrap();
    let c = m.observe([0.0; 3]).unwrap(); // blocked
    assert_eq!(c.verdict, Verdict::Outside { consecutive: 1 });
    // a fresh chunk does not wipe the count
    m.load(&dp, &anchors, 0, [0.0; 3]).unwrap();
    assert_eq!(m.observe([0.0; 3]).unwrap().verdict, Verdict::Outside { consecutive: 2 });
    // moving as planned resets it
    assert_eq!(m.observe([0.01, 0.0, 0.0]).unwrap().verdict, Verdict::Inside);
    assert_eq!(m.consecutive_outside(), 0);
}

#[test]
fn rejects_chunks_that_leave_their_own_anchors_and_bad_input() {
    let mut m = CorridorMonitor::new(MonitorConfig { delta_ceiling: 0.01, ..MonitorConfig::default() }).unwrap();
    let mut dp = vec![[0.01, 0.0, 0.0]; 10];
    let anchors = [[0.01, 0.0, 0.0]; 3];
    m.load(&dp, &anchors, 0, [0.0; 3]).unwrap();
    dp[5] = [0.01, 0.03, 0.0]; // 3 cm off the anchor polyline
    match m.load(&dp, &anchors, 0, [0.0; 3]) {
        Err(MonitorError::CeilingExceeded { delta, ceiling }) => assert!((delta - 0.03).abs() < 1e-12 && ceiling == 0.01),
        other => panic!("{other:?}"),
    }
    // the rejected chunk changed nothing: the previous one is still loaded at step 0
    assert_eq!(m.next_step(), 0);
    assert!(m.current().is_some());
    dp[5] = [f64::NAN, 0.0, 0.0];
    assert_eq!(m.assess(&dp, &anchors), Err(MonitorError::NonFinite));
    assert_eq!(m.assess(&dp[..2], &anchors), Err(MonitorError::BadShape));
    assert_eq!(m.assess(&[], &anchors), Err(MonitorError::BadShape));
    assert_eq!(m.load(&[[0.0; 3]; 4], &anchors, 4, [0.0; 3]), Err(MonitorError::PastEnd));
    let mut fresh = CorridorMonitor::new(MonitorConfig::default()).unwrap();
    assert_eq!(fresh.observe([0.0; 3]), Err(MonitorError::NoChunk));
    assert!(CorridorMonitor::new(MonitorConfig { sustain_checks: 0, ..MonitorConfig::default() }).is_err());
    assert!(CorridorMonitor::new(MonitorConfig { alpha: f64::NAN, ..MonitorConfig::default() }).is_err());
}

#[test]
fn a_late_start_skips_passed_anchor_steps() {
    let mut m = CorridorMonitor::new(MonitorConfig { delta_ceiling: 1.0, ..MonitorConfig::default() }).unwrap();
    let dp: Vec<V3> = (0..20).map(|i| if i < 10 { [0.01, 0.0, 0.0] } else { [0.0, 0.01, 0.0] }).collect();
    let a = m.load(&dp, &[[0.01, 0.0, 0.0], [0.0, 0.01, 0.0]], 12, [1.0, 1.0, 1.0]).unwrap();
    assert!(a.anchor_steps().iter().any(|&s| s < 12));
    let mut p = [1.0, 1.0, 1.0];
    for i in 12..20 {
        p[1] += 0.01;
        let c = m.observe(p).unwrap();
        assert_eq!((c.step, c.verdict), (i, Verdict::Inside));
        if let Some(d) = c.drift {
            assert!(d < 1e-9, "drift is measured from the start step");
        }
    }
}

#[test]
fn a_blocked_arm_is_caught_by_drift_even_when_increments_look_inside() {
    // A decelerating chunk: its anchor polyline passes near zero increment, so a stopped arm's
    // Δp = 0 is inside the increment corridor; the cumulative check at the next anchor step
    // catches it.
    let dp: Vec<V3> = (0..50).map(|i| if i < 30 { [0.008 * (1.0 - i as f64 / 60.0), 0.001, 0.0] } else { [0.0005, 0.0, -0.004] }).collect();
    let s = corridor::AnchorSelector::new().select(&dp, 3, corridor::SelectionMode::Rdp { epsilon: 0.001 }).unwrap();
    let anchors: Vec<V3> = s.indices().iter().map(|&i| dp[i as usize]).collect();
    let mut m = CorridorMonitor::new(MonitorConfig::default()).unwrap();
    m.load(&dp, &anchors, 0, [0.0; 3]).unwrap();
    let mut p = [0.0; 3];
    let mut sustained = None;
    for (i, d) in dp.iter().enumerate() {
        if i < 20 {
            p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
        }
        let c = m.observe(p).unwrap();
        if c.verdict == Verdict::Sustained {
            sustained = Some((i, c));
            break;
        }
    }
    let (i, c) = sustained.expect("the blocked arm is flagged");
    assert!(c.drift.is_some(), "flagged by the drift check: {c:?}");
    // at the first drift check after the block: periodic (every `drift_every` steps) or the
    // next anchor step, whichever comes first
    assert!(i > 20 && i <= s.indices()[1] as usize, "caught at step {i}");
}
