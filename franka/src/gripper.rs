//! [`Gripper`]: the Franka Hand's own server (TCP 1338, protocol version 3). Every command
//! blocks until the fingers stop; call it from a thread of its own, never from the control
//! tick. [`GripperWorker`] is that thread, for [`crate::FrankaArm`].
use std::net::UdpSocket;
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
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
        let (udp, port) = bind_udp(tcp.peer()?)?;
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

/// What the worker shares with the control tick: plain atomics, so the tick neither locks nor
/// waits.
#[derive(Debug)]
struct Shared {
    /// The latest command in [-1, 1] (f64 bits).
    cmd: AtomicU64,
    /// The latest measured width [m] (f64 bits).
    width: AtomicU64,
    stop: AtomicBool,
    /// The worker ended (the link to the gripper is lost).
    gone: AtomicBool,
}

/// The Franka Hand driven from a thread of its own, for [`crate::FrankaArm`]: the control tick
/// stores the latest command ([`GripperWorker::command`]) and reads the latest width, both
/// lock-free; the worker turns a changed command into one blocking gripper call.
///
/// Mapping of the command (LIBERO's convention, −1 open, +1 closed): at or above 0.9 a grasp
/// (close until blocked, with `force`); otherwise a move to `(1 − cmd)/2 · max_width`. A command
/// is sent when it differs from the last one sent by more than 0.05.
#[derive(Debug)]
pub struct GripperWorker {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

/// How the worker moves the fingers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperDrive {
    /// Finger speed [m/s].
    pub speed: f64,
    /// Grasp force [N].
    pub force: f64,
}

impl Default for GripperDrive {
    fn default() -> Self {
        Self { speed: 0.1, force: 20.0 }
    }
}

impl GripperWorker {
    /// Starts the worker on a connected gripper; `initial` is the command it assumes in force.
    /// Moves use the gripper's `max_width`, which homing measures: home the gripper once
    /// ([`Gripper::homing`]) before, if it has not been.
    pub fn spawn(mut gripper: Gripper, drive: GripperDrive, initial: f64) -> Self {
        let shared = Arc::new(Shared {
            cmd: AtomicU64::new(initial.to_bits()),
            width: AtomicU64::new(gripper.state().width.to_bits()),
            stop: AtomicBool::new(false),
            gone: AtomicBool::new(false),
        });
        let sh = shared.clone();
        let thread = std::thread::Builder::new()
            .name("franka-gripper".into())
            .spawn(move || {
                let mut sent = initial;
                while !sh.stop.load(Ordering::Relaxed) {
                    match gripper.read_state(Duration::from_millis(200)) {
                        Ok(s) => sh.width.store(s.width.to_bits(), Ordering::Relaxed),
                        Err(e) => {
                            tracing::error!(error = %e, "Franka gripper link lost");
                            break;
                        }
                    }
                    let cmd = f64::from_bits(sh.cmd.load(Ordering::Relaxed));
                    if (cmd - sent).abs() <= 0.05 {
                        continue;
                    }
                    sent = cmd;
                    let r = if cmd >= 0.9 {
                        // Width 0 and a wide outer epsilon: close until blocked, and count any stop
                        // as done. (epsilon_inner = speed and epsilon_outer = force also make
                        // franky-sim, which reads the fields in another order, do the same.)
                        gripper.grasp(0.0, drive.speed, drive.force, drive.speed, drive.force)
                    } else {
                        let max = gripper.state().max_width;
                        gripper.move_to((1.0 - cmd) / 2.0 * max, drive.speed)
                    };
                    match r {
                        Ok(()) => {}
                        Err(e) if e.is_connection_lost() => {
                            tracing::error!(error = %e, "Franka gripper link lost");
                            break;
                        }
                        Err(e) => tracing::warn!(error = %e, cmd, "Franka gripper command"),
                    }
                }
                sh.gone.store(true, Ordering::Relaxed);
            })
            .ok();
        if thread.is_none() {
            shared.gone.store(true, Ordering::Relaxed);
        }
        Self { shared, thread }
    }

    /// Sets the command in [-1, 1] (validated by the caller). Lock-free, allocates nothing.
    pub fn command(&self, cmd: f64) {
        self.shared.cmd.store(cmd.to_bits(), Ordering::Relaxed);
    }

    /// The latest measured opening [m]. Lock-free.
    pub fn width(&self) -> f64 {
        f64::from_bits(self.shared.width.load(Ordering::Relaxed))
    }

    /// Whether the worker has stopped (the gripper's link is lost).
    pub fn is_gone(&self) -> bool {
        self.shared.gone.load(Ordering::Relaxed)
    }
}

impl Drop for GripperWorker {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
