//! # corridor-record — demonstrations on the simulated arm
//!
//! * [`recorder`]: the task library's per-chunk expert (or, for takeover episodes, a policy)
//!   driving the real executor in lockstep on a [`corridor_sim::Plant`], each frame labelled
//!   with what the executor did; the corridor-tolerance calibration from those episodes;
//! * [`dataset`]: the episodes written as one parquet file with LeRobot-style columns.
//!
//! The `sim-bridge` binary (`record`, `eval`, `calibrate`, `info`) is built here: it is the
//! one part of the simulation that needs the policy crate (a takeover or calibrated bundle,
//! run in-process) and parquet, so the simulator itself builds neither.
#![warn(missing_docs)]

pub mod dataset;
pub mod recorder;

pub use recorder::{CheckSample, ExecutorRecorder, RecordConfig, RecordedEpisode};

/// Errors of recording and of writing datasets.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The plant or its scene.
    #[error(transparent)]
    Sim(#[from] corridor_sim::SimError),
    /// A scene was refused.
    #[error(transparent)]
    Scene(#[from] corridor_sim::SceneError),
    /// The executor refused its configuration.
    #[error("executor: {0}")]
    Executor(#[from] corridor_executor::ExecError),
    /// A recorder's expert is taken by a run that has not returned it (a run re-entered).
    #[error("recorder expert in use")]
    ExpertInUse,
    /// File I/O.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// Writing parquet.
    #[error("dataset writing failed: {0}")]
    Parquet(#[from] parquet::errors::ParquetError),
    /// Building a record batch.
    #[error("dataset writing failed: {0}")]
    Arrow(#[from] arrow_schema::ArrowError),
    /// A row added to, or a finish of, a writer already finished.
    #[error("dataset writing failed: writer already closed")]
    WriterClosed,
}
