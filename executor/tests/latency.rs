//! A slow policy: one chunk request in flight at a time, the delay measured and reported in
//! steps, the plan in force reported in every observation, real-time chunking's frozen steps
//! spliced without a seam and refused when they are not the plan's (a deliberate liar changes
//! one bit), and an age limit that follows the measured delay but never past its cap.
mod common;

use common::*;
use corridor::msg::{layout, OBS_FLAG_REQUEST_CHUNK, PLAN_COLS};
use corridor::{ActionChunk, FaultClass, Observation};
use corridor_arm::Robot;
use corridor_executor::{Event, ExecutorConfig, Fault};

/// Run until an observation is published; returns it.
fn next_obs(s: &mut Sim<corridor_arm::KinematicArm>) -> Observation {
    let t = s.ex.observation().time_ns;
    assert!(s.run_until(1000, |s| s.ex.observation().time_ns != t), "an observation within a second");
    *s.ex.observation()
}

/// The executor moving on a first chunk, the policy silent (the test answers by hand).
fn moving() -> Sim<corridor_arm::KinematicArm> {
    let mut s = mock_sim(ExecutorConfig::default());
    s.latency_ns = 0;
    s.run_until(2000, |s| s.ex.chunks_accepted() == 1);
    s.policy_vel = None;
    s.run(400);
    s
}

/// A chunk answering `obs` that freezes `frozen` rows of its plan and then moves at `vel`.
fn rtc_chunk(obs: &Observation, seq: u64, frozen: usize, vel: [f64; 3]) -> ActionChunk {
    let mut c = line_chunk(obs, seq, vel);
    for i in 0..frozen {
        c.actions[i][..PLAN_COLS].copy_from_slice(&obs.plan[i]);
    }
    c.frozen = frozen as u32;
    c
}

fn skipped_of_last_accept(s: &mut Sim<corridor_arm::KinematicArm>) -> Option<u16> {
    let mut skipped = None;
    s.ex.drain_events(|e| {
        if let Event::Accepted { skipped: k, .. } = e {
            skipped = Some(k)
        }
    });
    skipped
}

#[test]
fn a_request_in_flight_is_not_asked_again_and_the_delay_is_reported_in_steps() {
    let mut s = mock_sim(ExecutorConfig { request_threshold: 1.0, ..ExecutorConfig::default() });
    s.policy_vel = None;
    let asked = next_obs(&mut s);
    assert_ne!(asked.flags & OBS_FLAG_REQUEST_CHUNK, 0, "idle: a chunk is requested");
    assert_eq!(asked.delay_steps, 0, "nothing measured yet");
    // The policy takes 320 ms: the six observations meanwhile do not ask again.
    for _ in 0..6 {
        let o = next_obs(&mut s);
        assert_eq!(o.flags & OBS_FLAG_REQUEST_CHUNK, 0, "observation {} asked again while the request was in flight", o.seq);
    }
    s.run_until(100, |s| s.now >= asked.time_ns + 320_000_000);
    s.ex.offer_chunk(&line_chunk(&asked, 1, [0.05, 0.0, 0.0]), s.now).unwrap();
    let o = next_obs(&mut s);
    // 320 ms of 50 ms steps, rounded up; the request was answered, so (threshold 1) it asks again.
    assert_eq!(o.delay_steps, 7);
    assert_ne!(o.flags & OBS_FLAG_REQUEST_CHUNK, 0);
    // A request left unanswered past the age limit is given up and asked again.
    let limit = s.ex.max_obs_age_ns();
    let mut again = false;
    for _ in 0..(limit / STEP_NS + 2) {
        again |= next_obs(&mut s).flags & OBS_FLAG_REQUEST_CHUNK != 0;
    }
    assert!(again, "asked again within the age limit ({} ms) of an unanswered request", limit / 1_000_000);
}

