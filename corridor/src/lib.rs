//! # corridor — the shared geometry of CorridorVLA
//!
//! One crate computes the training loss (through the pyo3 extension in `model/train/`) and
//! checks the robot at run time (the executor), so the constraint a policy was trained under is
//! the envelope the executor enforces. docs/method.md pins the formulas:
//!
//! ```text
//! anchors   τ_1 < … < τ_K = T: RDP(ε) candidates on P_τ = Σ_{j≤τ} Δp_j, then DP minimax
//! δ(A)      = σ · max_τ dist(Δp_τ, Polyline(Δp_{τ_1}, …, Δp_{τ_K}))          (increment space)
//! L_Δp      = (1/K) Σ_k ρ(‖Δp̃_k − Δp_{τ_k}‖₂),   ρ = Huber(β) | L1
//! L_buf     = [δ(Ã) − δ(A)]₊
//! L_cons    = Σ_j w_{τ_j} ‖C(g(Ã))_{τ_j} − C(g(A))_{τ_j}‖²,   w_τ = 2τ/(T(T+1))
//! L_corr    = (1 − s)(L_buf + L_cons)
//! ```
//!
//! Where this deviates from the paper, and why:
//! - `L_buf` drops the paper's `(1/K) Σ_k`: its summand does not depend on k, so it is a
//!   constant factor of one.
//! - Huber follows PyTorch's SmoothL1 convention (`0.5 r²/β` below β, `r − β/2` above), so a
//!   user's `beta` means what it means in `torch.nn.SmoothL1Loss`.
//! - Anchor indices are 0-based step indices (`i = τ − 1`), as a Python user indexes arrays.
//! - K > T is an error (there are not K distinct steps), not a silently padded selection.
//!
//! `no_std` and heap-free in every build: capacities are the constants below, workspaces
//! ([`AnchorSelector`], [`CorridorMonitor`]) are sized at construction. Errors are small `Copy`
//! enums with `Display`; no input panics.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![warn(missing_docs)]

pub mod anchors;
pub mod batch;
pub mod geom;
mod lanes;
pub mod loss;
pub mod monitor;
pub mod msg;
pub mod rtc;
pub mod spec;
pub mod width;

/// Largest chunk length T.
pub const T_MAX: usize = 64;
/// Largest anchor count K.
pub const K_MAX: usize = 8;
/// Largest extended-action width D.
pub const D_MAX: usize = 16;
/// Largest joint count in an observation.
pub const JOINTS_MAX: usize = 9;

pub use anchors::{anchor_labels, polyline_error, AnchorError, DEFAULT_RDP_EPSILON, AnchorLabel, AnchorSelection, AnchorSelector, SelectionMode};
pub use geom::{point_polyline, point_segment, Polyline, PolylineProjection, SegmentProjection, V3};
pub use loss::{anchor_loss, cons_weight, corridor_loss, noise_weight, CorridorLoss, LossConfig, Penalty};
pub use monitor::{ChunkAssessment, CorridorMonitor, MonitorConfig, MonitorError, StepCheck, Verdict};
pub use msg::{ActionChunk, ChunkError, ChunkLimits, ExecutorState, FaultClass, Observation, ObservationError, StateField, Telemetry};
pub use spec::{CorridorSpec, CorridorSpecError};
pub use width::{corridor_width, width_to_polyline, CorridorError, CorridorSpace, Width};
