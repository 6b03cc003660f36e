//! The corridor a policy was trained with, as its bundle carries it (the `[corridor]` table of
//! the manifest). The executor must check chunks under the same selection, space and σ the
//! training loss used, and K must be the policy's anchor count; one type read by both sides
//! keeps them from drifting apart.
//!
//! ```toml
//! [corridor]
//! selection = "rdp"      # "rdp" | "uniform"
//! rdp_epsilon = 0.001    # metres; only with selection = "rdp" (and required there)
//! space = "increment"    # "increment" | "position"
//! sigma = 1.0
//! k = 3
//! ```
//!
//! With the `serde` feature [`CorridorSpec`] implements `Deserialize` from that table (unknown
//! keys refused, values checked with [`CorridorSpec::check`]) and `Serialize` to it (the keys
//! of [`CorridorSpec::write_toml`], `rdp_epsilon` only with `"rdp"`).

use crate::anchors::SelectionMode;
use crate::width::CorridorSpace;
use crate::K_MAX;

/// How the corridor of a policy is defined: anchor selection, space, scale σ and anchor count K.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CorridorSpec {
    /// Anchor selection (RDP ε in metres, or uniform).
    pub selection: SelectionMode,
    /// Which space the corridor lives in.
    pub space: CorridorSpace,
    /// Corridor scale σ (≥ 0).
    pub sigma: f64,
    /// Anchor count K (`1..=K_MAX`).
    pub k: usize,
}

/// Why a corridor specification is unusable. [`CorridorSpecError::key`] names the table key.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CorridorSpecError {
    /// `selection` is not one of [`SelectionMode::NAMES`].
    UnknownSelection,
    /// `space` is not one of [`CorridorSpace::NAMES`].
    UnknownSpace,
    /// `selection = "rdp"` without `rdp_epsilon`.
    MissingEpsilon,
    /// `rdp_epsilon` given with a selection that has no ε (a hand edit that switched the mode
    /// and left the old value behind would otherwise pass unnoticed).
    UnusedEpsilon,
    /// ε negative or not finite.
    BadEpsilon {
        /// As given.
        epsilon: f64,
    },
    /// σ negative or not finite.
    BadSigma {
        /// As given.
        sigma: f64,
    },
    /// K = 0 or K > `K_MAX`.
    BadK {
        /// As given.
        k: usize,
    },
}

impl CorridorSpecError {
    /// The table key the error is about.
    pub const fn key(&self) -> &'static str {
        match self {
            Self::UnknownSelection => "selection",
            Self::UnknownSpace => "space",
            Self::MissingEpsilon | Self::UnusedEpsilon | Self::BadEpsilon { .. } => "rdp_epsilon",
            Self::BadSigma { .. } => "sigma",
            Self::BadK { .. } => "k",
        }
    }
}

