//! Every validation class is rejected and counted, and a rejected chunk changes nothing.
mod common;

use common::*;
use corridor::msg::layout;
use corridor_executor::{ExecutorConfig, Fault, State};
use corridor::FaultClass;

#[test]
fn each_class_is_rejected_counted_and_changes_nothing() {
    let mut s = mock_sim(ExecutorConfig::default());
    s.policy_vel = None;
    s.run(100);
    let obs = *s.ex.observation();
    let good = line_chunk(&obs, 5, [0.05, 0.0, 0.0]);
    type Mutate = fn(&mut corridor::ActionChunk);
    let cases: [(Mutate, Fault); 20] = [
        (|c| c.t = 0, Fault::Invalid(0)),
        (|c| c.d = 3, Fault::Invalid(1)),
        (|c| c.k = 9, Fault::Invalid(2)),
        (|c| c.step_period_ns = 10, Fault::Invalid(3)),
        (|c| c.actions[4][2] = f32::NAN, Fault::Invalid(4)),
        (|c| c.anchors[1][0] = f32::INFINITY, Fault::Invalid(5)),
        (|c| c.actions[4][0] = 0.5, Fault::Invalid(6)),
        (|c| c.actions[4][3] = 2.0, Fault::Invalid(7)),
        (|c| c.actions[4][layout::GRIPPER] = 3.0, Fault::Invalid(8)),
        (|c| c.actions[4][8] = 0.5, Fault::Invalid(9)),
        (|c| c.anchors[0] = [0.0, 0.4, 0.0], Fault::Invalid(10)),
        (|c| c.flags = 1, Fault::Invalid(11)),
        (|c| c.obs_seq += 1000, Fault::Class(FaultClass::ObsFromFuture)),
        (|c| c.obs_time_ns += 1, Fault::Class(FaultClass::ObsUnknown)),
        // the right seq and time, computed from other content
        (|c| c.obs_digest ^= 1, Fault::Class(FaultClass::ObsDigest)),
        // a chunk that leaves its own anchors: the planned Δp swings 3 cm sideways
        (|c| c.actions[20][8] = 0.03, Fault::Class(FaultClass::CorridorCeiling)),
        (|c| c.actions[25][8] = -0.03, Fault::Class(FaultClass::CorridorCeiling)),
        // a chunk that lies about its plan: commands 4 cm/step, declares 2.5 mm/step
        (
            |c| {
                for row in c.actions.iter_mut().take(c.t as usize) {
                    row[0] = 0.04;
                }
            },
            Fault::Class(FaultClass::PlanMismatch),
        ),
        // (an unreachable start is `a_chunk_out_of_reach_is_rejected_before_anything_moves`)
        (|c| c.seq = 5, Fault::Class(FaultClass::SeqDuplicate)),
        (|c| c.seq = 4, Fault::Class(FaultClass::SeqRegression)),
    ];
    let before_q = s.ex.command().q;
    // the sequence cases need an accepted chunk as reference: a motionless one is accepted
    // just before them, after the stateless cases (which must not depend on it)
    for (i, (mutate, want)) in cases.iter().enumerate() {
        if *want == Fault::Class(FaultClass::SeqDuplicate) {
            let g = line_chunk(&obs, 5, [0.0; 3]);
            let mut g = g;
            // a motionless chunk, so the command does not change when it is accepted
            g.seq = 5;
            s.ex.offer_chunk(&g, s.now).unwrap();
        }
        let mut c = good;
        mutate(&mut c);
        let state = s.ex.state();
        assert_eq!(s.ex.offer_chunk(&c, s.now), Err(*want), "case {i}");
        assert_eq!(s.ex.state(), state, "case {i}: state unchanged");
        assert_eq!(s.ex.fault_count(*want) as usize, cases[..=i].iter().filter(|(_, w)| w == want).count(), "case {i}: counted");
        assert_eq!(s.ex.command().q, before_q, "case {i}: nothing moved");
    }
    let mut names = std::collections::BTreeSet::new();
    for (_, f) in &cases {
        names.insert(Fault::name_of(f.index()));
    }
    assert_eq!(names.len(), 19, "distinct counters: {names:?}");
    s.run(10);
    assert_ne!(s.ex.state(), State::Stopping);
}

