//! The bytes on the wire: libfranka's research-interface structs (robot server version 10,
//! gripper server version 3), encoded and decoded field by field in little-endian.
//!
//! libfranka `memcpy`s `#pragma pack(1)` structs; here every message is a byte array with the
//! offsets of its fields in a table ([`ROBOT_STATE_LAYOUT`], [`ROBOT_COMMAND_LAYOUT`], …). A
//! compile-time check proves each table contiguous and its total equal to the size the
//! protocol fixes, and `tests/wire.rs` pins the offsets we read. No `unsafe`, no padding to get
//! wrong, and the same bytes on any host.
//!
//! Enums of the Move *request* and of the *state* are numbered differently (the state's motion
//! generator mode has `Idle = 0`, the request's `JointPosition = 0`); they are separate types.
use corridor_arm::ARM_DOF;

/// Robot server version this client speaks (libfranka 0.18 to 0.21).
pub const ROBOT_VERSION: u16 = 10;
/// Gripper server version this client speaks.
pub const GRIPPER_VERSION: u16 = 3;
/// The robot's TCP command port.
pub const ROBOT_PORT: u16 = 1337;
/// The gripper's TCP command port (on the robot's host).
pub const GRIPPER_PORT: u16 = 1338;

/// Robot TCP header: `command: u32, command_id: u32, size: u32` (size counts the header).
pub const ROBOT_HEADER_SIZE: usize = 12;
/// Gripper TCP header: `command: u16, command_id: u32, size: u32`.
pub const GRIPPER_HEADER_SIZE: usize = 10;
/// Connect request payload: `version: u16, udp_port: u16`.
pub const CONNECT_REQUEST_SIZE: usize = 4;
/// The robot's Connect response payload as libfranka reads it: `status: u8, version: u16`.
pub const ROBOT_CONNECT_RESPONSE_SIZE: usize = 3;
/// Move request payload.
pub const MOVE_REQUEST_SIZE: usize = 113;
/// SetCollisionBehavior request payload: 4 × 7 + 4 × 6 f64.
pub const COLLISION_BEHAVIOR_SIZE: usize = 416;
/// SetJointImpedance request payload: 7 f64.
pub const JOINT_IMPEDANCE_SIZE: usize = 56;
/// RobotState datagram (robot → client, every millisecond).
pub const ROBOT_STATE_SIZE: usize = 1377;
/// RobotCommand datagram (client → robot, one per state while a motion runs).
pub const ROBOT_COMMAND_SIZE: usize = 371;
/// Gripper Move request payload: `width, speed` f64.
pub const GRIPPER_MOVE_SIZE: usize = 16;
/// Gripper Grasp request payload: `width, epsilon_inner, epsilon_outer, speed, force` f64.
pub const GRIPPER_GRASP_SIZE: usize = 40;
/// GripperState datagram.
pub const GRIPPER_STATE_SIZE: usize = 23;
/// Number of error flags in `errors` / `reflex_reason`.
pub const ERROR_COUNT: usize = 41;

/// A field of a wire struct: its name (libfranka's), offset and size in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// libfranka's field name.
    pub name: &'static str,
    /// Byte offset in the message.
    pub offset: usize,
    /// Size in bytes.
    pub size: usize,
}

const fn f(name: &'static str, offset: usize, size: usize) -> Field {
    Field { name, offset, size }
}

/// The end of a layout if it is contiguous from offset 0 (each field starts where the
/// previous one ends), else `usize::MAX`: what the compile-time checks below compare.
pub const fn contiguous_end(layout: &[Field]) -> usize {
    let mut end = 0;
    let mut i = 0;
    while i < layout.len() {
        if layout[i].offset != end {
            return usize::MAX;
        }
        end += layout[i].size;
        i += 1;
    }
    end
}

/// The offset of the field `name` in `layout` (panics at compile time in const contexts when
/// the name is missing, so the offsets used by the decoder cannot drift from the table).
pub const fn offset_of(layout: &[Field], name: &str) -> usize {
    let mut i = 0;
    while i < layout.len() {
        if str_eq(layout[i].name, name) {
            return layout[i].offset;
        }
        i += 1;
    }
    panic!("no such field")
}

const fn str_eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

const F32: usize = 4;
const F64: usize = 8;

/// `research_interface::robot::RobotState` of version 10 (every float f32, matrices 4×4
/// column-major).
pub const ROBOT_STATE_LAYOUT: [Field; 48] = [
    f("message_id", 0, 8),
    f("O_T_EE", 8, 16 * F32),
    f("O_T_EE_d", 72, 16 * F32),
    f("F_T_EE", 136, 16 * F32),
    f("EE_T_K", 200, 16 * F32),
    f("F_T_NE", 264, 16 * F32),
    f("NE_T_EE", 328, 16 * F32),
    f("m_ee", 392, F32),
    f("I_ee", 396, 9 * F32),
    f("F_x_Cee", 432, 3 * F32),
    f("m_load", 444, F32),
    f("I_load", 448, 9 * F32),
    f("F_x_Cload", 484, 3 * F32),
    f("elbow", 496, 2 * F32),
    f("elbow_d", 504, 2 * F32),
    f("tau_J", 512, 7 * F32),
    f("tau_J_d", 540, 7 * F32),
    f("dtau_J", 568, 7 * F32),
    f("q", 596, 7 * F32),
    f("q_d", 624, 7 * F32),
    f("dq", 652, 7 * F32),
    f("dq_d", 680, 7 * F32),
    f("ddq_d", 708, 7 * F32),
    f("joint_contact", 736, 7 * F32),
    f("cartesian_contact", 764, 6 * F32),
    f("joint_collision", 788, 7 * F32),
    f("cartesian_collision", 816, 6 * F32),
    f("tau_ext_hat_filtered", 840, 7 * F32),
    f("O_F_ext_hat_K", 868, 6 * F32),
    f("K_F_ext_hat_K", 892, 6 * F32),
    f("O_dP_EE_d", 916, 6 * F32),
    f("O_ddP_O", 940, 3 * F32),
    f("elbow_c", 952, 2 * F32),
    f("delbow_c", 960, 2 * F32),
    f("ddelbow_c", 968, 2 * F32),
    f("O_T_EE_c", 976, 16 * F32),
    f("O_dP_EE_c", 1040, 6 * F32),
    f("O_ddP_EE_c", 1064, 6 * F32),
    f("theta", 1088, 7 * F32),
    f("dtheta", 1116, 7 * F32),
    f("accelerometer_top", 1144, 18 * F32),
    f("accelerometer_bottom", 1216, 18 * F32),
    f("motion_generator_mode", 1288, 1),
    f("controller_mode", 1289, 1),
    f("errors", 1290, ERROR_COUNT),
    f("reflex_reason", 1331, ERROR_COUNT),
    f("robot_mode", 1372, 1),
    f("control_command_success_rate", 1373, F32),
];

