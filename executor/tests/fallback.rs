//! Starvation, stale policy, corridor violation by a blocked arm, latching — each stops the arm
//! within its limits and holds; a fresh chunk resumes from Holding; Latched waits for a reset.
mod common;

use common::*;
use corridor_executor::{ExecutorConfig, Fault, State};
use corridor_arm::{ArmLimits, ArmState, CommandError, KinematicArm, Kinematics, Robot};
use corridor::FaultClass;

#[test]
fn starvation_stops_and_holds_then_resumes() {
    let mut s = mock_sim(ExecutorConfig::default());
    s.run(500);
    assert_eq!(s.ex.state(), State::Nominal);
    s.policy_vel = None; // the policy goes silent
    assert!(s.run_until(6000, |s| s.ex.state() == State::Holding), "ran dry → holding");
    // at rest: the command no longer changes
    let q = s.ex.command().q;
    s.run(200);
    assert_eq!(s.ex.command().q, q);
    assert_eq!(s.ex.state(), State::Holding);
    // the policy comes back: a fresh chunk resumes
    s.policy_vel = Some([0.0, 0.05, 0.0]);
    assert!(s.run_until(500, |s| s.ex.state() == State::Nominal));
    s.run(1000);
    check_limits(&s.rec, &ArmLimits::panda(), 1e-3);
    assert!(s.ex.transitions()[State::Holding as usize] >= 1);
}

#[test]
fn a_policy_that_stalls_mid_motion_is_stopped_as_stale() {
    // a long chunk horizon but a short staleness limit: the executor must not run open-loop
    let cfg = ExecutorConfig { stale_after_ms: 300.0, request_threshold: 0.0, ..ExecutorConfig::default() };
    let mut s = mock_sim(cfg);
    s.run(200);
    assert_eq!(s.ex.state(), State::Nominal);
    s.policy_vel = None;
    assert!(s.run_until(1000, |s| s.ex.state() == State::Stopping));
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::StaleChunk)), 1);
    assert!(s.run_until(2000, |s| s.ex.state() == State::Holding));
    check_limits(&s.rec, &ArmLimits::panda(), 1e-3);
}

/// An arm that stops following commands after `block_at` s (an obstacle): the realized
/// end-effector motion leaves the commanded corridor.
struct Blocked {
    inner: KinematicArm,
    block_at: f64,
    frozen: Option<[f64; 7]>,
}

impl Robot for Blocked {
    fn timestep(&self) -> f64 {
        self.inner.timestep()
    }
    fn limits(&self) -> &ArmLimits {
        self.inner.limits()
    }
    fn home(&self) -> [f64; 7] {
        self.inner.home()
    }
    fn read(&self, out: &mut ArmState) {
        self.inner.read(out)
    }
    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        let mut st = ArmState::default();
        self.inner.read(&mut st);
        if st.time >= self.block_at {
            let f = *self.frozen.get_or_insert(st.q);
            return self.inner.write_joint_targets(&f).map(|_| ());
        }
        self.inner.write_joint_targets(q)
    }
    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        self.inner.write_gripper(cmd)
    }
    fn step(&mut self) {
        self.inner.step()
    }
    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        self.inner.make_kinematics()
    }
}

/// Block the arm at 1 s into a chunk at `speed` m/s; returns (steps until Stopping, the check
/// that fired).
fn block_at_speed(vel: [f64; 3]) -> (u64, corridor::StepCheck) {
    let speed = (vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2]).sqrt();
    // One chunk in force when the block hits (no refresh): a fresh chunk re-anchors the drift
    // at its own observation, which would make the count below depend on the refresh timing.
    let cfg = ExecutorConfig { request_threshold: 0.0, ..ExecutorConfig::default() };
    let mut s = Sim::new(cfg, Blocked { inner: KinematicArm::new(0.001), block_at: 1.0, frozen: None });
    s.policy_vel = Some(vel);
    let blocked_ns = s.now + 1_000_000_000;
    assert!(s.run_until(6000, |s| s.ex.state() == State::Stopping), "corridor caught the block at {speed} m/s");
    let nonzero: Vec<_> = s.ex.faults().iter().enumerate().filter(|(_, n)| **n > 0).map(|(i, n)| (Fault::name_of(i), *n)).collect();
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::CorridorViolation)), 1, "{nonzero:?}");
    let steps = (s.now - blocked_ns) / STEP_NS;
    let check = s.ex.last_check().unwrap();
    assert!(s.run_until(1000, |s| s.ex.state() == State::Holding));
    check_limits(&s.rec, &ArmLimits::panda(), 1e-3);
    (steps, check)
}

