//! # corridor-executor — the fixed-rate action-chunk executor
//!
//! Validate → stitch → time-parameterize (rsruckig, joint space, the arm's limits) → IK →
//! corridor monitor → fallback, once per control period, on any [`corridor_arm::Robot`].
//! The executor knows arms, chunks and time; it links no simulator.
//!
//! * [`exec`]: the composition and its hot-path contract; its steps: [`accept`] (checks,
//!   sequence, observation), [`plan`] (stitching, waypoints, IK scheduling), [`motion`]
//!   (Ruckig), [`fallback`] (the state machine); [`fault`] (why a chunk was refused or the
//!   arm stopped) and [`log_event`] (what the tick queues for the logger);
//! * [`runner`]: the one fixed-rate loop (and lockstep), its timing statistics, the logger.
//!
//! The executor process around a robot (flags, iceoryx2 wiring, signals, real-time settings,
//! the run summary) is the `corridor-executor-app` crate's.
pub mod accept;
pub mod brake;
pub mod clock;
pub mod config;
pub mod exec;
pub mod fallback;
pub mod fault;
pub mod log_event;
pub mod motion;
pub mod plan;
pub mod rt;
pub mod runner;
pub mod scripted;
pub mod stats;

pub use config::ExecutorConfig;
pub use fallback::State;
pub use fault::Fault;
pub use log_event::Event;
pub use exec::{ExecError, Executor, TickInfo};