/// `research_interface::robot::RobotCommand`: `MotionGeneratorCommand` then
/// `ControllerCommand` (every float f64).
pub const ROBOT_COMMAND_LAYOUT: [Field; 10] = [
    f("message_id", 0, 8),
    f("q_c", 8, 7 * F64),
    f("dq_c", 64, 7 * F64),
    f("O_T_EE_c", 120, 16 * F64),
    f("O_dP_EE_c", 248, 6 * F64),
    f("elbow_c", 296, 2 * F64),
    f("valid_elbow", 312, 1),
    f("motion_generation_finished", 313, 1),
    f("tau_J_d", 314, 7 * F64),
    f("torque_command_finished", 370, 1),
];

/// `Move::Request`.
pub const MOVE_REQUEST_LAYOUT: [Field; 6] = [
    f("controller_mode", 0, 4),
    f("motion_generator_mode", 4, 4),
    f("maximum_path_deviation", 8, 3 * F64),
    f("maximum_goal_pose_deviation", 32, 3 * F64),
    f("use_async_motion_generator", 56, 1),
    f("maximum_velocity", 57, 7 * F64),
];

/// `SetCollisionBehavior::Request`.
pub const COLLISION_BEHAVIOR_LAYOUT: [Field; 8] = [
    f("lower_torque_thresholds_acceleration", 0, 7 * F64),
    f("upper_torque_thresholds_acceleration", 56, 7 * F64),
    f("lower_torque_thresholds_nominal", 112, 7 * F64),
    f("upper_torque_thresholds_nominal", 168, 7 * F64),
    f("lower_force_thresholds_acceleration", 224, 6 * F64),
    f("upper_force_thresholds_acceleration", 272, 6 * F64),
    f("lower_force_thresholds_nominal", 320, 6 * F64),
    f("upper_force_thresholds_nominal", 368, 6 * F64),
];

/// `research_interface::gripper::GripperState`.
pub const GRIPPER_STATE_LAYOUT: [Field; 5] =
    [f("message_id", 0, 4), f("width", 4, F64), f("max_width", 12, F64), f("is_grasped", 20, 1), f("temperature", 21, 2)];

/// Gripper `Grasp::Request`, in wire order (the epsilons come before speed and force).
pub const GRIPPER_GRASP_LAYOUT: [Field; 5] =
    [f("width", 0, F64), f("epsilon_inner", 8, F64), f("epsilon_outer", 16, F64), f("speed", 24, F64), f("force", 32, F64)];

const _: () = assert!(contiguous_end(&ROBOT_STATE_LAYOUT) == ROBOT_STATE_SIZE);
const _: () = assert!(contiguous_end(&ROBOT_COMMAND_LAYOUT) == ROBOT_COMMAND_SIZE);
const _: () = assert!(contiguous_end(&MOVE_REQUEST_LAYOUT) == MOVE_REQUEST_SIZE);
const _: () = assert!(contiguous_end(&COLLISION_BEHAVIOR_LAYOUT) == COLLISION_BEHAVIOR_SIZE);
const _: () = assert!(contiguous_end(&GRIPPER_STATE_LAYOUT) == GRIPPER_STATE_SIZE);
const _: () = assert!(contiguous_end(&GRIPPER_GRASP_LAYOUT) == GRIPPER_GRASP_SIZE);
const _: () = assert!(JOINT_IMPEDANCE_SIZE == ARM_DOF * F64);
const _: () = assert!(GRIPPER_MOVE_SIZE == 2 * F64);

// The offsets the decoder and encoder use, taken from the tables (a typo in a name fails the
// build).
mod at {
    use super::{offset_of, GRIPPER_STATE_LAYOUT as G, ROBOT_COMMAND_LAYOUT as C, ROBOT_STATE_LAYOUT as S};
    pub const S_ID: usize = offset_of(&S, "message_id");
    pub const S_O_T_EE: usize = offset_of(&S, "O_T_EE");
    pub const S_O_T_EE_D: usize = offset_of(&S, "O_T_EE_d");
    pub const S_ELBOW: usize = offset_of(&S, "elbow");
    pub const S_TAU_J: usize = offset_of(&S, "tau_J");
    pub const S_Q: usize = offset_of(&S, "q");
    pub const S_Q_D: usize = offset_of(&S, "q_d");
    pub const S_DQ: usize = offset_of(&S, "dq");
    pub const S_DQ_D: usize = offset_of(&S, "dq_d");
    pub const S_DDQ_D: usize = offset_of(&S, "ddq_d");
    pub const S_TAU_EXT: usize = offset_of(&S, "tau_ext_hat_filtered");
    pub const S_O_F_EXT: usize = offset_of(&S, "O_F_ext_hat_K");
    pub const S_MG: usize = offset_of(&S, "motion_generator_mode");
    pub const S_CTRL: usize = offset_of(&S, "controller_mode");
    pub const S_ERRORS: usize = offset_of(&S, "errors");
    pub const S_REFLEX: usize = offset_of(&S, "reflex_reason");
    pub const S_MODE: usize = offset_of(&S, "robot_mode");
    pub const S_RATE: usize = offset_of(&S, "control_command_success_rate");
    pub const C_ID: usize = offset_of(&C, "message_id");
    pub const C_Q_C: usize = offset_of(&C, "q_c");
    pub const C_FINISHED: usize = offset_of(&C, "motion_generation_finished");
    pub const G_ID: usize = offset_of(&G, "message_id");
    pub const G_WIDTH: usize = offset_of(&G, "width");
    pub const G_MAX_WIDTH: usize = offset_of(&G, "max_width");
    pub const G_GRASPED: usize = offset_of(&G, "is_grasped");
    pub const G_TEMP: usize = offset_of(&G, "temperature");
}

// ------------------------------------------------------------------------------------------------
// Errors of decoding

