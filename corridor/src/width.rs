//! Corridor width δ (docs/method.md): the scaled worst distance of a chunk's Δp sequence to the
//! polyline of its anchors.

use crate::geom::{add, Polyline, PolylineProjection, V3};
use crate::{K_MAX, T_MAX};

/// Which space the corridor lives in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CorridorSpace {
    /// The paper's definition (default): each per-step increment `Δp_τ` against the polyline
    /// through the K anchor increments `Δp_{τ_1}, …, Δp_{τ_K}`.
    #[default]
    Increment,
    /// Ablation: each cumulative point `P_τ` against the polyline `0, P_{τ_1}, …, P_{τ_K}`.
    Position,
}

impl CorridorSpace {
    /// The spellings of the spaces (config files, the Python API), in declaration order.
    pub const NAMES: [&'static str; 2] = ["increment", "position"];
    /// Every space, in the order of [`Self::NAMES`].
    pub const ALL: [Self; 2] = [Self::Increment, Self::Position];

    /// `"increment"` or `"position"`.
    pub const fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The space spelled `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::NAMES.iter().position(|n| *n == name).map(|i| Self::ALL[i])
    }
}

/// Errors of the width and loss functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CorridorError {
    /// T = 0 or T > `T_MAX`.
    BadSteps {
        /// The T given.
        t: usize,
    },
    /// K = 0 or K > `K_MAX`.
    BadAnchorCount {
        /// The K given.
        k: usize,
    },
    /// Two buffers that must have the same length do not.
    LengthMismatch,
    /// An anchor index ≥ T, or indices not strictly increasing.
    BadAnchorIndex {
        /// Position in the anchor list.
        anchor: usize,
    },
    /// A non-finite input value.
    NonFinite,
    /// σ or β negative or not finite (β must be > 0).
    BadParameter,
}

impl core::fmt::Display for CorridorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::BadSteps { t } => write!(f, "T = {t} is not in 1..={T_MAX}"),
            Self::BadAnchorCount { k } => write!(f, "K = {k} is not in 1..={K_MAX}"),
            Self::LengthMismatch => write!(f, "buffer lengths disagree"),
            Self::BadAnchorIndex { anchor } => {
                write!(f, "anchor {anchor}: index out of range or not strictly increasing")
            }
            Self::NonFinite => write!(f, "non-finite input"),
            Self::BadParameter => write!(f, "bad parameter (sigma >= 0, beta > 0, finite)"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for CorridorError {}

/// A measured corridor width.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Width {
    /// `σ · max_τ dist(...)`.
    pub delta: f64,
    /// 0-based step index of the arg-max (first one on ties).
    pub argmax: usize,
    /// The arg-max point's projection onto the polyline (unscaled).
    pub proj: PolylineProjection,
    /// The arg-max query point itself (increment or cumulative point, per the space).
    pub point: V3,
}

/// Check `t`, `k` and that `anchors` are strictly increasing indices below T.
pub(crate) fn check_anchors(t: usize, anchors: &[u16]) -> Result<(), CorridorError> {
    if t == 0 || t > T_MAX {
        return Err(CorridorError::BadSteps { t });
    }
    if anchors.is_empty() || anchors.len() > K_MAX {
        return Err(CorridorError::BadAnchorCount { k: anchors.len() });
    }
    let mut prev: i32 = -1;
    for (j, &a) in anchors.iter().enumerate() {
        if a as usize >= t || (a as i32) <= prev {
            return Err(CorridorError::BadAnchorIndex { anchor: j });
        }
        prev = a as i32;
    }
    Ok(())
}

/// The ground-truth anchor polyline of `gt` at `anchors`, in `space`; returns its vertex count.
pub(crate) fn anchor_polyline(gt: &[V3], anchors: &[u16], space: CorridorSpace, out: &mut [V3; K_MAX + 1]) -> usize {
    match space {
        CorridorSpace::Increment => {
            for (j, &a) in anchors.iter().enumerate() {
                out[j] = gt[a as usize];
            }
            anchors.len()
        }
        CorridorSpace::Position => {
            out[0] = [0.0; 3];
            let mut acc = [0.0; 3];
            let mut next = 0usize;
            for (i, d) in gt.iter().enumerate() {
                acc = add(acc, *d);
                if next < anchors.len() && anchors[next] as usize == i {
                    out[next + 1] = acc;
                    next += 1;
                }
            }
            anchors.len() + 1
        }
    }
}

/// Width of the points of `dp` (per the space) against an explicit polyline `vertices`,
/// unscaled by σ. Assumes validated, finite input with 1 ≤ vertices ≤ K_MAX + 1.
#[inline(always)]
pub(crate) fn width_raw(dp: &[V3], vertices: &[V3], space: CorridorSpace) -> Width {
    let empty = Width { delta: 0.0, argmax: 0, proj: PolylineProjection { dist: 0.0, segment: 0, t: 0.0, closest: [0.0; 3] }, point: [0.0; 3] };
    let Some(pl) = Polyline::new(vertices) else { return empty };
    // Squared distances only, segment-major: the points are independent, so the inner loop
    // pipelines (a point-major scan is one long min-chain per point and runs latency-bound).
    // The arg-max point is projected once at the end.
    let t = dp.len().min(T_MAX);
    let (mut xs, mut ys, mut zs) = ([0.0; T_MAX], [0.0; T_MAX], [0.0; T_MAX]);
    let mut acc = [0.0; 3];
    for (i, d) in dp[..t].iter().enumerate() {
        let p = match space {
            CorridorSpace::Increment => *d,
            CorridorSpace::Position => {
                acc = add(acc, *d);
                acc
            }
        };
        (xs[i], ys[i], zs[i]) = (p[0], p[1], p[2]);
    }
    let mut d2 = [f64::INFINITY; T_MAX];
    pl.dist2_many_soa(&xs[..t], &ys[..t], &zs[..t], &mut d2[..t]);
    // Max first (branch-free), then the first index holding it: same arg-max, no
    // mispredicted branch per point.
    let best = d2[..t].iter().fold(-1.0f64, |m, &x| if x > m { x } else { m });
    let argmax = d2[..t].iter().position(|&x| x == best).unwrap_or(0);
    let point = [xs[argmax], ys[argmax], zs[argmax]];
    if dp.is_empty() {
        return empty;
    }
    let proj = pl.project(point);
    Width { delta: proj.dist, argmax, proj, point }
}

#[inline(always)]
pub(crate) fn all_finite(v: &[V3]) -> bool {
    // Exponent bits all ones ⇔ inf or NaN. An OR over integer tests vectorizes; a short-circuit
    // `all(is_finite)` over 3·T floats did not, and cost as much as the width scans.
    const EXP: u64 = 0x7ff0_0000_0000_0000;
    let mut bad = 0u64;
    for p in v {
        for x in p {
            bad |= ((x.to_bits() & EXP) == EXP) as u64;
        }
    }
    bad == 0
}

/// δ of `dp` against the anchor polyline of `gt` at `anchors` (`δ(Ã)` when `dp` is the
/// prediction, `δ(A)` when `dp` is `gt` itself), scaled by `sigma`.
///
/// # Example
/// ```rust
/// use corridor::{corridor_width, CorridorSpace};
///
/// let gt = [[0.01, 0.0, 0.0]; 4];
/// let mut dp = gt;
/// dp[2] = [0.01, 0.002, 0.0]; // 2 mm off the ground truth's increments at step 2
/// let w = corridor_width(&dp, &gt, &[3], CorridorSpace::Increment, 1.0)?;
/// assert!((w.delta - 0.002).abs() < 1e-12);
/// assert_eq!(w.argmax, 2);
/// # Ok::<(), corridor::CorridorError>(())
/// ```
pub fn corridor_width(dp: &[V3], gt: &[V3], anchors: &[u16], space: CorridorSpace, sigma: f64) -> Result<Width, CorridorError> {
    if dp.len() != gt.len() {
        return Err(CorridorError::LengthMismatch);
    }
    check_anchors(dp.len(), anchors)?;
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(CorridorError::BadParameter);
    }
    if !all_finite(dp) || !all_finite(gt) {
        return Err(CorridorError::NonFinite);
    }
    let mut verts = [[0.0; 3]; K_MAX + 1];
    let n = anchor_polyline(gt, anchors, space, &mut verts);
    let mut w = width_raw(dp, &verts[..n], space);
    w.delta *= sigma;
    Ok(w)
}

/// δ of `dp` against an explicit polyline (the run-time check: a chunk's Δp against the
/// anchor increments the policy predicted). Increment space, scaled by `sigma`.
pub fn width_to_polyline(dp: &[V3], vertices: &[V3], sigma: f64) -> Result<Width, CorridorError> {
    if dp.is_empty() || dp.len() > T_MAX {
        return Err(CorridorError::BadSteps { t: dp.len() });
    }
    if vertices.is_empty() || vertices.len() > K_MAX + 1 {
        return Err(CorridorError::BadAnchorCount { k: vertices.len() });
    }
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(CorridorError::BadParameter);
    }
    if !all_finite(dp) || !all_finite(vertices) {
        return Err(CorridorError::NonFinite);
    }
    let mut w = width_raw(dp, vertices, CorridorSpace::Increment);
    w.delta *= sigma;
    Ok(w)
}
