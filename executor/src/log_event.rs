//! What the tick wants logged, as small `Copy` values queued for a logger off the hot path
//! (the runner formats them).

use crate::fallback::State;
use crate::fault::Fault;

/// Something the tick wants logged. Plain data; the logger formats it off the hot path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// A chunk was accepted: its sequence, the steps dropped as late, its δ (m).
    Accepted {
        /// Chunk sequence.
        seq: u64,
        /// Steps dropped because their time had passed.
        skipped: u16,
        /// δ_chunk (m).
        delta: f32,
    },
    /// A chunk was rejected.
    Rejected {
        /// Chunk sequence.
        seq: u64,
        /// Why.
        fault: Fault,
        /// The stateless check's detail, when that is why.
        detail: Option<corridor::ChunkError>,
    },
    /// A fault stopped the arm.
    Fault {
        /// Which.
        fault: Fault,
        /// The chunk being executed.
        seq: u64,
        /// The corridor check that fired, for corridor violations.
        check: Option<corridor::StepCheck>,
    },
    /// The policy is known gone while the arm was not braked for it: at rest already, or
    /// finishing its plan (`on_policy_lost = "finish_chunk"`). (Braked: a [`Event::Fault`].)
    PolicyGone {
        /// The chunk being executed (0: none).
        seq: u64,
        /// Whether the arm goes on to the end of that chunk's plan.
        finishing: bool,
    },
    /// The state machine moved.
    Transition {
        /// From.
        from: State,
        /// To.
        to: State,
        /// Time (ns).
        time_ns: u64,
    },
}