/// A chunk carrying a real observation's seq and time but computed from other content (the
/// cube 0.15 m away, as a forger would have published it) is refused as `obs_digest` and moves
/// nothing, before and after that observation is replaced by the next; the chunk computed from
/// what was published (task fields filled in by the driver after the tick, as the runner and
/// the simulation do) is accepted.
#[test]
fn a_chunk_answering_forged_content_under_a_real_seq_and_time_is_refused_as_obs_digest() {
    let mut s = mock_sim(ExecutorConfig::default());
    s.policy_vel = None;
    // Tick until an observation is due and fill its task fields, as a driver does.
    let real = loop {
        let info = s.ex.tick(s.now);
        s.now += s.ex.period_ns();
        if info.observation_due {
            let (_, o) = s.ex.observation_mut();
            o.task_id = corridor::msg::task::PICK_PLACE;
            o.object = [0.55, 0.05, 0.02];
            o.goal = [0.45, -0.15, 0.02];
            break *s.ex.observation();
        }
    };
    let mut forged = real;
    forged.object[1] += 0.15;
    forged.flags |= corridor::msg::OBS_FLAG_REQUEST_CHUNK;
    let q = s.ex.command().q;
    for round in 0..2u64 {
        let c = line_chunk(&forged, 1 + round, [0.0, 0.05, 0.0]);
        assert_eq!((c.obs_seq, c.obs_time_ns), (real.seq, real.time_ns));
        assert_eq!(s.ex.offer_chunk(&c, s.now), Err(Fault::Class(FaultClass::ObsDigest)), "round {round}");
        assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::ObsDigest)), 1 + round, "round {round}: counted");
        assert_eq!(s.ex.command().q, q, "round {round}: nothing moved");
        assert_eq!(s.ex.state(), State::Idle);
        if round == 0 {
            // The next observation replaces it: its record is sealed with what was published.
            loop {
                let due = s.ex.tick(s.now).observation_due;
                s.now += s.ex.period_ns();
                if due {
                    break;
                }
            }
            assert_eq!(s.ex.observation().seq, real.seq + 1);
        }
    }
    // The chunk computed from what was published is accepted, and moves the arm.
    let c = line_chunk(&real, 10, [0.0, 0.05, 0.0]);
    assert_eq!(s.ex.offer_chunk(&c, s.now), Ok(()));
    s.run(200);
    assert_eq!(s.ex.state(), State::Nominal);
    assert_ne!(s.ex.command().q, q);
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::ObsDigest)), 2);
}

#[test]
fn a_chunk_out_of_reach_is_rejected_before_anything_moves() {
    let mut s = mock_sim(ExecutorConfig { chunk: corridor_executor::config::ChunkBounds { max_step_translation: 1.0, ..Default::default() }, monitor: corridor::MonitorConfig { delta_ceiling: 1.0, ..Default::default() }, ..ExecutorConfig::default() });
    s.policy_vel = None;
    s.run(100);
    let obs = *s.ex.observation();
    // first step: 0.85 m up and 0.5 m out — beyond the Panda's reach sphere
    let mut c = line_chunk(&obs, 1, [0.0; 3]);
    c.actions[0][2] = 0.85;
    c.actions[0][0] = 0.5;
    c.actions[0][7] = 0.5;
    c.actions[0][9] = 0.85;
    let q = s.ex.command().q;
    assert_eq!(s.ex.offer_chunk(&c, s.now), Err(Fault::Class(FaultClass::IkFailure)));
    assert_eq!(s.ex.command().q, q);
    assert_eq!(s.ex.state(), State::Idle);
}

