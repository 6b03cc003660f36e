//! The numbers inside [`Telemetry`](super::Telemetry) and what they mean: the executor states
//! (`Telemetry::state`, `Telemetry::transitions_into`) and the fault classes (the index map of
//! `Telemetry::faults`). Anyone reading telemetry — the executor, the run report, a Python
//! tool — names them from these lists.

use super::{ChunkError, CHUNK_ERROR_CLASSES, EXECUTOR_STATES, FAULT_COUNTERS};

/// Executor states: the `Telemetry::state` values and the `Telemetry::transitions_into` index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ExecutorState {
    /// Started, no chunk executed yet: holding the initial posture.
    Idle = 0,
    /// Executing a chunk.
    Nominal = 1,
    /// Braking to rest within the limits after a fault.
    Stopping = 2,
    /// At rest after a stop or at the end of the plan; a fresh valid chunk resumes.
    Holding = 3,
    /// Too many faults: holding, ignoring chunks until an explicit reset.
    Latched = 4,
}

impl ExecutorState {
    /// Number of states.
    pub const COUNT: usize = 5;
    /// All states, indexed by their value.
    pub const ALL: [Self; Self::COUNT] = [Self::Idle, Self::Nominal, Self::Stopping, Self::Holding, Self::Latched];
    /// Lower-case names, indexed by value.
    pub const NAMES: [&'static str; Self::COUNT] = ["idle", "nominal", "stopping", "holding", "latched"];

    /// Lower-case name.
    pub const fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The state with value `v` (a `Telemetry::state` as received).
    pub const fn from_u32(v: u32) -> Option<Self> {
        if (v as usize) < Self::COUNT {
            Some(Self::ALL[v as usize])
        } else {
            None
        }
    }
}

// `transitions_into` has a counter per state.
const _: () = assert!(ExecutorState::COUNT <= EXECUTOR_STATES);

/// The executor's fault classes beyond the stateless chunk checks. Their counter index
/// ([`FaultClass::index`]) follows the [`CHUNK_ERROR_CLASSES`] chunk-check classes
/// ([`ChunkError::class`]), so one index space covers both.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum FaultClass {
    /// Same sequence number as the last accepted chunk.
    SeqDuplicate,
    /// Lower sequence number than the last accepted chunk.
    SeqRegression,
    /// Computed from an observation older than the configured age, or entirely in the past.
    ObsTooOld,
    /// Computed from an observation the executor has not published yet.
    ObsFromFuture,
    /// Its observation is not in the executor's history (unknown or evicted).
    ObsUnknown,
    /// The chunk leaves its own anchors (δ ceiling) or the monitor refused it.
    CorridorCeiling,
    /// Realized motion left the corridor, sustained.
    CorridorViolation,
    /// No valid chunk for too long while moving (policy stalled or gone).
    StaleChunk,
    /// IK could not reach a waypoint.
    IkFailure,
    /// The motion generator failed.
    MotionError,
    /// The plant rejected a command.
    PlantError,
    /// A chunk arrived while latched (ignored).
    ChunkWhileLatched,
    /// A chunk arrived while the arm was braking to a stop (ignored).
    ChunkWhileStopping,
    /// The chunk's commanded motion disagrees with the plan it declares (its planned Δp):
    /// a step, or the accumulated difference, beyond the corridor's own tolerance.
    PlanMismatch,
    /// Consecutive joint waypoints of a chunk differ by more than the arm can move in one
    /// chunk step (an IK branch flip, or a motion too fast for the joints).
    IkDiscontinuity,
    /// The motion would have left a joint no room to brake within its limits (position, or
    /// the arm's velocity envelope): the arm braked from the last command instead.
    JointLimit,
    /// A flood of chunks overflowed the executor's queue (valid chunks among them were lost):
    /// the arm was brought to rest, and every chunk offered while the flood lasts is refused.
    /// Counts the floods declared and the chunks refused during them.
    ChunkFlood,
    /// The policy is known gone: its chunk publisher's process died or left, or (lockstep) it
    /// left several chunk requests in a row unanswered. The arm is brought to rest.
    PolicyGone,
    /// The chunk's `obs_digest` is not the digest of the observation the executor published
    /// with that `obs_seq`/`obs_time_ns`: it was computed from other content (a forged or
    /// altered observation carrying a real one's sequence number and time).
    ObsDigest,
    /// A real-time-chunking chunk's frozen steps are not the plan it claims to continue: the
    /// plan its observation reported is no longer in force, it froze more steps than that
    /// plan had, or a frozen row differs from the plan's row.
    FrozenMismatch,
}