/// Bytes that are not a valid message of this protocol version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// A datagram or payload of the wrong size.
    #[error("{what}: {got} bytes, the protocol's size is {expected}")]
    Size {
        /// Which message.
        what: &'static str,
        /// Size the protocol fixes.
        expected: usize,
        /// Size received.
        got: usize,
    },
    /// An enum or status field outside its known values.
    #[error("{what}: unknown value {value}")]
    UnknownValue {
        /// Which field.
        what: &'static str,
        /// Value received.
        value: u32,
    },
    /// A TCP header whose size is smaller than the header or larger than this client accepts.
    #[error("TCP message of {size} bytes (header {header}, at most {max} accepted)")]
    BadMessageSize {
        /// Size field of the header.
        size: u32,
        /// Header size.
        header: usize,
        /// Largest message this client buffers.
        max: usize,
    },
}

// ------------------------------------------------------------------------------------------------
// Enums and statuses

macro_rules! wire_enum {
    ($(#[$m:meta])* $name:ident : $repr:ty, $what:literal { $($(#[$vm:meta])* $v:ident = $n:literal => $text:literal,)+ }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr($repr)]
        pub enum $name {
            $($(#[$vm])* $v = $n,)+
        }
        impl $name {
            /// Every value, in wire order.
            pub const ALL: &'static [Self] = &[$(Self::$v,)+];
            /// The value from its wire number.
            pub const fn from_wire(v: $repr) -> Result<Self, WireError> {
                match v {
                    $($n => Ok(Self::$v),)+
                    _ => Err(WireError::UnknownValue { what: $what, value: v as u32 }),
                }
            }
            /// What the value means, one short phrase (libfranka's wording where it has one).
            pub const fn describe(self) -> &'static str {
                match self { $(Self::$v => $text,)+ }
            }
        }
        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.describe())
            }
        }
    };
}

wire_enum! {
    /// Robot TCP commands.
    Command: u32, "command" {
        /// Handshake.
        Connect = 0 => "Connect",
        /// Start a motion.
        Move = 1 => "Move",
        /// Stop the running motion.
        StopMove = 2 => "StopMove",
        /// Contact/collision thresholds.
        SetCollisionBehavior = 3 => "SetCollisionBehavior",
        /// Joint impedance stiffness.
        SetJointImpedance = 4 => "SetJointImpedance",
        /// Cartesian impedance stiffness (not used here).
        SetCartesianImpedance = 5 => "SetCartesianImpedance",
        /// Guiding mode (not used here).
        SetGuidingMode = 6 => "SetGuidingMode",
        /// Stiffness frame (not used here).
        SetEEToK = 7 => "SetEEToK",
        /// End-effector frame (not used here).
        SetNEToEE = 8 => "SetNEToEE",
        /// Payload (not used here).
        SetLoad = 9 => "SetLoad",
        /// Clear a reflex.
        AutomaticErrorRecovery = 10 => "AutomaticErrorRecovery",
        /// The robot's URDF (not used here).
        GetRobotModel = 11 => "GetRobotModel",
    }
}

wire_enum! {
    /// Status of the robot's Connect response.
    ConnectStatus: u8, "Connect status" {
        /// Accepted.
        Success = 0 => "success",
        /// The robot speaks another protocol version.
        IncompatibleLibraryVersion = 1 => "incompatible library version",
    }
}

wire_enum! {
    /// Status of a Move response (a Move gets two: `MotionStarted`, then how it ended).
    MoveStatus: u8, "Move status" {
        /// The motion finished as commanded.
        Success = 0 => "success",
        /// The motion started (first response).
        MotionStarted = 1 => "motion started",
        /// Replaced by another motion or stopped by StopMove.
        Preempted = 2 => "preempted",
        /// Preempted by an activated safety function.
        PreemptedDueToActivatedSafetyFunctions = 3 => "preempted due to activated safety functions",
        /// Refused: a safety function is active.
        CommandRejectedDueToActivatedSafetyFunctions = 4 => "rejected due to activated safety functions",
        /// Refused: not possible in the robot's current mode.
        CommandNotPossibleRejected = 5 => "command not possible in the current mode",
        /// Refused: the start pose is singular.
        StartAtSingularPoseRejected = 6 => "cannot start at a singular pose",
        /// Refused: an argument is out of range (libfranka: maximum path deviation).
        InvalidArgumentRejected = 7 => "invalid argument (maximum path deviation out of range)",
        /// Ended by a reflex (see the state's reflex_reason).
        ReflexAborted = 8 => "aborted by a reflex",
        /// Ended by the user stop.
        EmergencyAborted = 9 => "aborted by the user stop",
        /// Ended by an invalid command.
        InputErrorAborted = 10 => "aborted: invalid input",
        /// Ended for another reason.
        Aborted = 11 => "aborted",
    }
}

wire_enum! {
    /// Status of a StopMove response.
    StopMoveStatus: u8, "StopMove status" {
        /// Stopped.
        Success = 0 => "success",
        /// Not possible in the current mode.
        CommandNotPossibleRejected = 1 => "command not possible in the current mode",
        /// A safety function is active.
        CommandRejectedDueToActivatedSafetyFunctions = 2 => "rejected due to activated safety functions",
        /// User stop.
        EmergencyAborted = 3 => "aborted by the user stop",
        /// Reflex.
        ReflexAborted = 4 => "aborted by a reflex",
        /// Other.
        Aborted = 5 => "aborted",
    }
}

wire_enum! {
    /// Status of an AutomaticErrorRecovery response.
    RecoveryStatus: u8, "AutomaticErrorRecovery status" {
        /// Recovered.
        Success = 0 => "success",
        /// Not possible in the current mode.
        CommandNotPossibleRejected = 1 => "command not possible in the current mode",
        /// A safety function is active.
        CommandRejectedDueToActivatedSafetyFunctions = 2 => "rejected due to activated safety functions",
        /// The error needs manual recovery (at the robot).
        ManualErrorRecoveryRequiredRejected = 3 => "manual error recovery required",
        /// A reflex during recovery.
        ReflexAborted = 4 => "aborted by a reflex",
        /// User stop.
        EmergencyAborted = 5 => "aborted by the user stop (release it first)",
        /// Other.
        Aborted = 6 => "aborted",
    }
}

wire_enum! {
    /// Status of the setters (SetCollisionBehavior, SetJointImpedance, …).
    SetterStatus: u8, "setter status" {
        /// Applied.
        Success = 0 => "success",
        /// Not possible in the current mode (e.g. while a motion runs).
        CommandNotPossibleRejected = 1 => "command not possible in the current mode",
        /// An argument is out of range.
        InvalidArgumentRejected = 2 => "invalid argument",
        /// A safety function is active.
        CommandRejectedDueToActivatedSafetyFunctions = 3 => "rejected due to activated safety functions",
    }
}

