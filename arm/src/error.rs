//! The one error of the hot-path calls: a small `Copy` value, built without allocating.

/// Rejection of a command. The robot's state is untouched when one is returned: the previous
/// command stays in force.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// The command has the wrong number of elements.
    #[error("command has {got} elements, expected {expected}")]
    WrongLength {
        /// Expected number of elements.
        expected: usize,
        /// Number given.
        got: usize,
    },
    /// An element is NaN or infinite.
    #[error("{what}[{index}] is not finite")]
    NonFinite {
        /// Which quantity.
        what: &'static str,
        /// Element index.
        index: usize,
    },
    /// An element is outside its allowed range.
    #[error("{what}[{index}] = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// Which quantity.
        what: &'static str,
        /// Element index.
        index: usize,
        /// Given value.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// The robot refused or could not deliver the command (a driver error, a lost link).
    #[error("the robot refused the command: {0}")]
    Refused(&'static str),
}