#[test]
fn observations_report_the_rest_of_the_plan_in_force_as_sent() {
    let mut s = moving();
    let cur = s.ex.current_chunk().expect("moving");
    let o = next_obs(&mut s);
    let (_, step) = s.ex.plan_step().expect("a step in progress");
    assert_eq!(o.plan_seq, cur);
    assert_eq!(o.plan_steps as usize, T - step);
    // The chunk's own rows: the line at 0.05 m/s along x, 2.5 mm per step, planned as commanded.
    for row in &o.plan[..o.plan_steps as usize] {
        assert_eq!(row[layout::DPOS.start], 0.0025f32);
        assert_eq!(row[layout::DP.start], 0.0025f32);
        assert_eq!(row[layout::GRIPPER], -1.0);
    }
    assert!(o.plan[o.plan_steps as usize..].iter().all(|r| r.iter().all(|&x| x == 0.0)), "rows past the plan are zero");
    assert_eq!(o.validate(), Ok(()));
}

#[test]
fn a_frozen_chunk_is_spliced_after_its_frozen_steps_without_a_jump() {
    // The EE path's largest deviation from the straight line it was on plus the new heading,
    // after the splice: dropping the passed steps of a turn integrated from the observation
    // leaves the new path offset; freezing them continues from where the old plan got to.
    let mut offsets = Vec::new();
    for frozen in [0usize, 6] {
        let mut s = moving();
        let o = next_obs(&mut s);
        // 300 ms later the chunk arrives; it turns toward +y after its frozen steps.
        s.run_until(400, |s| s.now >= o.time_ns + 300_000_000);
        let from = s.rec.len();
        let c = rtc_chunk(&o, 100, frozen, [0.03, 0.04, 0.0]);
        assert_eq!(s.ex.offer_chunk(&c, s.now), Ok(()), "frozen {frozen}");
        // Arriving at the end of step 6 (observations are on the plan's grid), before the tick
        // that moves the plan on: dropping skips the six steps whose time has passed; a frozen
        // chunk joins the plan's own step count, where step 5 is still the one in progress (its
        // waypoint is the plan's, reached this tick).
        let want = if frozen > 0 { 5 } else { 6 };
        assert_eq!(skipped_of_last_accept(&mut s), Some(want), "frozen {frozen}");
        let at_splice = s.ex.observation().ee_cmd_pos;
        s.run(1500);
        check_limits(&s.rec[from.saturating_sub(5)..], s.ex.robot().limits(), 1e-3);
        assert!(s.rejected.is_empty(), "{:?}", s.rejected);
        assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::CorridorViolation)), 0, "frozen {frozen}");
        // After 1.5 s the arm is 1.5 s of the new heading (0.03, 0.04) m/s from where it was.
        let p = s.ee();
        let want = [at_splice[0] + 0.045, at_splice[1] + 0.06];
        offsets.push(((p[0] - want[0]).powi(2) + (p[1] - want[1]).powi(2)).sqrt());
    }
    eprintln!("offset from the continued path: drop {:.1} mm, frozen {:.1} mm", offsets[0] * 1e3, offsets[1] * 1e3);
    assert!(offsets[1] < 0.004, "frozen: continues from where the plan got to ({:.1} mm)", offsets[1] * 1e3);
    assert!(offsets[0] > 3.0 * offsets[1], "dropping the passed steps leaves the path offset: {offsets:?}");
}