wire_enum! {
    /// Controller of a Move request.
    MoveControllerMode: u32, "Move controller mode" {
        /// The robot's joint impedance controller.
        JointImpedance = 0 => "joint impedance",
        /// The robot's Cartesian impedance controller.
        CartesianImpedance = 1 => "Cartesian impedance",
        /// Torques from the client.
        ExternalController = 2 => "external controller",
    }
}

wire_enum! {
    /// Motion generator of a Move request (0-based, unlike the state's).
    MoveMotionGeneratorMode: u32, "Move motion generator mode" {
        /// Joint positions from the client.
        JointPosition = 0 => "joint position",
        /// Joint velocities from the client.
        JointVelocity = 1 => "joint velocity",
        /// Cartesian pose from the client.
        CartesianPosition = 2 => "Cartesian position",
        /// Cartesian velocity from the client.
        CartesianVelocity = 3 => "Cartesian velocity",
        /// No motion generator (torque control only).
        None = 4 => "none",
    }
}

wire_enum! {
    /// The state's motion generator mode.
    MotionGeneratorMode: u8, "state motion_generator_mode" {
        /// No motion runs.
        Idle = 0 => "idle",
        /// Joint positions.
        JointPosition = 1 => "joint position",
        /// Joint velocities.
        JointVelocity = 2 => "joint velocity",
        /// Cartesian pose.
        CartesianPosition = 3 => "Cartesian position",
        /// Cartesian velocity.
        CartesianVelocity = 4 => "Cartesian velocity",
        /// Torque control without a generator.
        None = 5 => "none",
    }
}

wire_enum! {
    /// The state's controller mode.
    ControllerMode: u8, "state controller_mode" {
        /// Joint impedance.
        JointImpedance = 0 => "joint impedance",
        /// Cartesian impedance.
        CartesianImpedance = 1 => "Cartesian impedance",
        /// Torques from the client.
        ExternalController = 2 => "external controller",
        /// Anything else (idle).
        Other = 3 => "other",
    }
}

wire_enum! {
    /// The state's robot mode.
    RobotMode: u8, "state robot_mode" {
        /// Brakes closed or FCI not active.
        Other = 0 => "other (brakes closed or FCI inactive)",
        /// Ready for a motion.
        Idle = 1 => "idle",
        /// A motion runs.
        Move = 2 => "move",
        /// Hand guiding.
        Guiding = 3 => "guiding",
        /// A reflex stopped the robot (recover with AutomaticErrorRecovery).
        Reflex = 4 => "reflex",
        /// The user stop is pressed.
        UserStopped = 5 => "user stopped",
        /// Error recovery runs.
        AutomaticErrorRecovery = 6 => "automatic error recovery",
    }
}

wire_enum! {
    /// Gripper TCP commands.
    GripperCommand: u16, "gripper command" {
        /// Handshake.
        Connect = 0 => "Connect",
        /// Calibrate the fingers' width.
        Homing = 1 => "Homing",
        /// Grasp an object.
        Grasp = 2 => "Grasp",
        /// Move to a width.
        Move = 3 => "Move",
        /// Stop.
        Stop = 4 => "Stop",
    }
}

wire_enum! {
    /// Status of a gripper response.
    GripperStatus: u16, "gripper status" {
        /// Done.
        Success = 0 => "success",
        /// Failed (libfranka: "command failed").
        Fail = 1 => "failed",
        /// Ran but did not reach its goal (a grasp that missed).
        Unsuccessful = 2 => "unsuccessful",
        /// Aborted.
        Aborted = 3 => "aborted",
    }
}

/// libfranka's error names, by bit index of `errors` / `reflex_reason` (the order of
/// `research_interface::robot::Error`, `error.h`).
pub const ERROR_NAMES: [&str; ERROR_COUNT] = [
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "force_controller_desired_force_tolerance_violation",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame",
    "controller_torque_discontinuity",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_j_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "base_acceleration_initialization_timeout",
    "base_acceleration_invalid_reading",
];

/// The 41 error flags of a state (`errors` or `reflex_reason`), one bit each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct ErrorFlags(pub u64);

impl ErrorFlags {
    /// No flag set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// Whether flag `index` is set.
    pub const fn contains(self, index: usize) -> bool {
        index < ERROR_COUNT && self.0 & (1 << index) != 0
    }
    /// The names of the set flags.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        (0..ERROR_COUNT).filter(move |&i| self.contains(i)).map(|i| ERROR_NAMES[i])
    }
    fn decode(b: &[u8]) -> Self {
        let mut bits = 0u64;
        for (i, &v) in b.iter().take(ERROR_COUNT).enumerate() {
            if v != 0 {
                bits |= 1 << i;
            }
        }
        Self(bits)
    }
}

impl core::fmt::Display for ErrorFlags {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.is_empty() {
            return f.write_str("none");
        }
        for (k, name) in self.names().enumerate() {
            if k > 0 {
                f.write_str(", ")?;
            }
            f.write_str(name)?;
        }
        Ok(())
    }
}

// ------------------------------------------------------------------------------------------------
// Little-endian helpers (the slices have been size-checked by the callers)

fn rd_u64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}
fn rd_u32(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(a)
}
fn rd_u16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn rd_f32(b: &[u8], at: usize) -> f64 {
    f64::from(f32::from_bits(rd_u32(b, at)))
}
fn rd_f64(b: &[u8], at: usize) -> f64 {
    f64::from_bits(rd_u64(b, at))
}
fn rd_f32s<const N: usize>(b: &[u8], at: usize) -> [f64; N] {
    core::array::from_fn(|i| rd_f32(b, at + 4 * i))
}
fn wr_f64s(b: &mut [u8], at: usize, v: &[f64]) {
    for (i, x) in v.iter().enumerate() {
        b[at + 8 * i..at + 8 * i + 8].copy_from_slice(&x.to_le_bytes());
    }
}

// ------------------------------------------------------------------------------------------------
// Robot state

