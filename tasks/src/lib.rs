//! # corridor-tasks — the task library
//!
//! Everything about the three tasks that is not a simulator, in one place:
//!
//! * [`Task`] (reach = 0, push = 1, pick_place = 2: the one definition of the task ids),
//!   names, instructions, time limits, seeded [`Scene`]s ([`Task::sample_scene`], drawn with
//!   the platform-independent [`rng::Rng`]);
//! * [`geometry`]: the bundled scene's dimensions (cube, bin, fingers), the success tolerances
//!   and the heights the script works at, each defined once;
//! * [`WorldView`] (TCP pose, gripper command and opening, cube pose, goal) and the success
//!   predicates on it ([`Task::is_success`]), so that a simulator (from its ground truth) and a
//!   policy process (from an `Observation`) judge alike;
//! * one scripted expert per task ([`script`]), with two adapters over the same script:
//!   [`ChunkExpert`] (an `Observation` in, an `ActionChunk` with planned Δp and selected anchors
//!   out: `corridor-policy --mode expert`) and [`StepExpert`] (a [`WorldView`] in, one 7-D
//!   LIBERO action per 50 ms step out, closed loop: `sim-bridge record` and `eval`).
//!
//! No MuJoCo, no datasets: the policy process depends on this crate without linking a
//! simulator.
#![warn(missing_docs)]

pub mod chunk;
pub mod geometry;
pub mod rng;
pub mod script;
pub mod step;
pub mod task;
pub mod view;

pub use chunk::{ChunkConfig, ChunkExpert, ExpertError};
pub use geometry::{GRIPPER_CLOSED, GRIPPER_OPEN};
pub use script::{Phase, ScriptConfig};
pub use step::{StepConfig, StepExpert};
pub use task::{Scene, Task};
pub use view::WorldView;

/// The script's step rate (one action, one chunk step) [Hz]; its speeds are per step.
pub const STEP_HZ: f64 = 20.0;
/// The script's step period [ns] (1 / [`STEP_HZ`]).
pub const STEP_PERIOD_NS: u64 = 50_000_000;
