//! The client against franky-sim 1.0.4 (a simulator of the libfranka protocol v10) running as a
//! separate process: connect and read state, a short joint motion at 1 kHz with its command
//! success rate, the robot killed mid-motion, a Move the robot refuses, reconnecting after a
//! restart, the gripper, and our FK against the O_T_EE franky-sim reports.
//!
//! Needs `make setup-franka` (.venv-franka); fails, naming that target, without it. The tests
//! run one at a time (franky-sim is a 1 kHz Python loop on a shared machine).
#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

mod common;

use std::time::{Duration, Instant};

use common::{host, min_jerk, serial, FrankySim};
use corridor_arm::{ArmState, Kinematics, PandaDh, Robot, ARM_DOF};
use corridor_franka::wire::{ControllerMode, MotionGeneratorMode, MoveControllerMode, MoveMotionGeneratorMode, MoveRequest, DEFAULT_DEVIATION};
use corridor_franka::{ArmConfig, Config, FrankaArm, FrankaError, FrankaRobot, Gripper, GripperDrive, GripperWorker, MoveStatus, RobotMode};

/// The default timeouts but a longer state timeout: franky-sim is a Python loop on a shared
/// 2-core machine and can pause for more than the 100 ms default under a parallel build.
fn cfg() -> Config {
    Config { state_timeout: Duration::from_millis(500), ..Config::default() }
}

fn arm_cfg() -> ArmConfig {
    ArmConfig { robot: cfg(), ..ArmConfig::default() }
}

/// Drives joint 0 by `delta` rad with a minimum-jerk profile over `ms` robot cycles, then
/// holds for `hold` cycles; returns the measured q at the end. The trajectory is a function of
/// the robot's time, not of our step count: after a cycle we missed, the robot has extrapolated,
/// and a trajectory that fell a cycle behind would be a velocity discontinuity to it.
fn move_joint0(arm: &mut FrankaArm, delta: f64, ms: usize, hold: usize) -> [f64; ARM_DOF] {
    let mut st = ArmState::default();
    arm.read(&mut st);
    let (q0, t0) = (st.q_cmd, st.time);
    loop {
        arm.read(&mut st);
        let k = ((st.time - t0) * 1000.0).round() as usize;
        if k >= ms + hold {
            break;
        }
        let mut q = q0;
        q[0] += delta * min_jerk(k as f64 / ms as f64);
        arm.write_joint_targets(&q).unwrap();
        arm.step();
        assert!(arm.fault().is_none(), "fault at cycle {k}: {}", arm.fault().unwrap());
    }
    st.q
}

#[test]
fn connect_and_read_state() {
    let _g = serial();
    let sim = FrankySim::start(&host(1));
    let mut r = FrankaRobot::connect(&sim.host, cfg()).unwrap();
    assert_eq!(r.server_version(), 10);
    let first = r.state().message_id;
    for _ in 0..50 {
        r.read_state().unwrap();
    }
    let s = *r.state();
    assert!(s.message_id >= first + 50, "ids strictly increase: {first} -> {}", s.message_id);
    assert_eq!(s.robot_mode, RobotMode::Idle);
    assert_eq!(s.motion_generator_mode, MotionGeneratorMode::Idle);
    assert_eq!(s.controller_mode, ControllerMode::Other);
    assert!(s.errors.is_empty() && s.reflex_reason.is_empty());
    // franky-sim's start posture and its EE pose.
    let q0 = [0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785];
    for i in 0..ARM_DOF {
        assert!((s.q[i] - q0[i]).abs() < 0.02, "q[{i}] = {}", s.q[i]);
    }
    let p = s.ee_position();
    assert!((p[0] - 0.554).abs() < 0.01 && p[1].abs() < 0.01 && (p[2] - 0.521).abs() < 0.01, "O_T_EE translation {p:?}");
    // The setters and recovery are acknowledged.
    r.set_collision_behavior(&Default::default()).unwrap();
    r.set_joint_impedance(&corridor_franka::wire::DEFAULT_JOINT_IMPEDANCE).unwrap();
    r.automatic_error_recovery().unwrap();
}

