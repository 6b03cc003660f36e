//! Error types at the crate boundary.
//!
//! [`CommandError`] is the small `Copy` error of the hot-path calls (no allocation to build it);
//! [`SimError`] is the `thiserror` enum of everything else (loading, configuration, datasets).
use std::path::PathBuf;

/// Rejection of a command or a scene. The plant's state is untouched when one is returned.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// The command has the wrong number of elements.
    #[error("command has {got} elements, expected {expected}")]
    WrongLength {
        /// Expected number of elements.
        expected: usize,
        /// Number given.
        got: usize,
    },
    /// An element is NaN or infinite.
    #[error("{what}[{index}] is not finite")]
    NonFinite {
        /// Which quantity.
        what: &'static str,
        /// Element index.
        index: usize,
    },
    /// An element is outside its allowed range.
    #[error("{what}[{index}] = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// Which quantity.
        what: &'static str,
        /// Element index.
        index: usize,
        /// Given value.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// The scene needs an element the loaded model does not have (e.g. a cube for push).
    #[error("the model has no {0}, which this scene needs")]
    MissingSceneElement(&'static str),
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
    /// A command or scene was rejected.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// File I/O.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// Parquet/Arrow writing.
    #[error("dataset writing failed: {0}")]
    Dataset(String),
}