#[test]
fn a_blocked_arm_triggers_stopping_within_the_configured_checks() {
    let m = ExecutorConfig::default().monitor;
    // Fast (15 mm/step > δ_min): the increment check fires after `sustain_checks` steps (+1
    // for the plant's lag, +1 for the step in progress when the block hits).
    // (sideways: the 2.5 s chunk stays inside the arm's comfortable reach, so no waypoint of
    // it is beyond what the joints can follow)
    let (steps, check) = block_at_speed([0.0, 0.3, 0.0]);
    assert!(steps <= m.sustain_checks as u64 + 2, "fast: caught after {steps} steps ({check:?})");
    assert!(check.increment_distance > check.tolerance, "by the increment check");
    // Slow (4 mm/step, each step inside δ_min): the cumulative drift check fires once the
    // missing displacement exceeds drift_min + drift_frac·planned, at the next periodic check.
    let (steps, check) = block_at_speed([0.08, 0.0, 0.0]);
    // (the tolerance also grows by drift_frac of the planned displacement: allow 50 % more)
    let to_exceed = (1.5 * m.drift_min / (0.08 * 0.05)).ceil() as u64 + 2;
    let spacing = (m.drift_every * m.drift_sustain_checks) as u64;
    assert!(steps <= to_exceed + spacing + 2, "slow: caught after {steps} steps ({check:?})");
    assert!(check.drift.is_some_and(|d| d > check.drift_tolerance), "by the drift check");
}

#[test]
fn a_good_chunk_never_trips_the_corridor() {
    let mut s = mock_sim(ExecutorConfig::default());
    for v in [[0.05, 0.0, 0.0], [0.0, -0.06, 0.0], [0.0, 0.0, -0.04], [0.03, 0.03, 0.02]] {
        s.policy_vel = Some(v);
        s.run(2500);
    }
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::CorridorViolation)), 0, "{:?}", s.ex.last_check());
    assert!(s.ex.last_check().is_some(), "checks ran");
    assert_ne!(s.ex.state(), State::Stopping);
}

#[test]
fn repeated_faults_latch_until_reset() {
    let cfg = ExecutorConfig { stale_after_ms: 200.0, request_threshold: 0.0, ..ExecutorConfig::default() };
    let latch_after = cfg.fallback.latch_after;
    let mut s = mock_sim(cfg);
    for round in 0..latch_after {
        s.policy_vel = Some([0.05, 0.0, 0.0]);
        assert!(s.run_until(2000, |s| s.ex.state() == State::Nominal), "round {round} resumes");
        s.policy_vel = None;
        assert!(s.run_until(3000, |s| matches!(s.ex.state(), State::Holding | State::Latched)), "round {round} stops");
    }
    assert_eq!(s.ex.state(), State::Latched);
    // chunks are refused while latched
    s.policy_vel = Some([0.05, 0.0, 0.0]);
    s.run(500);
    assert_eq!(s.ex.state(), State::Latched);
    let obs = *s.ex.observation();
    let c = line_chunk(&obs, 10_000, [0.05, 0.0, 0.0]);
    assert_eq!(s.ex.offer_chunk(&c, s.now), Err(Fault::Class(FaultClass::ChunkWhileLatched)));
    // an explicit reset re-arms it
    s.ex.reset_latch(s.now);
    assert_eq!(s.ex.state(), State::Holding);
    assert!(s.run_until(500, |s| s.ex.state() == State::Nominal));
    check_limits(&s.rec, &ArmLimits::panda(), 1e-3);
}
