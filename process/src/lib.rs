//! # corridor-process — what every corridor binary shares
//!
//! * [`signals`]: SIGINT/SIGTERM set one stop flag (and SIGUSR1, for the executor, a reset
//!   flag); handlers only store to atomics;
//! * [`logging`]: the stderr logger (`RUST_LOG`, colour only on a terminal);
//! * [`args`]: the flags several binaries share, to `#[command(flatten)]`;
//! * [`ProcessError`]: what can go wrong around a process (signals, files, JSON);
//! * [`summary`]: the typed run summary the executor process writes (`--summary-json`) and
//!   streams (`--output jsonl`), and that `corridor run` reads back.
//!
//! It depends on the wire contract (`corridor`) and the IPC crate's histogram only, so a binary
//! that is not the executor (the camera, the policy, the bridge) does not build the executor.
pub mod args;
pub mod logging;
pub mod signals;
pub mod summary;

pub use args::PrefixArgs;
pub use logging::init_logging;
pub use signals::{install_stop_handlers, stop_requested};
pub use summary::{EpisodeResult, RunEvent, RunSummary};

/// A process-level problem, one line for the user.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// `sigaction` refused a handler.
    #[error("cannot install the handler for signal {signal}: {source}")]
    Signal {
        /// The signal number.
        signal: i32,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A file could not be read, written or created.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was being done (`cannot write`, …).
        what: &'static str,
        /// The path.
        path: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A helper thread could not be started.
    #[error("cannot start the {what} thread: {source}")]
    Thread {
        /// Which thread.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A value could not be written as JSON.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
}

impl ProcessError {
    /// `Io` for `path`, for `map_err`.
    pub fn io<'a>(what: &'static str, path: &'a std::path::Path) -> impl FnOnce(std::io::Error) -> Self + 'a {
        move |source| Self::Io { what, path: path.display().to_string(), source }
    }
}

/// Writes `value` as pretty JSON to `path` (with a final newline when `newline`).
pub fn write_json<T: serde::Serialize + ?Sized>(path: &std::path::Path, value: &T, newline: bool) -> Result<(), ProcessError> {
    let mut text = serde_json::to_string_pretty(value)?;
    if newline {
        text.push('\n');
    }
    std::fs::write(path, text).map_err(ProcessError::io("cannot write", path))
}