impl core::fmt::Display for CorridorSpecError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let [rdp, uniform] = SelectionMode::NAMES;
        let [inc, pos] = CorridorSpace::NAMES;
        match *self {
            Self::UnknownSelection => write!(f, "`selection` must be \"{rdp}\" or \"{uniform}\""),
            Self::UnknownSpace => write!(f, "`space` must be \"{inc}\" or \"{pos}\""),
            Self::MissingEpsilon => write!(f, "`rdp_epsilon` (metres) is required with selection = \"{rdp}\""),
            Self::UnusedEpsilon => write!(f, "`rdp_epsilon` is only meaningful with selection = \"{rdp}\""),
            Self::BadEpsilon { epsilon } => write!(f, "`rdp_epsilon` = {epsilon} must be finite and >= 0"),
            Self::BadSigma { sigma } => write!(f, "`sigma` = {sigma} must be finite and >= 0"),
            Self::BadK { k } => write!(f, "`k` = {k} is not in 1..={K_MAX}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for CorridorSpecError {}

impl CorridorSpec {
    /// The table keys, in the order [`CorridorSpec::write_toml`] writes them.
    pub const KEYS: [&'static str; 5] = ["selection", "rdp_epsilon", "space", "sigma", "k"];

    /// Build from the table's values (`rdp_epsilon` as optional as in the table) and check.
    pub fn from_keys(selection: &str, rdp_epsilon: Option<f64>, space: &str, sigma: f64, k: usize) -> Result<Self, CorridorSpecError> {
        let selection = match (SelectionMode::from_name(selection, 0.0), rdp_epsilon) {
            (None, _) => return Err(CorridorSpecError::UnknownSelection),
            (Some(SelectionMode::Rdp { .. }), None) => return Err(CorridorSpecError::MissingEpsilon),
            (Some(SelectionMode::Rdp { .. }), Some(epsilon)) => SelectionMode::Rdp { epsilon },
            (Some(SelectionMode::Uniform), Some(_)) => return Err(CorridorSpecError::UnusedEpsilon),
            (Some(SelectionMode::Uniform), None) => SelectionMode::Uniform,
        };
        let space = CorridorSpace::from_name(space).ok_or(CorridorSpecError::UnknownSpace)?;
        let spec = Self { selection, space, sigma, k };
        spec.check()?;
        Ok(spec)
    }

    /// ε finite and ≥ 0 (RDP), σ finite and ≥ 0, K in `1..=K_MAX`: the ranges the selection,
    /// the width and the monitor accept.
    pub fn check(&self) -> Result<(), CorridorSpecError> {
        if let SelectionMode::Rdp { epsilon } = self.selection {
            if !(epsilon.is_finite() && epsilon >= 0.0) {
                return Err(CorridorSpecError::BadEpsilon { epsilon });
            }
        }
        if !(self.sigma.is_finite() && self.sigma >= 0.0) {
            return Err(CorridorSpecError::BadSigma { sigma: self.sigma });
        }
        if self.k == 0 || self.k > K_MAX {
            return Err(CorridorSpecError::BadK { k: self.k });
        }
        Ok(())
    }

    /// ε of an RDP selection.
    pub fn rdp_epsilon(&self) -> Option<f64> {
        match self.selection {
            SelectionMode::Rdp { epsilon } => Some(epsilon),
            SelectionMode::Uniform => None,
        }
    }

    /// The body of the `[corridor]` table (one `key = value` line per key, without the header),
    /// in a form the `Deserialize` impl reads back to an equal value (floats in Rust's
    /// shortest round-trip form, with a decimal point so TOML reads a float).
    pub fn write_toml(&self, w: &mut impl core::fmt::Write) -> core::fmt::Result {
        let [selection, rdp_epsilon, space, sigma, k] = Self::KEYS;
        writeln!(w, "{selection} = \"{}\"", self.selection.name())?;
        if let Some(e) = self.rdp_epsilon() {
            writeln!(w, "{rdp_epsilon} = {e:?}")?;
        }
        writeln!(w, "{space} = \"{}\"", self.space.name())?;
        writeln!(w, "{sigma} = {:?}", self.sigma)?;
        writeln!(w, "{k} = {}", self.k)
    }
}

#[cfg(feature = "serde")]
mod de {
    use serde::de::{Deserializer, Error, Visitor};
    use serde::{Deserialize, Serialize, Serializer};

    use super::{CorridorSpace, CorridorSpec, SelectionMode};

    /// A string that must be one of `names`; the error names the key and the choices.
    struct OneOf {
        key: &'static str,
        names: &'static [&'static str],
    }

    impl<'de> Visitor<'de> for OneOf {
        type Value = usize;
        fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
            write!(f, "`{}` as one of {:?}", self.key, self.names)
        }
        fn visit_str<E: Error>(self, v: &str) -> Result<usize, E> {
            self.names.iter().position(|n| *n == v).ok_or_else(|| E::custom(format_args!("`{}` = {v:?} is not one of {:?}", self.key, self.names)))
        }
    }

    /// The value of `selection`, as its index in [`SelectionMode::NAMES`] (the table's ε is a key
    /// of its own, so the mode is assembled after the whole table is read).
    struct Selection(usize);
    impl<'de> Deserialize<'de> for Selection {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            d.deserialize_str(OneOf { key: "selection", names: &SelectionMode::NAMES }).map(Selection)
        }
    }

    struct Space(usize);
    impl<'de> Deserialize<'de> for Space {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            d.deserialize_str(OneOf { key: "space", names: &CorridorSpace::NAMES }).map(Space)
        }
    }

    /// The table as written; the field names are [`CorridorSpec::KEYS`] (tested).
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Table {
        selection: Selection,
        #[serde(default)]
        rdp_epsilon: Option<f64>,
        space: Space,
        sigma: f64,
        k: usize,
    }

    /// The table as [`CorridorSpec::write_toml`] writes it.
    #[derive(Serialize)]
    struct Written {
        selection: &'static str,
        #[serde(skip_serializing_if = "Option::is_none")]
        rdp_epsilon: Option<f64>,
        space: &'static str,
        sigma: f64,
        k: usize,
    }

    impl Serialize for CorridorSpec {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Written { selection: self.selection.name(), rdp_epsilon: self.rdp_epsilon(), space: self.space.name(), sigma: self.sigma, k: self.k }.serialize(s)
        }
    }

    impl<'de> Deserialize<'de> for CorridorSpec {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let t = Table::deserialize(d)?;
            let selection = SelectionMode::NAMES[t.selection.0];
            let space = CorridorSpace::NAMES[t.space.0];
            CorridorSpec::from_keys(selection, t.rdp_epsilon, space, t.sigma, t.k).map_err(D::Error::custom)
        }
    }
}
