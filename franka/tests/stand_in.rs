//! What franky-sim cannot show, against a stand-in robot (a thread speaking the v10 protocol
//! with libfranka's own Connect layout): a reflex reported in the state surfaces as a typed
//! error with its reason and nothing recovers until `recover` is called; states that stop
//! coming while the connection stays open are an error after the state timeout; a robot of
//! another protocol version is refused with both versions named; and the control tick (read,
//! write, step) allocates nothing.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use corridor_arm::{ArmState, Robot};
use corridor_franka::stand_in::{StandIn, StandInOptions, VELOCITY_DISCONTINUITY};
use corridor_franka::wire::RobotMode;
use corridor_franka::{ArmConfig, Config, FrankaArm, FrankaError, MoveStatus};

#[global_allocator]
static A: corridor_testkit::CountingAlloc = corridor_testkit::CountingAlloc::new();

fn stand_in(version: u16, reflex_after: Option<u32>) -> StandIn {
    stand_in_with(version, reflex_after, None)
}

fn stand_in_with(version: u16, reflex_after: Option<u32>, silent_after: Option<u32>) -> StandIn {
    StandIn::spawn(StandInOptions { version, reflex_after, silent_after, ..StandInOptions::default() }).unwrap()
}

fn cfg(port: u16) -> ArmConfig {
    ArmConfig { robot: Config { port, ..Config::default() }, ..ArmConfig::default() }
}

#[test]
fn a_reflex_is_a_typed_error_and_only_an_explicit_recover_clears_it() {
    let robot = stand_in(10, Some(50));
    let mut arm = FrankaArm::connect("127.0.0.1", cfg(robot.port)).unwrap();
    let mut st = ArmState::default();
    arm.read(&mut st);
    let q = st.q_cmd;
    let mut steps = 0;
    while arm.fault().is_none() {
        arm.write_joint_targets(&q).unwrap();
        arm.step();
        steps += 1;
        assert!(steps < 1000, "no fault after {steps} steps");
    }
    let f = arm.fault().unwrap();
    eprintln!("{f}");
    match f {
        FrankaError::MotionAborted { status, robot_mode, reflex_reason, .. } => {
            assert_eq!(*status, Some(MoveStatus::ReflexAborted));
            assert_eq!(*robot_mode, RobotMode::Reflex);
            assert!(reflex_reason.contains(VELOCITY_DISCONTINUITY));
        }
        other => panic!("{other:?}"),
    }
    assert!(f.to_string().contains("joint_motion_generator_velocity_discontinuity"), "{f}");
    assert!(!f.is_connection_lost());
    // Refused until recovered, and nothing recovers on its own while the robot keeps ticking.
    assert!(arm.write_joint_targets(&q).is_err());
    for _ in 0..50 {
        arm.step();
    }
    assert_eq!(robot.recoveries(), 0, "no automatic recovery");
    assert_eq!(arm.robot_state().robot_mode, RobotMode::Reflex);
    arm.recover().unwrap();
    assert_eq!(robot.recoveries(), 1);
    assert!(arm.fault().is_none());
    arm.write_joint_targets(&q).unwrap();
    arm.step();
    assert_eq!(arm.robot_state().robot_mode, RobotMode::Move);
    drop(arm);
    robot.join();
}

#[test]
fn a_stale_state_is_skipped_not_answered() {
    let robot = stand_in(10, None);
    let mut arm = FrankaArm::connect("127.0.0.1", cfg(robot.port)).unwrap();
    let mut st = ArmState::default();
    arm.read(&mut st);
    arm.write_joint_targets(&st.q_cmd).unwrap();
    arm.step();
    assert_eq!(arm.uncommanded_cycles(), 0);
    assert!(!arm.skip_stale(Duration::from_millis(50)), "a fresh state is answered");
    let before = arm.robot_state().message_id;
    std::thread::sleep(Duration::from_millis(20));
    assert!(arm.skip_stale(Duration::from_micros(500)));
    let skipped = arm.uncommanded_cycles();
    assert!(skipped >= 5, "the robot ran on: {skipped} cycles");
    assert_eq!(arm.robot_state().message_id, before + skipped);
    // The robot held the command at rest: its continuation is the command.
    let c = arm.command_continued(skipped);
    assert_eq!(c.q, st.q_cmd);
    assert!(c.v.iter().chain(&c.a).all(|x| *x == 0.0));
    assert!(arm.fault().is_none());
    drop(arm);
    robot.join();
}

#[test]
fn another_protocol_version_is_refused_naming_both() {
    let robot = stand_in(9, None);
    let e = FrankaArm::connect("127.0.0.1", cfg(robot.port)).unwrap_err();
    let msg = e.to_string();
    eprintln!("{msg}");
    assert!(matches!(e, FrankaError::IncompatibleVersion { server_version: 9, client_version: 10, .. }), "{e:?}");
    assert!(msg.contains("version 9") && msg.contains("version 10"), "{msg}");
    robot.join();
}

#[test]
fn the_control_tick_allocates_nothing() {
    assert!(corridor_testkit::is_counting());
    let robot = stand_in(10, None);
    let mut arm = FrankaArm::connect("127.0.0.1", cfg(robot.port)).unwrap();
    let mut st = ArmState::default();
    arm.read(&mut st);
    let mut q = st.q_cmd;
    let ((), n) = corridor_testkit::count(|| {
        for k in 0..300 {
            arm.read(&mut st);
            q[0] = st.q_cmd[0] + if k < 150 { 1e-5 } else { -1e-5 };
            arm.write_joint_targets(&q).unwrap();
            arm.step();
        }
    });
    assert!(arm.fault().is_none(), "{}", arm.fault().unwrap());
    assert_eq!(n.events(), 0, "read/write/step allocated {n:?}");
    arm.finish().unwrap();
    drop(arm);
    robot.join();
}

#[test]
fn states_that_stop_coming_are_an_error_after_the_state_timeout() {
    let robot = stand_in_with(10, None, Some(100));
    let mut arm = FrankaArm::connect("127.0.0.1", cfg(robot.port)).unwrap();
    let mut st = ArmState::default();
    arm.read(&mut st);
    let q = st.q_cmd;
    let mut t_last = std::time::Instant::now();
    while arm.fault().is_none() {
        t_last = std::time::Instant::now();
        arm.write_joint_targets(&q).unwrap();
        arm.step();
    }
    let waited = t_last.elapsed();
    let f = arm.fault().unwrap();
    eprintln!("{f} after {waited:?}");
    assert!(matches!(f, FrankaError::StateTimeout { .. }), "{f:?}");
    assert!(f.is_connection_lost());
    // The default timeout is 100 ms; allow for a loaded machine.
    assert!(waited >= Duration::from_millis(100) && waited < Duration::from_millis(400), "{waited:?}");
    drop(arm);
    robot.join();
}

#[test]
fn the_arm_can_move_to_another_thread() {
    fn send<T: Send>() {}
    send::<FrankaArm>();
    send::<corridor_franka::Gripper>();
    send::<FrankaError>();
}
