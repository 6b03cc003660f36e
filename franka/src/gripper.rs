//! [`Gripper`]: the Franka Hand's own server (TCP 1338, protocol version 3). Every command
//! blocks until the fingers stop; call it from a thread of its own, never from the control
//! tick.
use std::net::UdpSocket;
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

use crate::error::FrankaError;
use crate::net::{bind_udp, wait_fd, Tcp};
use crate::wire::{
    decode_gripper_connect, encode_connect, encode_gripper_grasp, encode_gripper_move, ConnectStatus, Framing, GripperCommand, GripperState,
    GripperStatus, GRIPPER_PORT, GRIPPER_STATE_SIZE, GRIPPER_VERSION,
};

/// A connection to the Franka Hand.
#[derive(Debug)]
pub struct Gripper {
    tcp: Tcp,
    udp: UdpSocket,
    server_version: u16,
    state: GripperState,
    /// How long a command may take (homing takes about a second).
    pub command_timeout: Duration,
    rx: [u8; GRIPPER_STATE_SIZE + 1],
}

impl Gripper {
    /// Connects to the gripper on `host` (the robot's address) and reads its first state.
    pub fn connect(host: &str, timeout: Duration) -> Result<Self, FrankaError> {
        let mut tcp = Tcp::connect(host, GRIPPER_PORT, Framing::Gripper, "gripper", timeout)?;
        let (udp, port) = bind_udp()?;
        let id = tcp.request(GripperCommand::Connect as u32, &encode_connect(GRIPPER_VERSION, port), timeout)?;
        let r = tcp.wait(GripperCommand::Connect as u32, id, "gripper Connect", timeout)?;
        let (status, version) = decode_gripper_connect(r.payload())?;
        if status == ConnectStatus::IncompatibleLibraryVersion || version != GRIPPER_VERSION {
            return Err(FrankaError::incompatible("gripper", version));
        }
        let mut me = Self { tcp, udp, server_version: version, state: GripperState::default(), command_timeout: Duration::from_secs(10), rx: [0; GRIPPER_STATE_SIZE + 1] };
        me.read_state(Duration::from_secs(1))?;
        Ok(me)
    }

    /// The server's protocol version.
    pub fn server_version(&self) -> u16 {
        self.server_version
    }

    /// Drains the state socket and waits for one fresh state (as libfranka's `readOnce`).
    pub fn read_state(&mut self, timeout: Duration) -> Result<GripperState, FrankaError> {
        let deadline = Instant::now() + timeout;
        let mut got = false;
        loop {
            loop {
                match self.udp.recv_from(&mut self.rx) {
                    Ok((n, _)) => {
                        self.state = GripperState::decode(&self.rx[..n])?;
                        got = true;
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(FrankaError::Io { what: "gripper UDP receive", source: e }),
                }
            }
            if got {
                return Ok(self.state);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() || !wait_fd(self.udp.as_raw_fd(), left, false).map_err(FrankaError::io("poll gripper UDP"))? {
                self.tcp.poll()?;
                return Err(FrankaError::StateTimeout { waited: timeout, last_id: u64::from(self.state.message_id) });
            }
        }
    }

    /// The newest state read.
    pub fn state(&self) -> GripperState {
        self.state
    }

    fn command(&mut self, command: GripperCommand, payload: &[u8]) -> Result<(), FrankaError> {
        let id = self.tcp.request(command as u32, payload, self.command_timeout)?;
        let r = self.tcp.wait(command as u32, id, command.describe(), self.command_timeout)?;
        let p = r.payload();
        if p.len() < 2 {
            return Err(crate::wire::WireError::Size { what: "gripper response", expected: 2, got: r.full_len() }.into());
        }
        match GripperStatus::from_wire(u16::from_le_bytes([p[0], p[1]]))? {
            GripperStatus::Success => Ok(()),
            status => Err(FrankaError::Gripper { command, status }),
        }
    }

    /// Homing: opens fully to measure the maximum width.
    pub fn homing(&mut self) -> Result<(), FrankaError> {
        self.command(GripperCommand::Homing, &[])
    }

    /// Moves the fingers to `width` [m] at `speed` [m/s].
    pub fn move_to(&mut self, width: f64, speed: f64) -> Result<(), FrankaError> {
        self.command(GripperCommand::Move, &encode_gripper_move(width, speed))
    }

    /// Grasps: closes toward `width` [m] at `speed` [m/s] with `force` [N]; succeeds when the
    /// fingers stop within `[width - epsilon_inner, width + epsilon_outer]`. A grasp that
    /// misses is [`FrankaError::Gripper`] with `Unsuccessful` (franky-sim says `Fail`).
    pub fn grasp(&mut self, width: f64, speed: f64, force: f64, epsilon_inner: f64, epsilon_outer: f64) -> Result<(), FrankaError> {
        self.command(GripperCommand::Grasp, &encode_gripper_grasp(width, epsilon_inner, epsilon_outer, speed, force))
    }

    /// Stops the fingers. A command it interrupts may never get its own response (franky-sim
    /// does not send one); its caller then times out.
    pub fn stop(&mut self) -> Result<(), FrankaError> {
        self.command(GripperCommand::Stop, &[])
    }
}
