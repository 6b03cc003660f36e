//! What the tick reports, as small `Copy` values: fault classes (the index map of
//! `Telemetry::faults`), executor states, and events queued for a logger off the hot path.
//! The numbers and names are the wire contract's (`corridor::msg`): this module only adds the
//! executor's view of them.

use corridor::msg::{fault_name, FaultClass};

/// Executor states (the `Telemetry::state` values): the wire contract's list.
pub use corridor::msg::ExecutorState as State;
/// Number of fault counters used (`Telemetry::faults[..FAULT_CLASSES]`).
pub use corridor::msg::FAULT_CLASSES;

/// Why a chunk was refused or the arm stopped: a stateless chunk check (its class index), or
/// one of the executor's own classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// A stateless chunk check failed (`corridor::ChunkError::class`).
    Invalid(u8),
    /// Same sequence number as the last accepted chunk.
    SeqDuplicate,
    /// Lower sequence number than the last accepted chunk.
    SeqRegression,
    /// Computed from an observation older than the configured age, or entirely in the past.
    ObsTooOld,
    /// Computed from an observation this executor has not published yet.
    ObsFromFuture,
    /// Its observation is not in the executor's history (unknown or evicted).
    ObsUnknown,
    /// The chunk leaves its own anchors (δ ceiling) or the monitor refused it.
    CorridorCeiling,
    /// Realized motion left the corridor, sustained.
    CorridorViolation,
    /// No valid chunk for too long while moving (policy stalled or gone).
    Stale,
    /// IK could not reach a waypoint.
    IkFailure,
    /// The motion generator failed.
    Motion,
    /// The robot rejected a command.
    Plant,
    /// Chunk arrived while latched (ignored).
    WhileLatched,
    /// Chunk arrived while braking to a stop (ignored).
    WhileStopping,
    /// The commanded motion disagrees with the chunk's declared plan.
    PlanMismatch,
    /// Consecutive joint waypoints jump by more than the joints can move in one step: the
    /// chunk is refused at acceptance, or its plan ends before that waypoint.
    IkDiscontinuity,
    /// The motion would have left a joint no room to brake within its limits: braked.
    JointLimit,
    /// A flood overflowed the chunk queue: brought to rest, chunks refused while it lasts.
    ChunkFlood,
    /// The policy is known gone (its process died or left, or lockstep requests went
    /// unanswered): the arm is brought to rest, or finishes its plan (`on_policy_lost`).
    PolicyGone,
    /// The chunk's observation digest is not that of the observation published with its
    /// `obs_seq`/`obs_time_ns`: it answers content this executor did not publish.
    ObsDigest,
}

impl Fault {
    /// The wire contract's class (`None` for a stateless chunk check).
    pub const fn class(self) -> Option<FaultClass> {
        Some(match self {
            Self::Invalid(_) => return None,
            Self::SeqDuplicate => FaultClass::SeqDuplicate,
            Self::SeqRegression => FaultClass::SeqRegression,
            Self::ObsTooOld => FaultClass::ObsTooOld,
            Self::ObsFromFuture => FaultClass::ObsFromFuture,
            Self::ObsUnknown => FaultClass::ObsUnknown,
            Self::CorridorCeiling => FaultClass::CorridorCeiling,
            Self::CorridorViolation => FaultClass::CorridorViolation,
            Self::Stale => FaultClass::StaleChunk,
            Self::IkFailure => FaultClass::IkFailure,
            Self::Motion => FaultClass::MotionError,
            Self::Plant => FaultClass::PlantError,
            Self::WhileLatched => FaultClass::ChunkWhileLatched,
            Self::WhileStopping => FaultClass::ChunkWhileStopping,
            Self::PlanMismatch => FaultClass::PlanMismatch,
            Self::IkDiscontinuity => FaultClass::IkDiscontinuity,
            Self::JointLimit => FaultClass::JointLimit,
            Self::ChunkFlood => FaultClass::ChunkFlood,
            Self::PolicyGone => FaultClass::PolicyGone,
            Self::ObsDigest => FaultClass::ObsDigest,
        })
    }

    /// Index into the fault counters.
    pub const fn index(self) -> usize {
        match self {
            Self::Invalid(c) => c as usize,
            other => match other.class() {
                Some(c) => c.index(),
                None => 0, // unreachable: only `Invalid` has no class
            },
        }
    }

    /// snake_case name of a counter index.
    pub fn name_of(index: usize) -> &'static str {
        fault_name(index).unwrap_or("unknown")
    }

    /// Whether this fault stops the arm (the others only reject a chunk).
    pub const fn stops(self) -> bool {
        matches!(self, Self::CorridorViolation | Self::Stale | Self::IkFailure | Self::Motion | Self::Plant | Self::JointLimit | Self::ChunkFlood | Self::PolicyGone)
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fault_has_its_own_counter_named_by_the_contract() {
        let all = [
            Fault::SeqDuplicate,
            Fault::SeqRegression,
            Fault::ObsTooOld,
            Fault::ObsFromFuture,
            Fault::ObsUnknown,
            Fault::CorridorCeiling,
            Fault::CorridorViolation,
            Fault::Stale,
            Fault::IkFailure,
            Fault::Motion,
            Fault::Plant,
            Fault::WhileLatched,
            Fault::WhileStopping,
            Fault::PlanMismatch,
            Fault::IkDiscontinuity,
            Fault::JointLimit,
            Fault::ChunkFlood,
            Fault::PolicyGone,
            Fault::ObsDigest,
        ];
        let mut seen = [false; FAULT_CLASSES];
        for c in 0..corridor::msg::CHUNK_ERROR_CLASSES {
            let i = Fault::Invalid(c as u8).index();
            assert_eq!(Fault::name_of(i), corridor::ChunkError::CLASS_NAMES[c]);
            seen[i] = true;
        }
        for f in all {
            let i = f.index();
            assert!(!seen[i], "{f:?} shares counter {i}");
            seen[i] = true;
            assert_eq!(Fault::name_of(i), f.class().map(|c| c.name()).unwrap_or(""));
        }
        assert!(seen.iter().all(|s| *s), "every counter in use belongs to a class");
    }
}
