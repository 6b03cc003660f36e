//! The crate's errors: one enum, every robot status a typed value.
use std::time::Duration;

use crate::wire::{
    Command, ErrorFlags, GripperCommand, GripperStatus, MoveStatus, RecoveryStatus, RobotMode, SetterStatus, StopMoveStatus, WireError,
    GRIPPER_VERSION, ROBOT_VERSION,
};

/// What went wrong talking to a Franka robot or gripper.
#[derive(Debug, thiserror::Error)]
pub enum FrankaError {
    /// The host name did not resolve or the TCP connection failed.
    #[error("cannot connect to {host}:{port}: {source}")]
    Connect {
        /// Host as given.
        host: String,
        /// TCP port.
        port: u16,
        /// Why.
        source: std::io::Error,
    },
    /// A socket call failed.
    #[error("{what}: {source}")]
    Io {
        /// Which operation.
        what: &'static str,
        /// Why.
        source: std::io::Error,
    },
    /// The server speaks another protocol version.
    #[error("the {server} speaks protocol version {server_version}, this client speaks version {client_version} (libfranka {libfranka})")]
    IncompatibleVersion {
        /// "robot" or "gripper".
        server: &'static str,
        /// The server's version.
        server_version: u16,
        /// Ours ([`ROBOT_VERSION`] or [`GRIPPER_VERSION`]).
        client_version: u16,
        /// The libfranka releases that speak our version.
        libfranka: &'static str,
    },
    /// Bytes that are not this protocol.
    #[error("protocol error: {0}")]
    Wire(#[from] WireError),
    /// The server closed the TCP connection (it stopped or restarted).
    #[error("the {server} closed the connection")]
    ConnectionClosed {
        /// "robot" or "gripper".
        server: &'static str,
    },
    /// No state arrived within the timeout: the robot stopped sending (it stopped, the network
    /// failed, or it was restarted).
    #[error("no robot state for {waited:?} (last state id {last_id})")]
    StateTimeout {
        /// How long we waited.
        waited: Duration,
        /// The id of the last state received.
        last_id: u64,
    },
    /// A TCP response did not arrive within the timeout.
    #[error("no response to {command} within {waited:?}")]
    ResponseTimeout {
        /// The request.
        command: &'static str,
        /// How long we waited.
        waited: Duration,
    },
    /// The robot refused a Move (first response other than `MotionStarted`).
    #[error("the robot refused the motion: {0}")]
    MoveRejected(MoveStatus),
    /// A motion ended other than as commanded: a reflex, the user stop, a preemption. `status`
    /// is the robot's final Move response when it came; `reflex_reason` says why (libfranka's
    /// error names).
    #[error("the motion was aborted (robot mode {robot_mode}, Move status {}, reflex reason: {reflex_reason}, errors: {errors})", status.map_or("none", |s| s.describe()))]
    MotionAborted {
        /// Final Move response, if it came.
        status: Option<MoveStatus>,
        /// Robot mode in the last state.
        robot_mode: RobotMode,
        /// Errors that ended the motion.
        reflex_reason: ErrorFlags,
        /// Errors active in the last state.
        errors: ErrorFlags,
    },
    /// The motion did not start: the state did not switch to the joint-position generator
    /// within the timeout after `MotionStarted`.
    #[error("the robot acknowledged the motion but did not start it within {0:?}")]
    MotionStartTimeout(Duration),
    /// The robot did not end the motion after `motion_generation_finished` within the timeout.
    #[error("the robot did not finish the motion within {0:?}")]
    MotionFinishTimeout(Duration),
    /// StopMove was refused.
    #[error("StopMove refused: {0}")]
    StopRejected(StopMoveStatus),
    /// AutomaticErrorRecovery was refused.
    #[error("automatic error recovery refused: {0}")]
    RecoveryRejected(RecoveryStatus),
    /// A setter was refused.
    #[error("{command} refused: {status}")]
    SetterRejected {
        /// Which setter.
        command: Command,
        /// Why.
        status: SetterStatus,
    },
    /// A gripper command failed (`Fail`, `Aborted`) or did not reach its goal (`Unsuccessful`).
    #[error("gripper {command} {status}")]
    Gripper {
        /// Which command.
        command: GripperCommand,
        /// How it ended.
        status: GripperStatus,
    },
    /// A call that needs a running motion was made without one, or the reverse.
    #[error("{0}")]
    Usage(&'static str),
    /// A target outside the arm's limits or not finite.
    #[error("invalid command: {0}")]
    InvalidCommand(#[from] corridor_arm::CommandError),
    /// The robot is in an error state: call `recover` (after fixing the cause).
    #[error("the robot is in an error state (mode {robot_mode}, errors: {errors}); recover explicitly (FrankaArm::recover or FrankaRobot::automatic_error_recovery)")]
    Faulted {
        /// Robot mode.
        robot_mode: RobotMode,
        /// Active errors.
        errors: ErrorFlags,
    },
}

impl FrankaError {
    pub(crate) fn io(what: &'static str) -> impl FnOnce(std::io::Error) -> Self {
        move |source| Self::Io { what, source }
    }

    pub(crate) fn incompatible(server: &'static str, server_version: u16) -> Self {
        let (client_version, libfranka) =
            if server == "robot" { (ROBOT_VERSION, "0.18.0 to 0.21.x") } else { (GRIPPER_VERSION, "0.18.0 to 0.21.x, among others") };
        Self::IncompatibleVersion { server, server_version, client_version, libfranka }
    }

    /// Whether the link to the robot is gone (reconnect), as opposed to an error the robot
    /// reported (recover).
    pub fn is_connection_lost(&self) -> bool {
        matches!(self, Self::ConnectionClosed { .. } | Self::StateTimeout { .. } | Self::Io { .. } | Self::ResponseTimeout { .. })
    }
}
