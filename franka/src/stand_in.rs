//! A stand-in robot for tests (feature `stand-in`): a thread speaking the robot's side of the
//! protocol (version 10, libfranka's own Connect layout) on a loopback address, for what
//! franky-sim cannot show. It answers Connect, the setters, Move, StopMove and
//! AutomaticErrorRecovery, and sends a state about every millisecond (a sleeping thread, not a
//! real-time loop: its cycle is a little longer than 1 ms, and its ids count its cycles). The
//! measured position follows each command exactly.
//!
//! On request it raises one reflex (a velocity-discontinuity reflex after a number of commands
//! of a motion, as a real robot would) or falls silent (no more states, the TCP connection
//! kept open, as when the network fails).
use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use corridor_arm::ARM_DOF;

use crate::wire::{decode_joint_command, ControllerMode, ErrorFlags, Framing, MotionGeneratorMode, MoveStatus, RobotMode, RobotState, ROBOT_COMMAND_SIZE, ROBOT_STATE_SIZE};

/// Bit of `joint_motion_generator_velocity_discontinuity` in the robot's error flags.
pub const VELOCITY_DISCONTINUITY: usize = 14;

/// What the stand-in does.
#[derive(Debug, Clone, Copy)]
pub struct StandInOptions {
    /// The protocol version it answers Connect with (10 is this client's; another is refused
    /// by the client, and the stand-in then ends).
    pub version: u16,
    /// Raise a reflex after this many commands of a motion (once per stand-in).
    pub reflex_after: Option<u32>,
    /// Stop sending states after this many commands of a motion.
    pub silent_after: Option<u32>,
    /// Where it listens (port 0: any free port; a Franka's is 1337).
    pub ip: IpAddr,
    /// The TCP port (0: any free one).
    pub port: u16,
    /// Its joint positions at start.
    pub q: [f64; ARM_DOF],
}

impl Default for StandInOptions {
    fn default() -> Self {
        Self {
            version: 10,
            reflex_after: None,
            silent_after: None,
            ip: IpAddr::V4(Ipv4Addr::LOCALHOST),
            port: 0,
            q: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        }
    }
}

