//! What franky-sim cannot show, against a stand-in robot (a thread speaking the v10 protocol
//! with libfranka's own Connect layout): a reflex reported in the state surfaces as a typed
//! error with its reason and nothing recovers until `recover` is called; states that stop
//! coming while the connection stays open are an error after the state timeout; a robot of
//! another protocol version is refused with both versions named; and the control tick (read,
//! write, step) allocates nothing.
#![allow(clippy::unwrap_used)]

use std::io::{Read, Write};
use std::net::{TcpListener, UdpSocket};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use corridor_arm::{ArmState, Robot};
use corridor_franka::wire::{
    decode_joint_command, ControllerMode, ErrorFlags, Framing, MotionGeneratorMode, RobotMode, RobotState, ROBOT_COMMAND_SIZE, ROBOT_STATE_SIZE,
};
use corridor_franka::{ArmConfig, Config, FrankaArm, FrankaError, MoveStatus};

#[global_allocator]
static A: corridor_testkit::CountingAlloc = corridor_testkit::CountingAlloc::new();

/// Bit of `joint_motion_generator_velocity_discontinuity`.
const VELOCITY_DISCONTINUITY: usize = 14;

struct StandIn {
    port: u16,
    /// AutomaticErrorRecovery requests seen.
    recoveries: Arc<AtomicU32>,
    thread: JoinHandle<()>,
}

/// A stand-in robot on 127.0.0.1: answers Connect (with `version`), the setters, Move, StopMove
/// and AutomaticErrorRecovery, and sends a state every millisecond. After `reflex_after`
/// commands of a motion it raises a velocity-discontinuity reflex, as a real robot would.
fn stand_in(version: u16, reflex_after: Option<u32>) -> StandIn {
    stand_in_with(version, reflex_after, None)
}

/// The same, falling silent (no more states, the TCP connection kept open, as when the network
/// fails) after `silent_after` commands of a motion.
fn stand_in_with(version: u16, reflex_after: Option<u32>, silent_after: Option<u32>) -> StandIn {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let recoveries = Arc::new(AtomicU32::new(0));
    let rec = recoveries.clone();
    let thread = std::thread::spawn(move || {
        let (mut tcp, peer) = listener.accept().unwrap();
        let mut hdr = [0u8; 12];
        tcp.read_exact(&mut hdr).unwrap();
        let h = Framing::Robot.decode_header(&hdr);
        let mut p = vec![0u8; h.size as usize - 12];
        tcp.read_exact(&mut p).unwrap();
        let udp_port = u16::from_le_bytes([p[2], p[3]]);
        let reply = |tcp: &mut std::net::TcpStream, command: u32, id: u32, payload: &[u8]| {
            let mut m = vec![0u8; 12 + payload.len()];
            Framing::Robot.encode_header(&mut m, command, id, payload.len());
            m[12..].copy_from_slice(payload);
            tcp.write_all(&m).unwrap();
        };
        // libfranka's layout: u8 status, u16 version.
        let v = version.to_le_bytes();
        reply(&mut tcp, 0, h.command_id, &[u8::from(version != 10), v[0], v[1]]);
        if version != 10 {
            return;
        }
        tcp.set_nonblocking(true).unwrap();
        let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
        udp.set_nonblocking(true).unwrap();
        let to = (peer.ip(), udp_port);
        let mut s = RobotState { robot_mode: RobotMode::Idle, controller_mode: ControllerMode::Other, ..RobotState::default() };
        s.q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
        s.q_d = s.q;
        let (mut motion, mut commands) = (0u32, 0u32);
        let mut buf = vec![0u8; 4096];
        let mut filled = 0;
        let mut out = [0u8; ROBOT_STATE_SIZE];
        loop {
            match tcp.read(&mut buf[filled..]) {
                Ok(0) => return,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(_) => return,
            }
            while filled >= 12 {
                let h = Framing::Robot.decode_header(&buf);
                let n = h.size as usize;
                if filled < n {
                    break;
                }
                match h.command {
                    1 => {
                        reply(&mut tcp, 1, h.command_id, &[MoveStatus::MotionStarted as u8]);
                        motion = h.command_id;
                        commands = 0;
                        s.robot_mode = RobotMode::Move;
                        s.motion_generator_mode = MotionGeneratorMode::JointPosition;
                        s.controller_mode = ControllerMode::JointImpedance;
                    }
                    10 => {
                        rec.fetch_add(1, Ordering::SeqCst);
                        s.robot_mode = RobotMode::Idle;
                        s.reflex_reason = ErrorFlags(0);
                        reply(&mut tcp, 10, h.command_id, &[0]);
                    }
                    c => reply(&mut tcp, c, h.command_id, &[0]),
                }
                buf.copy_within(n..filled, 0);
                filled -= n;
            }
            let mut cmd = [0u8; ROBOT_COMMAND_SIZE + 1];
            while let Ok(n) = udp.recv(&mut cmd) {
                let (_, q_c, finished) = decode_joint_command(&cmd[..n]).unwrap();
                if motion == 0 {
                    continue;
                }
                commands += 1;
                s.q_d = q_c;
                s.q = q_c;
                if finished {
                    s.robot_mode = RobotMode::Idle;
                    s.motion_generator_mode = MotionGeneratorMode::Idle;
                    s.controller_mode = ControllerMode::Other;
                    reply(&mut tcp, 1, motion, &[MoveStatus::Success as u8]);
                    motion = 0;
                } else if Some(commands) == reflex_after {
                    s.robot_mode = RobotMode::Reflex;
                    s.motion_generator_mode = MotionGeneratorMode::Idle;
                    s.controller_mode = ControllerMode::Other;
                    s.reflex_reason = ErrorFlags(1 << VELOCITY_DISCONTINUITY);
                    reply(&mut tcp, 1, motion, &[MoveStatus::ReflexAborted as u8]);
                    motion = 0;
                }
            }
            s.message_id += 1;
            s.encode(&mut out);
            if silent_after.is_none_or(|n| commands < n) {
                let _ = udp.send_to(&out, to);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    });
    StandIn { port, recoveries, thread }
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
    assert_eq!(robot.recoveries.load(Ordering::SeqCst), 0, "no automatic recovery");
    assert_eq!(arm.robot_state().robot_mode, RobotMode::Reflex);
    arm.recover().unwrap();
    assert_eq!(robot.recoveries.load(Ordering::SeqCst), 1);
    assert!(arm.fault().is_none());
    arm.write_joint_targets(&q).unwrap();
    arm.step();
    assert_eq!(arm.robot_state().robot_mode, RobotMode::Move);
    drop(arm);
    robot.thread.join().unwrap();
}

#[test]
fn another_protocol_version_is_refused_naming_both() {
    let robot = stand_in(9, None);
    let e = FrankaArm::connect("127.0.0.1", cfg(robot.port)).unwrap_err();
    let msg = e.to_string();
    eprintln!("{msg}");
    assert!(matches!(e, FrankaError::IncompatibleVersion { server_version: 9, client_version: 10, .. }), "{e:?}");
    assert!(msg.contains("version 9") && msg.contains("version 10"), "{msg}");
    robot.thread.join().unwrap();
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
    robot.thread.join().unwrap();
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
    robot.thread.join().unwrap();
}

#[test]
fn the_arm_can_move_to_another_thread() {
    fn send<T: Send>() {}
    send::<FrankaArm>();
    send::<corridor_franka::Gripper>();
    send::<FrankaError>();
}
