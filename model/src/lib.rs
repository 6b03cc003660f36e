//! # corridor-model — the policy process
//!
//! Turns observations into action chunks with K predicted anchors and publishes them over
//! iceoryx2 ([`corridor_ipc`]):
//!
//! * [`bundle`]: the policy bundle format (`encoder.onnx`, `expert.onnx`, `manifest.toml`) —
//!   the I/O contract any exporter can target (see `model/README.md`).
//! * [`onnx`]: [`OnnxPolicy`], ONNX Runtime through `ort` (one intra-op thread by default,
//!   sessions and buffers created once), with the flow-matching Euler sampler of docs/method.md.
//! * [`expert`]: [`ScriptedExpert`], the task library's scripted reach/push/pick-place expert
//!   (`corridor_tasks::ChunkExpert`) on the same protocol.
//! * [`trigger`] and [`runner`]: when to infer (threshold on the remaining chunk, lockstep
//!   requests, episode starts) and the loop that infers into a loaned sample, validates, stamps
//!   and sends — a chunk that is not finite or not valid is never sent, only counted.
//! * [`chunking`] and [`latency`]: what a chunk does about the plan that runs while it is
//!   computed (drop the passed steps, LeRobot's aggregation, real-time chunking), and a
//!   simulated inference latency for evaluations; [`feedback`]: the executor's telemetry read
//!   back (its state changes and the refusals of this policy's chunks).
//! * [`bench`]: chunk latency including the IPC send.
//!
//! Allocation: sessions, tensors and output buffers are made once at load; per chunk the
//! `ort` call (input list) and ONNX Runtime allocate small amounts internally. The policy is
//! not the real-time process — the executor is — so this is a latency, not a safety, matter.
#![warn(missing_docs)]

pub mod bench;
pub mod chunking;
pub mod feedback;
pub mod latency;
/// The bundle's manifest and files, checked without ONNX Runtime (its own crate, so that the
/// executor validates a bundle exactly as the policy process does).
pub use corridor_bundle as bundle;
pub mod clock;
pub mod expert;
pub mod noise;
pub mod onnx;
pub mod chunk_faults;
pub mod policy;
pub mod runner;
pub mod smooth;
pub mod trigger;

pub use bundle::{Bundle, BundleError, ImageInput, Manifest};
pub use expert::ScriptedExpert;
pub use onnx::{OnnxOptions, OnnxPolicy};
pub use policy::{ChunkShape, InferError, Policy};
pub use chunking::Chunking;
pub use feedback::Feedback;
pub use latency::Latency;
pub use runner::{Counters, FrameGate, Idle, Runner, RunnerConfig, StepOutcome, WAKE_TIMEOUT};
pub use trigger::{Reason, Trigger};