impl FaultClass {
    /// Number of classes.
    pub const COUNT: usize = 20;
    /// All classes, in index order.
    pub const ALL: [Self; Self::COUNT] = [
        Self::SeqDuplicate,
        Self::SeqRegression,
        Self::ObsTooOld,
        Self::ObsFromFuture,
        Self::ObsUnknown,
        Self::CorridorCeiling,
        Self::CorridorViolation,
        Self::StaleChunk,
        Self::IkFailure,
        Self::MotionError,
        Self::PlantError,
        Self::ChunkWhileLatched,
        Self::ChunkWhileStopping,
        Self::PlanMismatch,
        Self::IkDiscontinuity,
        Self::JointLimit,
        Self::ChunkFlood,
        Self::PolicyGone,
        Self::ObsDigest,
        Self::FrozenMismatch,
    ];
    /// snake_case names, in the order of [`FaultClass::ALL`].
    pub const NAMES: [&'static str; Self::COUNT] = [
        "seq_duplicate",
        "seq_regression",
        "obs_too_old",
        "obs_from_future",
        "obs_unknown",
        "corridor_ceiling",
        "corridor_violation",
        "stale_chunk",
        "ik_failure",
        "motion_error",
        "plant_error",
        "chunk_while_latched",
        "chunk_while_stopping",
        "plan_mismatch",
        "ik_discontinuity",
        "joint_limit",
        "chunk_flood",
        "policy_gone",
        "obs_digest",
        "frozen_mismatch",
    ];

    /// Index into `Telemetry::faults` (and [`FAULT_NAMES`]).
    pub const fn index(self) -> usize {
        CHUNK_ERROR_CLASSES + self as usize
    }

    /// snake_case name.
    pub const fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The class counted at `index`; `None` for a chunk-check class or an unused index.
    pub const fn from_index(index: usize) -> Option<Self> {
        match index.checked_sub(CHUNK_ERROR_CLASSES) {
            Some(i) if i < Self::COUNT => Some(Self::ALL[i]),
            _ => None,
        }
    }
}

/// Number of fault counters in use: the chunk-check classes, then [`FaultClass`].
pub const FAULT_CLASSES: usize = CHUNK_ERROR_CLASSES + FaultClass::COUNT;

// Every class has a counter in `Telemetry::faults`.
const _: () = assert!(FAULT_CLASSES <= FAULT_COUNTERS);

/// snake_case name of every fault counter index in use: [`ChunkError::CLASS_NAMES`], then
/// [`FaultClass::NAMES`].
pub const FAULT_NAMES: [&str; FAULT_CLASSES] = {
    let mut out = [""; FAULT_CLASSES];
    let mut i = 0;
    while i < CHUNK_ERROR_CLASSES {
        out[i] = ChunkError::CLASS_NAMES[i];
        i += 1;
    }
    let mut j = 0;
    while j < FaultClass::COUNT {
        out[CHUNK_ERROR_CLASSES + j] = FaultClass::NAMES[j];
        j += 1;
    }
    out
};

/// Name of fault counter `index`; `None` past [`FAULT_CLASSES`] (a counter not assigned yet).
pub const fn fault_name(index: usize) -> Option<&'static str> {
    if index < FAULT_CLASSES {
        Some(FAULT_NAMES[index])
    } else {
        None
    }
}