#[test]
fn a_short_joint_motion_at_1khz() {
    let _g = serial();
    let sim = FrankySim::start(&host(2));
    let mut arm = FrankaArm::connect(&sim.host, arm_cfg()).unwrap();
    let mut st = ArmState::default();
    arm.read(&mut st);
    let q_start = st.q;
    let t0 = Instant::now();
    let (ms, hold) = (1500, 500);
    let q_end = move_joint0(&mut arm, 0.1, ms, hold);
    let wall = t0.elapsed().as_secs_f64();
    let stats = arm.stats();
    let rate_robot = arm.robot_state().control_command_success_rate;
    let (excess, peaks) = (arm.stream_excess(), arm.stream_peaks());
    arm.finish().unwrap();
    let moved = q_end[0] - q_start[0];
    eprintln!(
        "joint 0 moved {moved:.4} rad in {} cycles ({wall:.2} s wall, {:.0} states/s); commands {}, missed {}, our success rate {:.4}, robot's control_command_success_rate {rate_robot:.3}; peaks of the limits: velocity {:.3}, acceleration {:.3}, jerk {:.4}",
        ms + hold,
        (ms + hold) as f64 / wall,
        stats.commands,
        stats.missed,
        stats.success_rate(),
        peaks.velocity,
        peaks.acceleration,
        peaks.jerk
    );
    assert!((moved - 0.1).abs() < 0.01, "joint 0 moved {moved} rad, commanded 0.1");
    assert!(excess.is_clean(), "the stream exceeds the FR3's limits: {excess:?} (peaks {peaks:?})");
    for i in 1..ARM_DOF {
        assert!((q_end[i] - q_start[i]).abs() < 0.01, "joint {i} drifted {} rad", q_end[i] - q_start[i]);
    }
    // Loose bound: franky-sim and this test share 2 cores with other builds.
    assert!(stats.success_rate() > 0.9, "success rate {}", stats.success_rate());
    assert_eq!(arm.robot_state().robot_mode, RobotMode::Idle, "finished: the robot is idle again");
}

#[test]
fn killed_mid_motion_is_a_typed_error_within_a_bounded_time() {
    let _g = serial();
    let mut sim = FrankySim::start(&host(3));
    let mut arm = FrankaArm::connect(&sim.host, arm_cfg()).unwrap();
    move_joint0(&mut arm, 0.02, 200, 0);
    sim.kill();
    let t0 = Instant::now();
    let mut cycles = 0;
    while arm.fault().is_none() {
        arm.step();
        cycles += 1;
        assert!(t0.elapsed() < Duration::from_secs(2), "no error 2 s after the kill");
    }
    let dt = t0.elapsed();
    let f = arm.fault().unwrap();
    eprintln!("after the kill: {f} ({cycles} steps, {dt:?})");
    assert!(matches!(f, FrankaError::ConnectionClosed { .. } | FrankaError::StateTimeout { .. }), "{f:?}");
    assert!(f.is_connection_lost());
    assert!(dt < Duration::from_millis(500), "{dt:?}");
    // Commands are refused from now on, and stepping returns at once.
    assert!(arm.write_joint_targets(&arm.home()).is_err());
    let t1 = Instant::now();
    arm.step();
    assert!(t1.elapsed() < Duration::from_millis(50));
    assert!(arm.recover().is_err(), "no recovery over a dead link");
}

#[test]
fn a_move_the_robot_refuses_is_a_clear_error() {
    let _g = serial();
    let sim = FrankySim::start(&host(4));
    let mut r = FrankaRobot::connect(&sim.host, cfg()).unwrap();
    // The joint impedance controller without a motion generator: franky-sim answers Aborted
    // (a real robot answers the combinations it cannot run with a rejection status).
    let bad = MoveRequest {
        controller_mode: MoveControllerMode::JointImpedance,
        motion_generator_mode: MoveMotionGeneratorMode::None,
        maximum_path_deviation: DEFAULT_DEVIATION,
        maximum_goal_pose_deviation: DEFAULT_DEVIATION,
    };
    let e = r.start_motion(&bad).unwrap_err();
    eprintln!("refused: {e}");
    assert!(matches!(e, FrankaError::MoveRejected(MoveStatus::Aborted)), "{e:?}");
    assert!(e.to_string().contains("refused the motion: aborted"), "{e}");
    assert!(!r.in_motion());
    // The connection is still good: a valid motion starts, and stops on StopMove.
    let s = r.start_joint_position_motion().unwrap();
    assert_eq!(s.robot_mode, RobotMode::Move);
    for _ in 0..20 {
        r.send_joint_command(&s.q_d, false).unwrap();
        r.read_state().unwrap();
    }
    r.stop_motion().unwrap();
    for _ in 0..5 {
        r.read_state().unwrap();
    }
    assert_eq!(r.state().robot_mode, RobotMode::Idle);
    // Commands outside a motion are a usage error, not a datagram.
    assert!(matches!(r.send_joint_command(&s.q_d, false), Err(FrankaError::Usage(_))));
}