/// The fields of a `RobotState` datagram this client uses, widened to f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// The robot's millisecond counter (libfranka's `RobotState::time`).
    pub message_id: u64,
    /// Measured end-effector pose in the base frame, 4×4 column-major.
    pub o_t_ee: [f64; 16],
    /// Desired end-effector pose, 4×4 column-major.
    pub o_t_ee_d: [f64; 16],
    /// Elbow configuration.
    pub elbow: [f64; 2],
    /// Measured link-side joint torques [N m].
    pub tau_j: [f64; ARM_DOF],
    /// Measured joint positions [rad].
    pub q: [f64; ARM_DOF],
    /// Desired joint positions: the robot's record of the last command [rad].
    pub q_d: [f64; ARM_DOF],
    /// Measured joint velocities [rad/s].
    pub dq: [f64; ARM_DOF],
    /// Desired joint velocities [rad/s].
    pub dq_d: [f64; ARM_DOF],
    /// Desired joint accelerations [rad/s²].
    pub ddq_d: [f64; ARM_DOF],
    /// Estimated external torques, filtered [N m].
    pub tau_ext_hat_filtered: [f64; ARM_DOF],
    /// Estimated external wrench on the stiffness frame, in the base frame [N, N m].
    pub o_f_ext_hat_k: [f64; 6],
    /// Active motion generator.
    pub motion_generator_mode: MotionGeneratorMode,
    /// Active controller.
    pub controller_mode: ControllerMode,
    /// Errors active now (libfranka's `current_errors`).
    pub errors: ErrorFlags,
    /// Errors that ended the last motion (libfranka's `last_motion_errors`).
    pub reflex_reason: ErrorFlags,
    /// The robot's mode.
    pub robot_mode: RobotMode,
    /// Fraction of the last 100 commands the robot received (0 while no motion runs).
    pub control_command_success_rate: f64,
}

impl Default for RobotState {
    fn default() -> Self {
        Self {
            message_id: 0,
            o_t_ee: IDENTITY,
            o_t_ee_d: IDENTITY,
            elbow: [0.0; 2],
            tau_j: [0.0; ARM_DOF],
            q: [0.0; ARM_DOF],
            q_d: [0.0; ARM_DOF],
            dq: [0.0; ARM_DOF],
            dq_d: [0.0; ARM_DOF],
            ddq_d: [0.0; ARM_DOF],
            tau_ext_hat_filtered: [0.0; ARM_DOF],
            o_f_ext_hat_k: [0.0; 6],
            motion_generator_mode: MotionGeneratorMode::Idle,
            controller_mode: ControllerMode::Other,
            errors: ErrorFlags(0),
            reflex_reason: ErrorFlags(0),
            robot_mode: RobotMode::Other,
            control_command_success_rate: 0.0,
        }
    }
}

const IDENTITY: [f64; 16] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];

impl RobotState {
    /// Decodes a `RobotState` datagram (exactly [`ROBOT_STATE_SIZE`] bytes).
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() != ROBOT_STATE_SIZE {
            return Err(WireError::Size { what: "RobotState", expected: ROBOT_STATE_SIZE, got: b.len() });
        }
        Ok(Self {
            message_id: rd_u64(b, at::S_ID),
            o_t_ee: rd_f32s(b, at::S_O_T_EE),
            o_t_ee_d: rd_f32s(b, at::S_O_T_EE_D),
            elbow: rd_f32s(b, at::S_ELBOW),
            tau_j: rd_f32s(b, at::S_TAU_J),
            q: rd_f32s(b, at::S_Q),
            q_d: rd_f32s(b, at::S_Q_D),
            dq: rd_f32s(b, at::S_DQ),
            dq_d: rd_f32s(b, at::S_DQ_D),
            ddq_d: rd_f32s(b, at::S_DDQ_D),
            tau_ext_hat_filtered: rd_f32s(b, at::S_TAU_EXT),
            o_f_ext_hat_k: rd_f32s(b, at::S_O_F_EXT),
            motion_generator_mode: MotionGeneratorMode::from_wire(b[at::S_MG])?,
            controller_mode: ControllerMode::from_wire(b[at::S_CTRL])?,
            errors: ErrorFlags::decode(&b[at::S_ERRORS..at::S_ERRORS + ERROR_COUNT]),
            reflex_reason: ErrorFlags::decode(&b[at::S_REFLEX..at::S_REFLEX + ERROR_COUNT]),
            robot_mode: RobotMode::from_wire(b[at::S_MODE])?,
            control_command_success_rate: rd_f32(b, at::S_RATE),
        })
    }

    /// Encodes the fields of this struct into a state datagram (other fields zero): what a
    /// robot would send. For tests and for stand-ins of the robot.
    pub fn encode(&self, b: &mut [u8; ROBOT_STATE_SIZE]) {
        b.fill(0);
        b[at::S_ID..at::S_ID + 8].copy_from_slice(&self.message_id.to_le_bytes());
        let mut put = |at: usize, v: &[f64]| {
            for (i, x) in v.iter().enumerate() {
                b[at + 4 * i..at + 4 * i + 4].copy_from_slice(&(*x as f32).to_le_bytes());
            }
        };
        put(at::S_O_T_EE, &self.o_t_ee);
        put(at::S_O_T_EE_D, &self.o_t_ee_d);
        put(at::S_ELBOW, &self.elbow);
        put(at::S_TAU_J, &self.tau_j);
        put(at::S_Q, &self.q);
        put(at::S_Q_D, &self.q_d);
        put(at::S_DQ, &self.dq);
        put(at::S_DQ_D, &self.dq_d);
        put(at::S_DDQ_D, &self.ddq_d);
        put(at::S_TAU_EXT, &self.tau_ext_hat_filtered);
        put(at::S_O_F_EXT, &self.o_f_ext_hat_k);
        put(at::S_RATE, &[self.control_command_success_rate]);
        b[at::S_MG] = self.motion_generator_mode as u8;
        b[at::S_CTRL] = self.controller_mode as u8;
        for i in 0..ERROR_COUNT {
            b[at::S_ERRORS + i] = u8::from(self.errors.contains(i));
            b[at::S_REFLEX + i] = u8::from(self.reflex_reason.contains(i));
        }
        b[at::S_MODE] = self.robot_mode as u8;
    }

    /// The end-effector position (translation of `O_T_EE`) [m].
    pub fn ee_position(&self) -> [f64; 3] {
        [self.o_t_ee[12], self.o_t_ee[13], self.o_t_ee[14]]
    }
}

// ------------------------------------------------------------------------------------------------
// Robot command

/// Encodes a joint-position `RobotCommand` answering state `message_id` (every other field
/// zero, as libfranka sends for the joint-position generator under the joint impedance
/// controller).
pub fn encode_joint_command(b: &mut [u8; ROBOT_COMMAND_SIZE], message_id: u64, q_c: &[f64; ARM_DOF], finished: bool) {
    b.fill(0);
    b[at::C_ID..at::C_ID + 8].copy_from_slice(&message_id.to_le_bytes());
    wr_f64s(b, at::C_Q_C, q_c);
    b[at::C_FINISHED] = u8::from(finished);
}

