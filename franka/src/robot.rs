//! [`FrankaRobot`]: one connection to the robot's command port and its 1 kHz state stream,
//! the commands of the protocol, and the joint-position motion as libfranka runs it
//! (`robot_impl.cpp`, `control_loop.cpp`).
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

use corridor_arm::ARM_DOF;

use crate::error::FrankaError;
use crate::net::{bind_udp, wait_state_or_tcp, Tcp};
use crate::wire::{
    decode_robot_connect, encode_connect, encode_joint_command, encode_joint_impedance, CollisionBehavior, Command, ConnectStatus,
    ControllerMode, Framing, MotionGeneratorMode, MoveControllerMode, MoveMotionGeneratorMode, MoveRequest, MoveStatus, RecoveryStatus,
    RobotMode, RobotState, SetterStatus, StopMoveStatus, ROBOT_COMMAND_SIZE, ROBOT_PORT, ROBOT_STATE_SIZE, ROBOT_VERSION,
};

/// Timeouts and the settings sent at connection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// TCP port of the robot (1337 on every Franka).
    pub port: u16,
    /// TCP connect timeout.
    pub connect_timeout: Duration,
    /// How long a missing state is tolerated. The robot itself stops after 20 missed commands
    /// (20 ms); a simulator on a loaded machine can pause longer, so the default is 100 ms.
    pub state_timeout: Duration,
    /// How long a TCP response may take (setters, recovery, Move's first response).
    pub response_timeout: Duration,
    /// How long after `MotionStarted` the state may take to show the motion.
    pub motion_start_timeout: Duration,
    /// How long the robot may take to end a motion after `motion_generation_finished`.
    pub motion_finish_timeout: Duration,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            port: ROBOT_PORT,
            connect_timeout: Duration::from_secs(2),
            state_timeout: Duration::from_millis(100),
            response_timeout: Duration::from_secs(2),
            motion_start_timeout: Duration::from_millis(500),
            motion_finish_timeout: Duration::from_secs(1),
        }
    }
}

/// Counters of the 1 kHz exchange.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoopStats {
    /// States received and used (the newest of each wait).
    pub states: u64,
    /// Robot cycles during a motion that got no command from us: gaps in the state ids (states
    /// lost, or skipped because we were late and a newer one was waiting).
    pub missed: u64,
    /// Commands sent.
    pub commands: u64,
}

