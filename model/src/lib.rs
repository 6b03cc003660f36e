//! The policy process (being written).