/// The fields of a `RobotCommand` a joint-position client sets: `(message_id, q_c,
/// motion_generation_finished)`. For tests and for stand-ins of the robot.
pub fn decode_joint_command(b: &[u8]) -> Result<(u64, [f64; ARM_DOF], bool), WireError> {
    if b.len() != ROBOT_COMMAND_SIZE {
        return Err(WireError::Size { what: "RobotCommand", expected: ROBOT_COMMAND_SIZE, got: b.len() });
    }
    Ok((rd_u64(b, at::C_ID), core::array::from_fn(|i| rd_f64(b, at::C_Q_C + 8 * i)), b[at::C_FINISHED] != 0))
}

// ------------------------------------------------------------------------------------------------
// TCP messages

/// A robot or gripper TCP header, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Command number (u32 robot, u16 gripper, widened).
    pub command: u32,
    /// The client's per-connection request counter.
    pub command_id: u32,
    /// Total message size, header included.
    pub size: u32,
}

/// Which server's framing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framing {
    /// Robot: `u32` command.
    Robot,
    /// Gripper: `u16` command.
    Gripper,
}

impl Framing {
    /// Header size of this framing.
    pub const fn header_size(self) -> usize {
        match self {
            Self::Robot => ROBOT_HEADER_SIZE,
            Self::Gripper => GRIPPER_HEADER_SIZE,
        }
    }
    /// Writes a header for a payload of `payload` bytes into `b` (at least the header size);
    /// returns the header size.
    pub fn encode_header(self, b: &mut [u8], command: u32, command_id: u32, payload: usize) -> usize {
        let n = self.header_size();
        let size = (n + payload) as u32;
        match self {
            Self::Robot => {
                b[0..4].copy_from_slice(&command.to_le_bytes());
                b[4..8].copy_from_slice(&command_id.to_le_bytes());
                b[8..12].copy_from_slice(&size.to_le_bytes());
            }
            Self::Gripper => {
                b[0..2].copy_from_slice(&(command as u16).to_le_bytes());
                b[2..6].copy_from_slice(&command_id.to_le_bytes());
                b[6..10].copy_from_slice(&size.to_le_bytes());
            }
        }
        n
    }
    /// Decodes a header from the first [`Framing::header_size`] bytes of `b`.
    pub fn decode_header(self, b: &[u8]) -> Header {
        match self {
            Self::Robot => Header { command: rd_u32(b, 0), command_id: rd_u32(b, 4), size: rd_u32(b, 8) },
            Self::Gripper => Header { command: u32::from(rd_u16(b, 0)), command_id: rd_u32(b, 2), size: rd_u32(b, 6) },
        }
    }
}

/// Connect request payload.
pub fn encode_connect(version: u16, udp_port: u16) -> [u8; CONNECT_REQUEST_SIZE] {
    let mut b = [0u8; CONNECT_REQUEST_SIZE];
    b[0..2].copy_from_slice(&version.to_le_bytes());
    b[2..4].copy_from_slice(&udp_port.to_le_bytes());
    b
}

/// The robot's Connect response: `(status, server version)`.
///
/// libfranka's layout is `status: u8` at 0 and `version: u16` at 1 (3 bytes). franky-sim sends
/// its gripper layout instead (8 bytes: `status: u16, version: u16, 4 pad`); read at offset 1 its
/// version 10 comes out as 2560. A longer reply whose byte 1 is zero (the high byte of a u16
/// status that is at most 1) is read in that layout, so both servers report their true version.
pub fn decode_robot_connect(p: &[u8]) -> Result<(ConnectStatus, u16), WireError> {
    if p.len() < ROBOT_CONNECT_RESPONSE_SIZE {
        return Err(WireError::Size { what: "Connect response", expected: ROBOT_CONNECT_RESPONSE_SIZE, got: p.len() });
    }
    let status = ConnectStatus::from_wire(p[0])?;
    let version = if p.len() >= 4 && p.len() != ROBOT_CONNECT_RESPONSE_SIZE && p[1] == 0 { rd_u16(p, 2) } else { rd_u16(p, 1) };
    Ok((status, version))
}

/// The gripper's Connect response: `(status, server version)`, `status: u16, version: u16`.
pub fn decode_gripper_connect(p: &[u8]) -> Result<(ConnectStatus, u16), WireError> {
    if p.len() < 4 {
        return Err(WireError::Size { what: "gripper Connect response", expected: 4, got: p.len() });
    }
    let s = rd_u16(p, 0);
    let status = ConnectStatus::from_wire(u8::try_from(s).map_err(|_| WireError::UnknownValue { what: "Connect status", value: u32::from(s) })?)?;
    Ok((status, rd_u16(p, 2)))
}

/// libfranka's `kDefaultDeviation` {translation, rotation, elbow}: what `Robot::control` sends.
pub const DEFAULT_DEVIATION: [f64; 3] = [10.0, 3.12, 2.0 * core::f64::consts::PI];

/// A Move request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveRequest {
    /// Controller.
    pub controller_mode: MoveControllerMode,
    /// Motion generator.
    pub motion_generator_mode: MoveMotionGeneratorMode,
    /// Maximum path deviation {translation, rotation, elbow}.
    pub maximum_path_deviation: [f64; 3],
    /// Maximum goal pose deviation {translation, rotation, elbow}.
    pub maximum_goal_pose_deviation: [f64; 3],
}

impl MoveRequest {
    /// Joint-position generator under the joint impedance controller, libfranka's deviations.
    pub const JOINT_POSITION: Self = Self {
        controller_mode: MoveControllerMode::JointImpedance,
        motion_generator_mode: MoveMotionGeneratorMode::JointPosition,
        maximum_path_deviation: DEFAULT_DEVIATION,
        maximum_goal_pose_deviation: DEFAULT_DEVIATION,
    };

    /// The request payload (no async generator, zero maximum velocity).
    pub fn encode(&self) -> [u8; MOVE_REQUEST_SIZE] {
        let mut b = [0u8; MOVE_REQUEST_SIZE];
        b[0..4].copy_from_slice(&(self.controller_mode as u32).to_le_bytes());
        b[4..8].copy_from_slice(&(self.motion_generator_mode as u32).to_le_bytes());
        wr_f64s(&mut b, offset_of(&MOVE_REQUEST_LAYOUT, "maximum_path_deviation"), &self.maximum_path_deviation);
        wr_f64s(&mut b, offset_of(&MOVE_REQUEST_LAYOUT, "maximum_goal_pose_deviation"), &self.maximum_goal_pose_deviation);
        b
    }
}