#[test]
fn reconnect_after_a_restart() {
    let _g = serial();
    let h = host(5);
    let mut sim = FrankySim::start(&h);
    let mut arm = FrankaArm::connect(&h, arm_cfg()).unwrap();
    move_joint0(&mut arm, 0.02, 200, 0);
    sim.kill();
    while arm.fault().is_none() {
        arm.step();
    }
    drop(arm);
    // Nothing listens now: a clear connect error.
    let e = FrankaRobot::connect(&h, cfg()).unwrap_err();
    assert!(matches!(e, FrankaError::Connect { .. }), "{e:?}");
    let _sim2 = FrankySim::start(&h);
    let mut arm = FrankaArm::connect(&h, arm_cfg()).unwrap();
    let q = move_joint0(&mut arm, 0.02, 200, 100);
    arm.finish().unwrap();
    assert!((q[0] - 0.02).abs() < 0.005, "moved after the restart: q0 = {}", q[0]);
}

#[test]
fn the_gripper_homes_moves_grasps_and_stops() {
    let _g = serial();
    let sim = FrankySim::start(&host(6));
    let _robot = FrankaRobot::connect(&sim.host, cfg()).unwrap();
    let mut g = Gripper::connect(&sim.host, Duration::from_secs(2)).unwrap();
    assert_eq!(g.server_version(), 3);
    g.homing().unwrap();
    let s = g.read_state(Duration::from_secs(1)).unwrap();
    assert!(s.max_width > 0.07, "max width after homing {}", s.max_width);
    g.move_to(0.02, 0.1).unwrap();
    let w = g.read_state(Duration::from_secs(1)).unwrap().width;
    assert!((w - 0.02).abs() < 0.003, "width after move {w}");
    // franky-sim reads the grasp fields in the C++ API's order (width, speed, force, eps_inner,
    // eps_outer), not the wire order libfranka sends; with eps = speed = 0.1 both readings
    // agree but for the outer epsilon (our force): a grasp of nothing at 0.01 m succeeds.
    g.grasp(0.01, 0.1, 20.0, 0.1, 0.1).unwrap();
    g.stop().unwrap();
}

