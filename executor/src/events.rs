//! What the tick reports, as small `Copy` values: fault classes (the index map of
//! `Telemetry::faults`), executor states, and events queued for a logger off the hot path.

use corridor::msg::CHUNK_ERROR_CLASSES;

/// Executor states (the `Telemetry::state` values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum State {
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

impl State {
    /// Lower-case name.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Nominal => "nominal",
            Self::Stopping => "stopping",
            Self::Holding => "holding",
            Self::Latched => "latched",
        }
    }
    /// All states, indexed by their value.
    pub const ALL: [State; 5] = [State::Idle, State::Nominal, State::Stopping, State::Holding, State::Latched];
}

/// Fault and rejection classes. The first [`CHUNK_ERROR_CLASSES`] are the stateless chunk
/// checks (`corridor::ChunkError::class`); the rest follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// A stateless chunk check failed (class index).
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
    /// The plant rejected a command.
    Plant,
    /// Chunk arrived while latched (ignored).
    WhileLatched,
}

/// Number of fault counters used (≤ `corridor::msg::FAULT_COUNTERS`).
pub const FAULT_CLASSES: usize = CHUNK_ERROR_CLASSES + 12;

impl Fault {
    /// Index into the fault counters.
    pub const fn index(self) -> usize {
        match self {
            Self::Invalid(c) => c as usize,
            Self::SeqDuplicate => CHUNK_ERROR_CLASSES,
            Self::SeqRegression => CHUNK_ERROR_CLASSES + 1,
            Self::ObsTooOld => CHUNK_ERROR_CLASSES + 2,
            Self::ObsFromFuture => CHUNK_ERROR_CLASSES + 3,
            Self::ObsUnknown => CHUNK_ERROR_CLASSES + 4,
            Self::CorridorCeiling => CHUNK_ERROR_CLASSES + 5,
            Self::CorridorViolation => CHUNK_ERROR_CLASSES + 6,
            Self::Stale => CHUNK_ERROR_CLASSES + 7,
            Self::IkFailure => CHUNK_ERROR_CLASSES + 8,
            Self::Motion => CHUNK_ERROR_CLASSES + 9,
            Self::Plant => CHUNK_ERROR_CLASSES + 10,
            Self::WhileLatched => CHUNK_ERROR_CLASSES + 11,
        }
    }

    /// snake_case name of a counter index.
    pub fn name_of(index: usize) -> &'static str {
        const REST: [&str; 12] = [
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
        ];
        if index < CHUNK_ERROR_CLASSES {
            corridor::ChunkError::CLASS_NAMES[index]
        } else {
            REST.get(index - CHUNK_ERROR_CLASSES).copied().unwrap_or("unknown")
        }
    }

    /// Whether this fault stops the arm (the others only reject a chunk).
    pub const fn stops(self) -> bool {
        matches!(self, Self::CorridorViolation | Self::Stale | Self::IkFailure | Self::Motion | Self::Plant)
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
