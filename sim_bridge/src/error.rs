//! Error types at the crate boundary.
//!
//! [`CommandError`] (the arm crate's) is the small `Copy` error of the hot-path calls;
//! [`SceneError`] rejects a scene; [`SimError`] is the `thiserror` enum of everything else
//! (loading, configuration, datasets).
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
    /// top, clear of the goal or the bin (`perturb::shift_object`).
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
    Config(String),
    /// A command was rejected.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// A scene was rejected.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// File I/O.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// Parquet/Arrow writing.
    #[error("dataset writing failed: {0}")]
    Dataset(String),
    /// A command-line option or an input it names is unusable (the message names it).
    #[error("{0}")]
    Options(String),
}