/// Contact and collision thresholds (SetCollisionBehavior): torques per joint [N m], forces
/// per Cartesian axis [N, N m]; "acceleration" applies while the robot accelerates,
/// "nominal" otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionBehavior {
    /// Contact torque thresholds during acceleration.
    pub lower_torque_acceleration: [f64; ARM_DOF],
    /// Collision torque thresholds during acceleration.
    pub upper_torque_acceleration: [f64; ARM_DOF],
    /// Contact torque thresholds otherwise.
    pub lower_torque_nominal: [f64; ARM_DOF],
    /// Collision torque thresholds otherwise.
    pub upper_torque_nominal: [f64; ARM_DOF],
    /// Contact force thresholds during acceleration.
    pub lower_force_acceleration: [f64; 6],
    /// Collision force thresholds during acceleration.
    pub upper_force_acceleration: [f64; 6],
    /// Contact force thresholds otherwise.
    pub lower_force_nominal: [f64; 6],
    /// Collision force thresholds otherwise.
    pub upper_force_nominal: [f64; 6],
}

impl Default for CollisionBehavior {
    /// The libfranka examples' values (`setDefaultBehavior`): 20/10 N m and 20/10 N.
    fn default() -> Self {
        Self {
            lower_torque_acceleration: [20.0; ARM_DOF],
            upper_torque_acceleration: [20.0; ARM_DOF],
            lower_torque_nominal: [10.0; ARM_DOF],
            upper_torque_nominal: [10.0; ARM_DOF],
            lower_force_acceleration: [20.0; 6],
            upper_force_acceleration: [20.0; 6],
            lower_force_nominal: [10.0; 6],
            upper_force_nominal: [10.0; 6],
        }
    }
}

impl CollisionBehavior {
    /// The request payload.
    pub fn encode(&self) -> [u8; COLLISION_BEHAVIOR_SIZE] {
        let mut b = [0u8; COLLISION_BEHAVIOR_SIZE];
        let arrays: [&[f64]; 8] = [
            &self.lower_torque_acceleration,
            &self.upper_torque_acceleration,
            &self.lower_torque_nominal,
            &self.upper_torque_nominal,
            &self.lower_force_acceleration,
            &self.upper_force_acceleration,
            &self.lower_force_nominal,
            &self.upper_force_nominal,
        ];
        for (field, v) in COLLISION_BEHAVIOR_LAYOUT.iter().zip(arrays) {
            wr_f64s(&mut b, field.offset, v);
        }
        b
    }
}

/// The libfranka examples' joint stiffness (`setDefaultBehavior`) [N m/rad].
pub const DEFAULT_JOINT_IMPEDANCE: [f64; ARM_DOF] = [3000.0, 3000.0, 3000.0, 2500.0, 2500.0, 2000.0, 2000.0];

/// SetJointImpedance payload.
pub fn encode_joint_impedance(k_theta: &[f64; ARM_DOF]) -> [u8; JOINT_IMPEDANCE_SIZE] {
    let mut b = [0u8; JOINT_IMPEDANCE_SIZE];
    wr_f64s(&mut b, 0, k_theta);
    b
}

// ------------------------------------------------------------------------------------------------
// Gripper

/// Gripper Move payload.
pub fn encode_gripper_move(width: f64, speed: f64) -> [u8; GRIPPER_MOVE_SIZE] {
    let mut b = [0u8; GRIPPER_MOVE_SIZE];
    wr_f64s(&mut b, 0, &[width, speed]);
    b
}

/// Gripper Grasp payload, in wire order: width, epsilon_inner, epsilon_outer, speed, force.
pub fn encode_gripper_grasp(width: f64, epsilon_inner: f64, epsilon_outer: f64, speed: f64, force: f64) -> [u8; GRIPPER_GRASP_SIZE] {
    let mut b = [0u8; GRIPPER_GRASP_SIZE];
    wr_f64s(&mut b, 0, &[width, epsilon_inner, epsilon_outer, speed, force]);
    b
}

/// A `GripperState` datagram.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GripperState {
    /// The gripper's counter.
    pub message_id: u32,
    /// Opening between the fingers [m].
    pub width: f64,
    /// Largest opening, measured by homing [m].
    pub max_width: f64,
    /// Whether an object is held.
    pub is_grasped: bool,
    /// Temperature [°C].
    pub temperature: u16,
}