#[test]
fn frozen_steps_that_are_not_the_plan_are_refused_and_change_nothing() {
    let mut s = moving();
    let o = next_obs(&mut s);
    s.run(300);
    let cur = s.ex.current_chunk();
    let mismatch = Err(Fault::Class(FaultClass::FrozenMismatch));
    // One bit of one frozen row changed: a liar claiming to continue the plan.
    let mut liar = rtc_chunk(&o, 200, 6, [0.0, 0.05, 0.0]);
    liar.actions[3][1] = f32::from_bits(liar.actions[3][1].to_bits() ^ 1);
    assert_eq!(s.ex.offer_chunk(&liar, s.now), mismatch);
    // More frozen steps than the plan had left, or than the chunk has.
    let mut long = rtc_chunk(&o, 201, 6, [0.05, 0.0, 0.0]);
    long.frozen = o.plan_steps + 1;
    assert_eq!(s.ex.offer_chunk(&long, s.now), mismatch);
    // Another step period: the frozen rows are steps of the plan's period.
    let mut period = rtc_chunk(&o, 202, 6, [0.05, 0.0, 0.0]);
    period.step_period_ns = 2 * STEP_NS;
    assert_eq!(s.ex.offer_chunk(&period, s.now), mismatch);
    assert_eq!(s.ex.current_chunk(), cur, "a refused chunk changes nothing");
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::FrozenMismatch)), 3);
    // The honest one is taken; then the plan it continued is no longer in force.
    assert_eq!(s.ex.offer_chunk(&rtc_chunk(&o, 203, 6, [0.05, 0.0, 0.0]), s.now), Ok(()));
    assert_eq!(s.ex.offer_chunk(&rtc_chunk(&o, 204, 6, [0.05, 0.0, 0.0]), s.now), mismatch, "the plan it claims was replaced");
    // An observation made at rest reports no plan: nothing can be frozen on it.
    let mut rest = mock_sim(ExecutorConfig::default());
    rest.policy_vel = None;
    let idle = next_obs(&mut rest);
    assert_eq!((idle.plan_seq, idle.plan_steps), (0, 0));
    let mut c = line_chunk(&idle, 1, [0.05, 0.0, 0.0]);
    c.frozen = 1;
    assert_eq!(rest.ex.offer_chunk(&c, rest.now), mismatch);
}

#[test]
fn the_age_limit_follows_the_measured_delay_but_never_past_its_cap() {
    // 700 ms: beyond the 500 ms floor. The first is refused; it was measured, so the limit
    // (2 × 700 ms, capped at 1 s) takes the next.
    let mut s = moving();
    let mut seq = 300;
    let mut answer_late = |s: &mut Sim<corridor_arm::KinematicArm>, late_ns: u64| {
        let o = next_obs(s);
        s.run_until(2000, |s| s.now >= o.time_ns + late_ns);
        seq += 1;
        s.ex.offer_chunk(&line_chunk(&o, seq, [0.05, 0.0, 0.0]), s.now)
    };
    assert_eq!(answer_late(&mut s, 700_000_000), Err(Fault::Class(FaultClass::ObsTooOld)));
    assert_eq!(s.ex.max_obs_age_ns(), 1_000_000_000);
    assert_eq!(answer_late(&mut s, 700_000_000), Ok(()));
    // A policy that answers ever older observations cannot push the limit past the cap.
    let mut adversary = moving();
    let mut refused = 0;
    for _ in 0..6 {
        refused += u32::from(answer_late(&mut adversary, 1_200_000_000) == Err(Fault::Class(FaultClass::ObsTooOld)));
    }
    assert_eq!(refused, 6);
    assert_eq!(adversary.ex.max_obs_age_ns(), 1_000_000_000);
    // Fixed (follow = 0): the floor only.
    let mut fixed = mock_sim(ExecutorConfig { max_obs_age_follow: 0.0, ..ExecutorConfig::default() });
    fixed.latency_ns = 0;
    fixed.run_until(2000, |s| s.ex.chunks_accepted() == 1);
    fixed.policy_vel = None;
    let mut seq = 400;
    for _ in 0..3 {
        let o = next_obs(&mut fixed);
        fixed.run_until(2000, |s| s.now >= o.time_ns + 700_000_000);
        seq += 1;
        assert_eq!(fixed.ex.offer_chunk(&line_chunk(&o, seq, [0.05, 0.0, 0.0]), fixed.now), Err(Fault::Class(FaultClass::ObsTooOld)));
    }
}
