//! Why a chunk was refused or the arm stopped, as a small `Copy` value: a stateless chunk check
//! or one of the wire contract's fault classes (`corridor::msg::FaultClass`), and the index of
//! its counter in `Telemetry::faults`. The numbers and names are the contract's; this module
//! only joins the two index spaces.

use corridor::msg::{fault_name, FaultClass};

/// Number of fault counters used (`Telemetry::faults[..FAULT_CLASSES]`).
pub use corridor::msg::FAULT_CLASSES;

/// Why a chunk was refused or the arm stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// A stateless chunk check failed (its `corridor::ChunkError::class`).
    Invalid(u8),
    /// One of the contract's classes (sequence, observation, corridor, motion, plant, …).
    Class(FaultClass),
}

impl From<FaultClass> for Fault {
    fn from(c: FaultClass) -> Self {
        Self::Class(c)
    }
}

impl Fault {
    /// The wire contract's class (`None` for a stateless chunk check).
    pub const fn class(self) -> Option<FaultClass> {
        match self {
            Self::Invalid(_) => None,
            Self::Class(c) => Some(c),
        }
    }

    /// Index into the fault counters.
    pub const fn index(self) -> usize {
        match self {
            Self::Invalid(c) => c as usize,
            Self::Class(c) => c.index(),
        }
    }

    /// snake_case name of a counter index.
    pub fn name_of(index: usize) -> &'static str {
        fault_name(index).unwrap_or("unknown")
    }

    /// Whether this fault stops the arm (the others only reject a chunk).
    pub const fn stops(self) -> bool {
        use FaultClass as C;
        matches!(self, Self::Class(C::CorridorViolation | C::StaleChunk | C::IkFailure | C::MotionError | C::PlantError | C::JointLimit | C::ChunkFlood | C::PolicyGone))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fault_has_its_own_counter_named_by_the_contract() {
        let all = FaultClass::ALL.map(Fault::Class);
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