impl GripperState {
    /// Decodes a datagram (exactly [`GRIPPER_STATE_SIZE`] bytes).
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() != GRIPPER_STATE_SIZE {
            return Err(WireError::Size { what: "GripperState", expected: GRIPPER_STATE_SIZE, got: b.len() });
        }
        Ok(Self {
            message_id: rd_u32(b, at::G_ID),
            width: rd_f64(b, at::G_WIDTH),
            max_width: rd_f64(b, at::G_MAX_WIDTH),
            is_grasped: b[at::G_GRASPED] != 0,
            temperature: rd_u16(b, at::G_TEMP),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_survives_encode_and_decode() {
        let mut s = RobotState { message_id: 0x0102_0304_0506_0708, ..RobotState::default() };
        s.q = [0.1, -0.2, 0.3, -1.5, 0.5, 1.6, 0.7];
        s.q_d = [0.11, -0.21, 0.31, -1.51, 0.51, 1.61, 0.71];
        s.dq[3] = -0.25;
        s.o_t_ee[12] = 0.554;
        s.motion_generator_mode = MotionGeneratorMode::JointPosition;
        s.controller_mode = ControllerMode::JointImpedance;
        s.robot_mode = RobotMode::Reflex;
        s.reflex_reason = ErrorFlags((1 << 14) | (1 << 40));
        s.control_command_success_rate = 0.97;
        let mut b = [0u8; ROBOT_STATE_SIZE];
        s.encode(&mut b);
        let d = RobotState::decode(&b).unwrap();
        assert_eq!(d.message_id, s.message_id);
        assert_eq!(d.motion_generator_mode, MotionGeneratorMode::JointPosition);
        assert_eq!(d.robot_mode, RobotMode::Reflex);
        assert_eq!(d.reflex_reason, s.reflex_reason);
        assert!(d.errors.is_empty());
        for i in 0..ARM_DOF {
            // f32 on the wire: about 1e-7 relative.
            assert!((d.q[i] - s.q[i]).abs() < 1e-6 && (d.q_d[i] - s.q_d[i]).abs() < 1e-6);
        }
        assert!((d.o_t_ee[12] - 0.554).abs() < 1e-6);
        assert_eq!(d.reflex_reason.to_string(), "joint_motion_generator_velocity_discontinuity, base_acceleration_invalid_reading");
    }

    #[test]
    fn bad_states_are_typed_errors() {
        assert_eq!(RobotState::decode(&[0u8; 1376]), Err(WireError::Size { what: "RobotState", expected: 1377, got: 1376 }));
        let mut b = [0u8; ROBOT_STATE_SIZE];
        b[at::S_MODE] = 7;
        assert_eq!(RobotState::decode(&b), Err(WireError::UnknownValue { what: "state robot_mode", value: 7 }));
        b[at::S_MODE] = 1;
        b[at::S_MG] = 9;
        assert!(matches!(RobotState::decode(&b), Err(WireError::UnknownValue { what: "state motion_generator_mode", value: 9 })));
    }

    #[test]
    fn a_command_survives_encode_and_decode() {
        let q = [0.5, -0.25, 0.125, -2.0, 1e-9, 3.5, -0.75];
        let mut b = [0xffu8; ROBOT_COMMAND_SIZE];
        encode_joint_command(&mut b, 42, &q, true);
        assert_eq!(decode_joint_command(&b).unwrap(), (42, q, true));
        // Everything else is zero (franky-sim and the robot read the other fields too).
        assert!(b[64..313].iter().all(|&x| x == 0));
        assert!(b[314..].iter().all(|&x| x == 0));
        encode_joint_command(&mut b, 43, &q, false);
        assert_eq!(b[313], 0);
    }

    #[test]
    fn headers_round_trip_in_both_framings() {
        let mut b = [0u8; 12];
        assert_eq!(Framing::Robot.encode_header(&mut b, 1, 7, 113), 12);
        assert_eq!(Framing::Robot.decode_header(&b), Header { command: 1, command_id: 7, size: 125 });
        assert_eq!(b, [1, 0, 0, 0, 7, 0, 0, 0, 125, 0, 0, 0]);
        let mut g = [0u8; 10];
        assert_eq!(Framing::Gripper.encode_header(&mut g, 2, 3, 40), 10);
        assert_eq!(g, [2, 0, 3, 0, 0, 0, 50, 0, 0, 0]);
        assert_eq!(Framing::Gripper.decode_header(&g), Header { command: 2, command_id: 3, size: 50 });
    }

    #[test]
    fn connect_replies_of_libfranka_and_franky_sim() {
        // libfranka's layout: u8 status, u16 version at 1.
        assert_eq!(decode_robot_connect(&[0, 10, 0]).unwrap(), (ConnectStatus::Success, 10));
        assert_eq!(decode_robot_connect(&[1, 9, 0]).unwrap(), (ConnectStatus::IncompatibleLibraryVersion, 9));
        // franky-sim's: u16 status, u16 version, 4 pad.
        assert_eq!(decode_robot_connect(&[0, 0, 10, 0, 0, 0, 0, 0]).unwrap(), (ConnectStatus::Success, 10));
        assert!(decode_robot_connect(&[0, 10]).is_err());
        assert!(decode_robot_connect(&[2, 10, 0]).is_err());
        assert_eq!(decode_gripper_connect(&[0, 0, 3, 0]).unwrap(), (ConnectStatus::Success, 3));
        assert_eq!(encode_connect(10, 0x1234), [10, 0, 0x34, 0x12]);
    }

    #[test]
    fn statuses_decode_and_describe() {
        assert_eq!(MoveStatus::from_wire(8), Ok(MoveStatus::ReflexAborted));
        assert_eq!(MoveStatus::from_wire(12), Err(WireError::UnknownValue { what: "Move status", value: 12 }));
        assert_eq!(MoveStatus::ALL.len(), 12);
        assert_eq!(RecoveryStatus::ALL.len(), 7);
        assert_eq!(StopMoveStatus::ALL.len(), 6);
        assert_eq!(SetterStatus::ALL.len(), 4);
        assert_eq!(GripperStatus::from_wire(2), Ok(GripperStatus::Unsuccessful));
        for (i, s) in MoveStatus::ALL.iter().enumerate() {
            assert_eq!(*s as usize, i);
            assert!(!s.describe().is_empty());
        }
        assert_eq!(ERROR_NAMES[25], "communication_constraints_violation");
    }

    #[test]
    fn requests_encode_as_libfranka_sends_them() {
        let m = MoveRequest::JOINT_POSITION.encode();
        assert_eq!(&m[0..8], &[0u8; 8], "joint impedance (0) and joint position (0)");
        assert_eq!(f64::from_le_bytes(m[8..16].try_into().unwrap()), 10.0);
        assert_eq!(f64::from_le_bytes(m[16..24].try_into().unwrap()), 3.12);
        assert_eq!(f64::from_le_bytes(m[48..56].try_into().unwrap()), 2.0 * core::f64::consts::PI);
        assert!(m[56..].iter().all(|&x| x == 0));
        let c = CollisionBehavior::default().encode();
        assert_eq!(f64::from_le_bytes(c[0..8].try_into().unwrap()), 20.0);
        assert_eq!(f64::from_le_bytes(c[112..120].try_into().unwrap()), 10.0);
        assert_eq!(f64::from_le_bytes(c[408..416].try_into().unwrap()), 10.0);
        let k = encode_joint_impedance(&DEFAULT_JOINT_IMPEDANCE);
        assert_eq!(f64::from_le_bytes(k[48..56].try_into().unwrap()), 2000.0);
        let g = encode_gripper_grasp(0.02, 0.005, 0.006, 0.1, 20.0);
        assert_eq!(f64::from_le_bytes(g[8..16].try_into().unwrap()), 0.005);
        assert_eq!(f64::from_le_bytes(g[32..40].try_into().unwrap()), 20.0);
    }

    #[test]
    fn a_gripper_state_decodes() {
        let mut b = [0u8; GRIPPER_STATE_SIZE];
        b[0..4].copy_from_slice(&9u32.to_le_bytes());
        b[4..12].copy_from_slice(&0.04f64.to_le_bytes());
        b[12..20].copy_from_slice(&0.0784f64.to_le_bytes());
        b[20] = 1;
        b[21..23].copy_from_slice(&31u16.to_le_bytes());
        let s = GripperState::decode(&b).unwrap();
        assert_eq!(s, GripperState { message_id: 9, width: 0.04, max_width: 0.0784, is_grasped: true, temperature: 31 });
        assert!(GripperState::decode(&b[..22]).is_err());
    }
}