/// FR3 FK: `PandaDh` (the FR3 shares the Panda's DH parameters up to the flange, and
/// franky-sim's `fr3_clean.urdf` has exactly them) with the Franka Hand's TCP (0.1034 m, −45°),
/// against the O_T_EE franky-sim reports, on random configurations reached by joint motions.
///
/// franky-sim computes O_T_EE from the *desired* joints q_d (our command), not from the measured
/// q: FK(q_d) matches it to the f32 resolution while FK(q) differs by the tracking error of its
/// joint controller (printed). So the check is FK(q_d) against O_T_EE and O_T_EE_d.
#[test]
fn fk_matches_franky_sims_o_t_ee() {
    use rand::{Rng, SeedableRng};
    let _g = serial();
    let sim = FrankySim::start(&host(7));
    let mut arm = FrankaArm::connect(&sim.host, arm_cfg()).unwrap();
    let mut kin = PandaDh::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(29);
    let (mut worst, mut worst_rot) = (0.0f64, 0.0f64);
    let dist = |p: &corridor_arm::Pose, t: &[f64; 16]| ((p.pos[0] - t[12]).powi(2) + (p.pos[1] - t[13]).powi(2) + (p.pos[2] - t[14]).powi(2)).sqrt();
    // The rotation difference |R - T|_F / sqrt(2) (the angle for small angles; unlike acos of
    // the trace, not limited by the f32 entries to about 5e-4 rad).
    let angle = |p: &corridor_arm::Pose, t: &[f64; 16]| {
        let r = p.rot.to_rotation_matrix();
        let mut sq = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                sq += (r[(i, j)] - t[4 * j + i]).powi(2);
            }
        }
        (sq / 2.0).sqrt()
    };
    for case in 0..5 {
        if case > 0 {
            // A random configuration within ±0.4 rad of the start, reached smoothly in 0.5 s.
            let mut st = ArmState::default();
            arm.read(&mut st);
            let (q0, t0) = (st.q_cmd, st.time);
            let dq: [f64; ARM_DOF] = core::array::from_fn(|_| rng.random_range(-0.4..0.4));
            let n = 500.0;
            // By the robot's time (see move_joint0).
            loop {
                arm.read(&mut st);
                let k = ((st.time - t0) * 1000.0).round();
                if k >= n + 100.0 {
                    break;
                }
                let s = min_jerk(k / n);
                let q: [f64; ARM_DOF] = core::array::from_fn(|i| q0[i] + dq[i] * s);
                arm.write_joint_targets(&q).unwrap();
                arm.step();
                assert!(arm.fault().is_none());
            }
        }
        let s = *arm.robot_state();
        let fk_d = kin.ee_pose(&s.q_d);
        let fk = kin.ee_pose(&s.q);
        let (e, e_d, r) = (dist(&fk_d, &s.o_t_ee), dist(&fk_d, &s.o_t_ee_d), angle(&fk_d, &s.o_t_ee));
        eprintln!(
            "case {case}: q_d {:?}: |FK(q_d) - O_T_EE| {:.4} mm ({r:.1e} rad), |FK(q_d) - O_T_EE_d| {:.4} mm; |FK(q) - O_T_EE| {:.3} mm ({:.1e} rad)",
            s.q_d,
            e * 1e3,
            e_d * 1e3,
            dist(&fk, &s.o_t_ee) * 1e3,
            angle(&fk, &s.o_t_ee)
        );
        worst = worst.max(e).max(e_d);
        worst_rot = worst_rot.max(r).max(angle(&fk_d, &s.o_t_ee_d));
    }
    // These motions are sampled at the robot's time and do not re-plan after missed cycles
    // (the executor's moves do: executor_app/tests/franka_stand_in.rs), so a loaded machine's
    // gaps make excesses of the test's own; without a gap the stream must be clean.
    let stats = arm.stats();
    if stats.missed == 0 {
        assert!(arm.stream_excess().is_clean(), "{:?} (peaks {:?})", arm.stream_excess(), arm.stream_peaks());
    } else {
        eprintln!("{} cycles missed: stream {:?} not checked", stats.missed, arm.stream_excess());
    }
    arm.finish().unwrap();
    // franky-sim's state is f32 (about 1e-7 m at 1 m): the goal 0.1 mm is far above it.
    assert!(worst < 1e-4, "FK vs O_T_EE: worst {:.4} mm", worst * 1e3);
    assert!(worst_rot < 1e-5, "FK vs O_T_EE rotation: worst {worst_rot:.2e} rad");
}

#[test]
fn the_gripper_follows_write_gripper_without_holding_up_the_tick() {
    let _g = serial();
    let sim = FrankySim::start(&host(9));
    let mut arm = FrankaArm::connect(&sim.host, arm_cfg()).unwrap();
    let g = Gripper::connect(&sim.host, Duration::from_secs(2)).unwrap();
    let w0 = g.state().width;
    arm.attach_gripper(GripperWorker::spawn(g, GripperDrive::default(), -1.0));
    let mut st = ArmState::default();
    arm.read(&mut st);
    let q = st.q_cmd;
    let run = |arm: &mut FrankaArm, cmd: f64, cycles: usize| {
        arm.write_gripper(cmd).unwrap();
        for _ in 0..cycles {
            arm.write_joint_targets(&q).unwrap();
            arm.step();
            assert!(arm.fault().is_none());
        }
        let mut st = ArmState::default();
        arm.read(&mut st);
        st.gripper_width
    };
    // Closed: a grasp of nothing closes fully. Open: a move to the homed width.
    let closed = run(&mut arm, 1.0, 1500);
    let opened = run(&mut arm, -1.0, 1500);
    let missed = arm.stats().missed;
    eprintln!("gripper width: start {w0:.4}, closed {closed:.4}, opened {opened:.4} m; arm cycles missed meanwhile {missed} of 3000");
    assert!(closed < 0.005, "closed to {closed}");
    assert!(opened > 0.07, "opened to {opened}");
    assert!(!arm.gripper().unwrap().is_gone());
    assert!(missed < 300, "the gripper held up the tick: {missed} missed");
    arm.finish().unwrap();
}
