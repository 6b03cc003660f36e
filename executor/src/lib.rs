//! # corridor-executor — the fixed-rate action-chunk executor
//!
//! Validate → stitch → time-parameterize (rsruckig, joint space, the arm's limits) → IK →
//! corridor monitor → fallback, once per control period. See [`exec`] for the hot-path
//! contract, [`events`] for the state machine and fault classes, [`runner`] for the loop.
pub mod clock;
pub mod config;
pub mod events;
pub mod exec;
pub mod motion;
pub mod rt;
pub mod runner;
pub mod scripted;
pub mod stats;

pub use config::ExecutorConfig;
pub use events::{Event, Fault, State};
pub use exec::{ExecError, Executor, TickInfo};