impl LoopStats {
    /// Fraction of the robot's cycles during motions that we answered.
    pub fn success_rate(&self) -> f64 {
        let total = self.commands + self.missed;
        if total == 0 {
            1.0
        } else {
            self.commands as f64 / total as f64
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    /// A Move with this id runs and its modes show in the state.
    Running(u32),
    /// `motion_generation_finished` was sent for this Move.
    Finishing(u32),
}

/// A connection to a Franka's FCI: the command channel (TCP) and the state/command exchange
/// (UDP). The robot's state datagrams are the clock: [`FrankaRobot::read_state`] waits for the
/// next one, and a command answers the newest state read.
#[derive(Debug)]
pub struct FrankaRobot {
    tcp: Tcp,
    udp: UdpSocket,
    /// Where commands go: the source of the state datagrams.
    robot_addr: Option<SocketAddr>,
    state: RobotState,
    have_state: bool,
    server_version: u16,
    phase: Phase,
    cfg: Config,
    stats: LoopStats,
    /// When the newest state arrived, and how long after its arrival the last command left.
    received_at: Instant,
    latency: Duration,
    rx: [u8; ROBOT_STATE_SIZE + 1],
    tx: [u8; ROBOT_COMMAND_SIZE],
}

impl FrankaRobot {
    /// Connects to the robot at `host`: TCP handshake (version check), then the first state.
    pub fn connect(host: &str, cfg: Config) -> Result<Self, FrankaError> {
        let mut tcp = Tcp::connect(host, cfg.port, Framing::Robot, "robot", cfg.connect_timeout)?;
        let (udp, udp_port) = bind_udp(tcp.peer()?)?;
        let id = tcp.request(Command::Connect as u32, &encode_connect(ROBOT_VERSION, udp_port), cfg.response_timeout)?;
        let r = tcp.wait(Command::Connect as u32, id, "Connect", cfg.response_timeout)?;
        let (status, version) = decode_robot_connect(r.payload())?;
        if status == ConnectStatus::IncompatibleLibraryVersion || version != ROBOT_VERSION {
            return Err(FrankaError::incompatible("robot", version));
        }
        let mut me = Self {
            tcp,
            udp,
            robot_addr: None,
            state: RobotState::default(),
            have_state: false,
            server_version: version,
            phase: Phase::Idle,
            cfg,
            stats: LoopStats::default(),
            received_at: Instant::now(),
            latency: Duration::ZERO,
            rx: [0; ROBOT_STATE_SIZE + 1],
            tx: [0; ROBOT_COMMAND_SIZE],
        };
        // libfranka waits up to 1 s for the first state.
        let first = Config { state_timeout: cfg.state_timeout.max(Duration::from_secs(1)), ..cfg };
        me.receive(first.state_timeout)?;
        tracing::info!(host, version, peer = %me.tcp.peer()?, "connected to the Franka");
        Ok(me)
    }

    /// The server's protocol version (from the handshake).
    pub fn server_version(&self) -> u16 {
        self.server_version
    }

    /// The newest state read.
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// The exchange's counters.
    pub fn stats(&self) -> LoopStats {
        self.stats
    }

    /// How long after the newest state's arrival the last command was sent: the client's
    /// share of the cycle (decoding, the caller's computation, encoding).
    pub fn last_latency(&self) -> Duration {
        self.latency
    }

    /// How long ago the newest state arrived (the one the next command answers).
    pub fn state_age(&self) -> Duration {
        self.received_at.elapsed()
    }

    /// A motion is running (started, not ended or aborted).
    pub fn in_motion(&self) -> bool {
        self.phase != Phase::Idle
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Receives the newest state that is newer than the current one (drains the socket, waits
    /// up to `timeout`). Allocates nothing.
    fn receive(&mut self, timeout: Duration) -> Result<(), FrankaError> {
        let deadline = Instant::now() + timeout;
        let last = if self.have_state { Some(self.state.message_id) } else { None };
        let mut got = false;
        loop {
            loop {
                match self.udp.recv_from(&mut self.rx) {
                    Ok((n, from)) => {
                        let arrived = Instant::now();
                        let s = RobotState::decode(&self.rx[..n])?;
                        let newer = match (got, last) {
                            (true, _) => s.message_id > self.state.message_id,
                            (false, Some(l)) => s.message_id > l,
                            (false, None) => true,
                        };
                        if newer {
                            self.state = s;
                            self.received_at = arrived;
                            self.robot_addr = Some(from);
                            got = true;
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    // A port-unreachable from an earlier send (the robot's process is gone).
                    Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
                    Err(e) => return Err(FrankaError::Io { what: "UDP receive", source: e }),
                }
            }
            if got {
                break;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let (udp_ready, tcp_ready) = if left.is_zero() {
                (false, false)
            } else {
                wait_state_or_tcp(self.udp.as_raw_fd(), self.tcp.fd(), left).map_err(FrankaError::io("poll"))?
            };
            if tcp_ready {
                // A response, or the robot hanging up (ConnectionClosed).
                self.tcp.poll()?;
            }
            if !udp_ready && Instant::now() >= deadline {
                self.tcp.poll()?;
                return Err(FrankaError::StateTimeout { waited: timeout, last_id: self.state.message_id });
            }
        }
        if let (Some(l), true) = (last, self.phase != Phase::Idle) {
            self.stats.missed += self.state.message_id.saturating_sub(l).saturating_sub(1);
        }
        self.have_state = true;
        self.stats.states += 1;
        Ok(())
    }

    /// Waits for the next state (the robot's clock tick). While a motion runs, a state that
    /// no longer shows it (a reflex, the user stop, a preemption) ends it with
    /// [`FrankaError::MotionAborted`], carrying the robot's final Move status and its reflex
    /// reason. Allocates nothing.
    pub fn read_state(&mut self) -> Result<&RobotState, FrankaError> {
        self.receive(self.cfg.state_timeout)?;
        if let Phase::Running(id) = self.phase {
            // One non-blocking read: an early final Move response, or the robot hanging up.
            self.tcp.poll()?;
            let s = &self.state;
            let running = s.robot_mode == RobotMode::Move
                && s.motion_generator_mode == MotionGeneratorMode::JointPosition
                && s.controller_mode == ControllerMode::JointImpedance;
            if !running {
                return Err(self.aborted(id));
            }
            if let Some(r) = self.tcp.take(Command::Move as u32, id) {
                self.phase = Phase::Idle;
                let status = r.payload().first().map(|&b| MoveStatus::from_wire(b)).transpose()?;
                return Err(self.abort_error(status));
            }
        }
        Ok(&self.state)
    }

    fn abort_error(&self, status: Option<MoveStatus>) -> FrankaError {
        FrankaError::MotionAborted {
            status,
            robot_mode: self.state.robot_mode,
            reflex_reason: self.state.reflex_reason,
            errors: self.state.errors,
        }
    }

    /// The motion `id` ended without our asking: collect its final response.
    fn aborted(&mut self, id: u32) -> FrankaError {
        self.phase = Phase::Idle;
        let status = match self.tcp.wait(Command::Move as u32, id, "Move", self.cfg.response_timeout) {
            Ok(r) => r.payload().first().and_then(|&b| MoveStatus::from_wire(b).ok()),
            Err(e) if e.is_connection_lost() => return e,
            Err(_) => None,
        };
        let e = self.abort_error(status);
        tracing::error!(error = %e, "Franka motion aborted");
        e
    }

    fn setter(&mut self, command: Command, payload: &[u8]) -> Result<(), FrankaError> {
        let id = self.tcp.request(command as u32, payload, self.cfg.response_timeout)?;
        let r = self.tcp.wait(command as u32, id, command.describe(), self.cfg.response_timeout)?;
        match SetterStatus::from_wire(first(r.payload())?)? {
            SetterStatus::Success => Ok(()),
            status => Err(FrankaError::SetterRejected { command, status }),
        }
    }

    /// Sets the contact/collision thresholds (send before a motion, not during one).
    pub fn set_collision_behavior(&mut self, c: &CollisionBehavior) -> Result<(), FrankaError> {
        self.setter(Command::SetCollisionBehavior, &c.encode())
    }

    /// Sets the joint impedance controller's stiffness [N m/rad] (before a motion).
    pub fn set_joint_impedance(&mut self, k_theta: &[f64; ARM_DOF]) -> Result<(), FrankaError> {
        self.setter(Command::SetJointImpedance, &encode_joint_impedance(k_theta))
    }

    /// Clears a reflex (robot mode Reflex → Idle). Never called by this crate on its own:
    /// recovery is the operator's decision.
    pub fn automatic_error_recovery(&mut self) -> Result<(), FrankaError> {
        let id = self.tcp.request(Command::AutomaticErrorRecovery as u32, &[], self.cfg.response_timeout)?;
        let r = self.tcp.wait(Command::AutomaticErrorRecovery as u32, id, "AutomaticErrorRecovery", self.cfg.response_timeout)?;
        match RecoveryStatus::from_wire(first(r.payload())?)? {
            RecoveryStatus::Success => {
                tracing::info!("Franka error recovery done");
                Ok(())
            }
            s => Err(FrankaError::RecoveryRejected(s)),
        }
    }

    /// Starts the joint-position generator under the joint impedance controller and returns
    /// the first state that shows it: the first command must answer that state with its
    /// `q_d` (the real robot checks the start pose).
    pub fn start_joint_position_motion(&mut self) -> Result<RobotState, FrankaError> {
        self.start_motion(&MoveRequest::JOINT_POSITION)
    }

    /// Sends a Move and waits until the state shows its modes. Only the joint-position
    /// generator under the joint impedance controller is driven by this crate; other requests
    /// are for tests of the robot's refusals.
    pub fn start_motion(&mut self, req: &MoveRequest) -> Result<RobotState, FrankaError> {
        if self.phase != Phase::Idle {
            return Err(FrankaError::Usage("a motion is already running"));
        }
        let id = self.tcp.request(Command::Move as u32, &req.encode(), self.cfg.response_timeout)?;
        let r = self.tcp.wait(Command::Move as u32, id, "Move", self.cfg.response_timeout)?;
        match MoveStatus::from_wire(first(r.payload())?)? {
            MoveStatus::MotionStarted => {}
            s => return Err(FrankaError::MoveRejected(s)),
        }
        let want_mg = match req.motion_generator_mode {
            MoveMotionGeneratorMode::JointPosition => MotionGeneratorMode::JointPosition,
            MoveMotionGeneratorMode::JointVelocity => MotionGeneratorMode::JointVelocity,
            MoveMotionGeneratorMode::CartesianPosition => MotionGeneratorMode::CartesianPosition,
            MoveMotionGeneratorMode::CartesianVelocity => MotionGeneratorMode::CartesianVelocity,
            MoveMotionGeneratorMode::None => MotionGeneratorMode::None,
        };
        let want_ctrl = match req.controller_mode {
            MoveControllerMode::JointImpedance => ControllerMode::JointImpedance,
            MoveControllerMode::CartesianImpedance => ControllerMode::CartesianImpedance,
            MoveControllerMode::ExternalController => ControllerMode::ExternalController,
        };
        let deadline = Instant::now() + self.cfg.motion_start_timeout;
        // No commands until the state shows the motion (libfranka does the same).
        loop {
            self.receive(self.cfg.state_timeout)?;
            let s = &self.state;
            if s.motion_generator_mode == want_mg && s.controller_mode == want_ctrl && s.robot_mode == RobotMode::Move {
                break;
            }
            self.tcp.poll()?;
            if let Some(r) = self.tcp.take(Command::Move as u32, id) {
                let status = r.payload().first().map(|&b| MoveStatus::from_wire(b)).transpose()?;
                return Err(self.abort_error(status));
            }
            if Instant::now() > deadline {
                // Leave the robot idle.
                self.phase = Phase::Running(id);
                let _ = self.stop_motion();
                return Err(FrankaError::MotionStartTimeout(self.cfg.motion_start_timeout));
            }
        }
        self.phase = Phase::Running(id);
        Ok(self.state)
    }

    /// Sends one joint-position command answering the newest state (its `message_id`), to the
    /// address the states come from. Allocates nothing.
    pub fn send_joint_command(&mut self, q_c: &[f64; ARM_DOF], finished: bool) -> Result<(), FrankaError> {
        if self.phase == Phase::Idle {
            return Err(FrankaError::Usage("no motion runs: commands are sent only during a motion"));
        }
        let Some(to) = self.robot_addr else {
            return Err(FrankaError::Usage("no state received yet"));
        };
        encode_joint_command(&mut self.tx, self.state.message_id, q_c, finished);
        match self.udp.send_to(&self.tx, to) {
            Ok(_) => {
                self.latency = self.received_at.elapsed();
                self.stats.commands += 1;
                Ok(())
            }
            // The socket buffer is full: this cycle's command is lost (the robot extrapolates);
            // the id gap counts it as missed.
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(()),
            Err(e) => Err(FrankaError::Io { what: "UDP send", source: e }),
        }
    }

    /// Ends the motion at `q_c` as libfranka does: sends `q_c` with
    /// `motion_generation_finished` on every state until the generator stops, then reads the
    /// final Move response (`Success` expected). `q_c` should be where the commanded trajectory
    /// is at rest (the last command repeated).
    pub fn finish_motion(&mut self, q_c: &[f64; ARM_DOF]) -> Result<(), FrankaError> {
        let id = match self.phase {
            Phase::Running(id) | Phase::Finishing(id) => id,
            Phase::Idle => return Err(FrankaError::Usage("no motion runs")),
        };
        self.phase = Phase::Finishing(id);
        let deadline = Instant::now() + self.cfg.motion_finish_timeout;
        loop {
            self.send_joint_command(q_c, true)?;
            self.receive(self.cfg.state_timeout)?;
            if matches!(self.state.motion_generator_mode, MotionGeneratorMode::Idle | MotionGeneratorMode::None) {
                break;
            }
            if Instant::now() > deadline {
                self.phase = Phase::Running(id);
                return Err(FrankaError::MotionFinishTimeout(self.cfg.motion_finish_timeout));
            }
        }
        self.phase = Phase::Idle;
        let r = self.tcp.wait(Command::Move as u32, id, "Move", self.cfg.response_timeout)?;
        match MoveStatus::from_wire(first(r.payload())?)? {
            MoveStatus::Success => Ok(()),
            s => Err(self.abort_error(Some(s))),
        }
    }

    /// Stops the running motion (StopMove), then collects the Move's final response
    /// (`Preempted`). The robot holds its position.
    pub fn stop_motion(&mut self) -> Result<(), FrankaError> {
        let id = match self.phase {
            Phase::Running(id) | Phase::Finishing(id) => id,
            Phase::Idle => return Err(FrankaError::Usage("no motion runs")),
        };
        self.phase = Phase::Idle;
        let sid = self.tcp.request(Command::StopMove as u32, &[], self.cfg.response_timeout)?;
        let r = self.tcp.wait(Command::StopMove as u32, sid, "StopMove", self.cfg.response_timeout)?;
        match StopMoveStatus::from_wire(first(r.payload())?)? {
            StopMoveStatus::Success => {}
            s => return Err(FrankaError::StopRejected(s)),
        }
        // The Move's own end (Preempted); not every server sends it at once.
        let _ = self.tcp.wait(Command::Move as u32, id, "Move", self.cfg.response_timeout);
        Ok(())
    }
}

fn first(p: &[u8]) -> Result<u8, FrankaError> {
    p.first().copied().ok_or(FrankaError::Wire(crate::wire::WireError::Size { what: "response status", expected: 1, got: 0 }))
}
