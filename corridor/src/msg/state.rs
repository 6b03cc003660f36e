//! The observation fields a policy's state vector is assembled from (a bundle manifest's
//! `state.fields`), so the training data, the policy process and any other consumer build the
//! same vector from an [`Observation`].

use super::Observation;
use crate::JOINTS_MAX;

/// One source of numbers in the state vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StateField {
    /// Joint positions `q`, `n_joints` values.
    Q,
    /// Joint velocities `qd`, `n_joints` values.
    Qd,
    /// EE position `ee_pos`, 3.
    EePos,
    /// EE quaternion `ee_quat` (w, x, y, z), 4.
    EeQuat,
    /// The gripper command in force `gripper` (not the opening `gripper_width`), 1.
    Gripper,
    /// Task object position `object`, 3.
    Object,
    /// Task goal position `goal`, 3.
    Goal,
}

/// Why a state vector could not be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StateError {
    /// `n_joints` = 0 or > `JOINTS_MAX`.
    BadJointCount {
        /// As given.
        n: usize,
    },
    /// The output is shorter than the fields need.
    OutputTooShort {
        /// Values the fields need.
        need: usize,
        /// Length of the output.
        have: usize,
    },
}

impl core::fmt::Display for StateError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::BadJointCount { n } => write!(f, "n_joints = {n} not in 1..={JOINTS_MAX}"),
            Self::OutputTooShort { need, have } => write!(f, "state vector needs {need} values, the buffer holds {have}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for StateError {}

impl StateField {
    /// Number of fields.
    pub const COUNT: usize = 7;
    /// Every field, in the order of [`StateField::NAMES`].
    pub const ALL: [Self; Self::COUNT] = [Self::Q, Self::Qd, Self::EePos, Self::EeQuat, Self::Gripper, Self::Object, Self::Goal];
    /// Manifest spellings, which are also the names of the [`Observation`] fields read.
    pub const NAMES: [&'static str; Self::COUNT] = ["q", "qd", "ee_pos", "ee_quat", "gripper", "object", "goal"];

    /// Manifest spelling.
    pub const fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The field spelled `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::NAMES.iter().position(|n| *n == name).map(|i| Self::ALL[i])
    }

    /// Whether the field has one value per joint (`q`, `qd`).
    pub const fn per_joint(self) -> bool {
        matches!(self, Self::Q | Self::Qd)
    }

    /// Number of values this field contributes.
    pub const fn width(self, n_joints: usize) -> usize {
        match self {
            Self::Q | Self::Qd => n_joints,
            Self::EePos | Self::Object | Self::Goal => 3,
            Self::EeQuat => 4,
            Self::Gripper => 1,
        }
    }

    /// The values of this field in `obs` (`n_joints` ≤ `JOINTS_MAX`, checked by the callers).
    fn source(self, obs: &Observation, n_joints: usize) -> &[f64] {
        match self {
            Self::Q => &obs.q[..n_joints],
            Self::Qd => &obs.qd[..n_joints],
            Self::EePos => &obs.ee_pos,
            Self::EeQuat => &obs.ee_quat,
            Self::Gripper => core::slice::from_ref(&obs.gripper),
            Self::Object => &obs.object,
            Self::Goal => &obs.goal,
        }
    }

    /// Write this field of `obs` (as f32) into `out` from `at`; returns the offset after it.
    pub fn write(self, obs: &Observation, n_joints: usize, out: &mut [f32], at: usize) -> Result<usize, StateError> {
        if n_joints == 0 || n_joints > JOINTS_MAX {
            return Err(StateError::BadJointCount { n: n_joints });
        }
        let src = self.source(obs, n_joints);
        let end = at.saturating_add(src.len());
        let have = out.len();
        let dst = out.get_mut(at..end).ok_or(StateError::OutputTooShort { need: end, have })?;
        for (o, s) in dst.iter_mut().zip(src) {
            *o = *s as f32;
        }
        Ok(end)
    }
}

/// Length of the state vector of `fields`.
pub fn state_dim(fields: &[StateField], n_joints: usize) -> usize {
    fields.iter().map(|f| f.width(n_joints)).sum()
}

/// Write the state vector of `fields` (in order) from `obs` into the front of `out`; returns
/// its length. Checked before anything is written, so an error leaves `out` as it was.
pub fn write_state(fields: &[StateField], obs: &Observation, n_joints: usize, out: &mut [f32]) -> Result<usize, StateError> {
    if n_joints == 0 || n_joints > JOINTS_MAX {
        return Err(StateError::BadJointCount { n: n_joints });
    }
    let need = state_dim(fields, n_joints);
    if out.len() < need {
        return Err(StateError::OutputTooShort { need, have: out.len() });
    }
    let mut at = 0;
    for f in fields {
        at = f.write(obs, n_joints, out, at)?;
    }
    Ok(at)
}