/// A running stand-in robot; it serves one connection and ends when the client hangs up.
#[derive(Debug)]
pub struct StandIn {
    /// The TCP port it listens on.
    pub port: u16,
    recoveries: Arc<AtomicU32>,
    reflexes: Arc<AtomicU32>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl StandIn {
    /// Starts one with `opts`.
    pub fn spawn(opts: StandInOptions) -> std::io::Result<Self> {
        let listener = TcpListener::bind((opts.ip, opts.port))?;
        let port = listener.local_addr()?.port();
        let recoveries = Arc::new(AtomicU32::new(0));
        let reflexes = Arc::new(AtomicU32::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let shared = Shared { recoveries: recoveries.clone(), reflexes: reflexes.clone(), stop: stop.clone() };
        let thread = std::thread::Builder::new().name("stand-in robot".into()).spawn(move || {
            if let Err(e) = serve(&listener, opts, &shared) {
                tracing::debug!(error = %e, "stand-in robot ended");
            }
        })?;
        Ok(Self { port, recoveries, reflexes, stop, thread: Some(thread) })
    }

    /// AutomaticErrorRecovery requests it received.
    pub fn recoveries(&self) -> u32 {
        self.recoveries.load(Ordering::SeqCst)
    }

    /// Reflexes it raised.
    pub fn reflexes(&self) -> u32 {
        self.reflexes.load(Ordering::SeqCst)
    }

    /// Waits for its thread (it ends when the client hangs up or was refused).
    pub fn join(self) {
        self.wait();
    }

    /// [`StandIn::join`], returning the reflexes raised and the recoveries received.
    pub fn wait(mut self) -> (u32, u32) {
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        (self.reflexes(), self.recoveries())
    }
}

impl Drop for StandIn {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        // Unblock a thread still waiting for its client.
        let _ = TcpStream::connect_timeout(&(IpAddr::V4(Ipv4Addr::LOCALHOST), self.port).into(), Duration::from_millis(50));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Shared {
    recoveries: Arc<AtomicU32>,
    reflexes: Arc<AtomicU32>,
    stop: Arc<AtomicBool>,
}

fn reply(tcp: &mut TcpStream, command: u32, id: u32, payload: &[u8]) -> std::io::Result<()> {
    let mut m = vec![0u8; 12 + payload.len()];
    Framing::Robot.encode_header(&mut m, command, id, payload.len());
    m[12..].copy_from_slice(payload);
    tcp.write_all(&m)
}

fn serve(listener: &TcpListener, opts: StandInOptions, sh: &Shared) -> std::io::Result<()> {
    let (mut tcp, peer) = listener.accept()?;
    if sh.stop.load(Ordering::SeqCst) {
        return Ok(());
    }
    let mut hdr = [0u8; 12];
    tcp.read_exact(&mut hdr)?;
    let h = Framing::Robot.decode_header(&hdr);
    let mut p = vec![0u8; (h.size as usize).saturating_sub(12)];
    tcp.read_exact(&mut p)?;
    let Some(b) = p.get(2..4) else { return Ok(()) };
    let udp_port = u16::from_le_bytes([b[0], b[1]]);
    // libfranka's layout: u8 status, u16 version.
    let v = opts.version.to_le_bytes();
    reply(&mut tcp, 0, h.command_id, &[u8::from(opts.version != 10), v[0], v[1]])?;
    if opts.version != 10 {
        return Ok(());
    }
    tcp.set_nonblocking(true)?;
    let udp = UdpSocket::bind((opts.ip, 0))?;
    udp.set_nonblocking(true)?;
    let to = (peer.ip(), udp_port);
    let mut s = RobotState { robot_mode: RobotMode::Idle, controller_mode: ControllerMode::Other, ..RobotState::default() };
    s.q = opts.q;
    s.q_d = s.q;
    let (mut motion, mut commands) = (0u32, 0u32);
    let mut buf = vec![0u8; 4096];
    let mut filled = 0;
    let mut out = [0u8; ROBOT_STATE_SIZE];
    while !sh.stop.load(Ordering::SeqCst) {
        match tcp.read(&mut buf[filled..]) {
            Ok(0) => return Ok(()),
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(e),
        }
        while filled >= 12 {
            let h = Framing::Robot.decode_header(&buf);
            let n = h.size as usize;
            if filled < n || n < 12 {
                break;
            }
            match h.command {
                1 => {
                    reply(&mut tcp, 1, h.command_id, &[MoveStatus::MotionStarted as u8])?;
                    motion = h.command_id;
                    commands = 0;
                    s.robot_mode = RobotMode::Move;
                    s.motion_generator_mode = MotionGeneratorMode::JointPosition;
                    s.controller_mode = ControllerMode::JointImpedance;
                }
                10 => {
                    sh.recoveries.fetch_add(1, Ordering::SeqCst);
                    s.robot_mode = RobotMode::Idle;
                    s.reflex_reason = ErrorFlags(0);
                    reply(&mut tcp, 10, h.command_id, &[0])?;
                }
                c => reply(&mut tcp, c, h.command_id, &[0])?,
            }
            buf.copy_within(n..filled, 0);
            filled -= n;
        }
        let mut cmd = [0u8; ROBOT_COMMAND_SIZE + 1];
        while let Ok(n) = udp.recv(&mut cmd) {
            let Ok((_, q_c, finished)) = decode_joint_command(&cmd[..n]) else { continue };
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
                reply(&mut tcp, 1, motion, &[MoveStatus::Success as u8])?;
                motion = 0;
            } else if Some(commands) == opts.reflex_after && sh.reflexes.load(Ordering::SeqCst) == 0 {
                sh.reflexes.fetch_add(1, Ordering::SeqCst);
                s.robot_mode = RobotMode::Reflex;
                s.motion_generator_mode = MotionGeneratorMode::Idle;
                s.controller_mode = ControllerMode::Other;
                s.reflex_reason = ErrorFlags(1 << VELOCITY_DISCONTINUITY);
                reply(&mut tcp, 1, motion, &[MoveStatus::ReflexAborted as u8])?;
                motion = 0;
            }
        }
        s.message_id += 1;
        s.encode(&mut out);
        if opts.silent_after.is_none_or(|n| commands < n) {
            let _ = udp.send_to(&out, to);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}