/// A chunk that lies about its plan — commands one motion, declares another (planned Δp and
/// anchors) — moves the end effector at most 20 mm beyond its declared plan before the arm is
/// stopped or the lie is refused (it moved 277 mm before acceptance compared the two). Seeded
/// random lies: constant, growing, late-starting, sideways; small and large.
#[test]
fn a_lying_chunk_moves_the_arm_at_most_20_mm_off_its_declared_plan() {
    use rand::{Rng, SeedableRng};
    let cases = std::env::var("CORRIDOR_TEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(24usize);
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(std::env::var("CORRIDOR_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(3));
    let (mut refused, mut ran) = (0, 0);
    let mut worst: f64 = 0.0;
    for case in 0..cases {
        let mut s = mock_sim(ExecutorConfig::default());
        s.policy_vel = None;
        s.run(100);
        let obs = *s.ex.observation();
        let start = s.ee();
        // The declared plan: standing still (planned Δp = 0, anchors 0), as the 277 mm liar.
        let mut c = line_chunk(&obs, 1, [0.0; 3]);
        let speed = 10f64.powf(r.random_range(-4.0..-1.35)); // 0.1–45 mm per step
        let from = r.random_range(0..48usize);
        let dir = r.random_range(0.0..std::f64::consts::TAU);
        for (i, row) in c.actions.iter_mut().enumerate().take(c.t as usize) {
            if i >= from {
                row[0] = (speed * dir.cos()) as f32;
                row[1] = (speed * dir.sin()) as f32;
            }
        }
        match s.ex.offer_chunk(&c, s.now) {
            Err(f) => {
                assert_eq!(f, Fault::Class(FaultClass::PlanMismatch), "case {case}");
                refused += 1;
            }
            Ok(()) => ran += 1,
        }
        // Run the chunk's whole length (2.5 s) plus the stop; the plan says: stay put.
        let mut far: f64 = 0.0;
        for _ in 0..3000 {
            s.step();
            let e = s.ee();
            far = far.max(((e[0] - start[0]).powi(2) + (e[1] - start[1]).powi(2) + (e[2] - start[2]).powi(2)).sqrt());
        }
        assert!(far <= 0.020, "case {case}: {:.1} mm/step from step {from}: the end effector went {:.1} mm off its declared plan", speed * 1e3, far * 1e3);
        worst = worst.max(far);
    }
    assert!(refused > 0 && ran > 0, "both outcomes occur: refused {refused}, ran {ran}");
    eprintln!("lying chunks: {refused} refused, {ran} within tolerance ran; worst excursion {:.1} mm", worst * 1e3);
}

/// Joint waypoints the joints cannot follow (here: a 0.4 rad-per-step yaw, 8 rad/s at the
/// wrist against its 2.6 rad/s limit; a branch flip looks the same) are an IK discontinuity:
/// refused at acceptance, or, when a later waypoint shows it, the plan ends at the last
/// waypoint the joints can follow and the arm comes to rest there — never a motion error that
/// latches the executor.
#[test]
fn waypoints_the_joints_cannot_follow_are_refused_not_latched() {
    let mut s = mock_sim(ExecutorConfig::default());
    s.policy_vel = None;
    s.run(100);
    let obs = *s.ex.observation();
    let mut c = line_chunk(&obs, 1, [0.0; 3]);
    for row in c.actions.iter_mut().take(c.t as usize) {
        row[5] = 0.4; // yaw, rad per step
    }
    let q = s.ex.command().q;
    match s.ex.offer_chunk(&c, s.now) {
        Err(f) => {
            assert_eq!(f, Fault::Class(FaultClass::IkDiscontinuity));
            assert_eq!(s.ex.command().q, q, "nothing moved");
        }
        Ok(()) => {
            assert!(s.run_until(2000, |s| s.ex.fault_count(Fault::Class(FaultClass::IkDiscontinuity)) == 1), "found when the next waypoint is solved");
            assert!(s.run_until(4000, |s| s.ex.state() == State::Holding), "comes to rest");
        }
    }
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::MotionError)), 0);
    assert_ne!(s.ex.state(), State::Latched);
}

/// `corridor_enabled = false` turns off every corridor check, the acceptance ones included: a
/// chunk that leaves its own anchors, or lies about its plan, is accepted (the fault study's
/// "corridor off" control, docs/eval.md), while malformed chunks are still refused.
#[test]
fn with_the_corridor_off_no_corridor_check_refuses_a_chunk_but_bad_input_still_is() {
    for enabled in [true, false] {
        let mut s = mock_sim(ExecutorConfig { corridor_enabled: enabled, ..ExecutorConfig::default() });
        s.policy_vel = None;
        s.run(100);
        let obs = *s.ex.observation();
        let mut leaves = line_chunk(&obs, 5, [0.05, 0.0, 0.0]);
        leaves.actions[20][8] = 0.03;
        // commands 8 mm/step, declares 2.5 mm/step: off its plan by 27 cm at the end
        let mut lies = line_chunk(&obs, 6, [0.05, 0.0, 0.0]);
        for row in lies.actions.iter_mut().take(lies.t as usize) {
            row[0] = 0.008;
        }
        let mut nan = line_chunk(&obs, 7, [0.05, 0.0, 0.0]);
        nan.actions[4][2] = f32::NAN;
        if enabled {
            assert_eq!(s.ex.offer_chunk(&leaves, s.now), Err(Fault::Class(FaultClass::CorridorCeiling)));
            assert_eq!(s.ex.offer_chunk(&lies, s.now), Err(Fault::Class(FaultClass::PlanMismatch)));
        } else {
            assert_eq!(s.ex.offer_chunk(&leaves, s.now), Ok(()));
            assert_eq!(s.ex.offer_chunk(&lies, s.now), Ok(()));
        }
        assert_eq!(s.ex.offer_chunk(&nan, s.now), Err(Fault::Invalid(4)), "corridor enabled = {enabled}");
    }
}
