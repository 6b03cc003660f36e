//! Error types at the crate boundary.
//!
//! [`CommandError`] (the arm crate's) is the small `Copy` error of the hot-path calls;
//! [`SceneError`] rejects a scene; [`SimError`] is the `thiserror` enum of everything else
//! (loading, configuration, scenes).
use std::path::PathBuf;

pub use corridor_arm::CommandError;

/// Rejection of a scene. The plant's state is untouched when one is returned.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// The initial posture is not a valid joint command.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// A pose or position of the scene is NaN or infinite.
    #[error("{0} is not finite")]
    NonFinite(&'static str),
    /// The scene needs an element the loaded model does not have (e.g. a cube for push).
    #[error("the model has no {0}, which this scene needs")]
    MissingSceneElement(&'static str),
    /// No direction moves the task object by this much and keeps it on the reachable table
    /// top, clear of the goal or the bin (`plant_faults::shift_object`).
    #[error("cannot shift the task object by {0} m and keep it reachable on the table, clear of the goal and the bin")]
    ObjectShift(f64),
}

/// Errors of loading, configuration and dataset writing.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The MJCF file does not exist.
    #[error("MJCF file not found: {0}")]
    ModelNotFound(PathBuf),
    /// MuJoCo refused the model.
    #[error("MuJoCo could not load the model {origin}: {message}")]
    ModelLoad {
        /// Path or "bundled".
        origin: String,
        /// MuJoCo's message.
        message: String,
    },
    /// A named element the configuration refers to is missing from the model.
    #[error("the model has no {kind} named {name:?}")]
    MissingElement {
        /// joint, actuator, site, body.
        kind: &'static str,
        /// The name looked up.
        name: String,
    },
    /// The configuration is inconsistent with itself or with the model.
    #[error("invalid arm configuration: {0}")]
    Config(#[from] ArmConfigError),
    /// A command was rejected.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// A scene was rejected.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// File I/O.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// An arm configuration ([`crate::ArmConfig`]) inconsistent with itself or with the model.
#[derive(Debug, thiserror::Error)]
pub enum ArmConfigError {
    /// The TOML text does not parse as an arm configuration.
    #[error("{0}")]
    Toml(#[from] toml::de::Error),
    /// A name with a NUL character (MuJoCo looks names up as C strings).
    #[error("name {0:?} contains a NUL character")]
    NulInName(String),
    /// Not one joint and one actuator per arm joint.
    #[error("need {dof} joints and {dof} actuators, got {joints} and {actuators}")]
    JointCount {
        /// Joints the arm has.
        dof: usize,
        /// Joints configured.
        joints: usize,
        /// Actuators configured.
        actuators: usize,
    },
    /// More finger joints than the gripper model has.
    #[error("at most 2 finger joints")]
    TooManyFingers,
    /// An arm joint that neither turns nor slides.
    #[error("joint {0:?} is not a hinge or slide joint")]
    JointType(String),
    /// An actuator configured for a joint it does not drive.
    #[error("actuator {actuator:?} does not drive joint {joint:?}")]
    ActuatorJoint {
        /// The actuator.
        actuator: String,
        /// The joint it was configured for.
        joint: String,
    },
    /// The object's joint is not a free joint.
    #[error("object joint {0:?} is not a free joint")]
    ObjectJoint(String),
    /// A goal or bin body that is not a mocap body.
    #[error("body {0:?} is not a mocap body")]
    NotMocap(String),
    /// The home posture is outside the joint limits.
    #[error("home posture is outside the joint limits")]
    HomeOutsideLimits,
}
