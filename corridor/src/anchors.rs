//! Ground-truth anchor selection (docs/method.md): Ramer–Douglas–Peucker prunes the candidates,
//! a dynamic-programming minimax picks exactly K of them.
//!
//! Indices here are **0-based step indices** `i = τ − 1` into the chunk's T steps, so the last
//! anchor is always `T − 1` (the paper's `τ_K = T`). Internally the DP works on the cumulative
//! points `P_0 = 0, P_1, …, P_T`, where step `i` ends at point `i + 1`.

use crate::geom::{add, inv_len2, is_finite3, norm, seg_d2, sub, V3};
use crate::{K_MAX, T_MAX};


/// Relative tolerance under which two selections' errors count as equal (the tie rule picks
/// among them): far above round-off in the errors, far below any difference that matters.
pub const TIE_RTOL: f64 = 1e-9;

/// The RDP tolerance (m) used wherever none is configured: the run-time monitor's default, the
/// training data's anchor labels, the scripted expert's and the recorder's chunks, and the
/// Python defaults (exported by the extension as `DEFAULT_RDP_EPSILON`). 1 mm: far below the
/// corridor's tolerances, so RDP only prunes points that a K-anchor polyline cannot use.
pub const DEFAULT_RDP_EPSILON: f64 = 0.001;

/// How anchors are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SelectionMode {
    /// RDP with tolerance `epsilon` (metres, ≥ 0) prunes, DP minimax selects. `epsilon = 0`
    /// makes every index a candidate: the global minimax optimum.
    Rdp {
        /// RDP tolerance.
        epsilon: f64,
    },
    /// The paper's uniform ablation: `τ_k = round(k·T/K)` (half rounds up).
    Uniform,
}

impl Default for SelectionMode {
    /// RDP with [`DEFAULT_RDP_EPSILON`].
    fn default() -> Self {
        Self::Rdp { epsilon: DEFAULT_RDP_EPSILON }
    }
}

impl SelectionMode {
    /// The spellings of the modes (config files, the Python API), indexed by [`Self::name`]'s order.
    pub const NAMES: [&'static str; 2] = ["rdp", "uniform"];

    /// `"rdp"` or `"uniform"`.
    pub const fn name(&self) -> &'static str {
        match self {
            Self::Rdp { .. } => Self::NAMES[0],
            Self::Uniform => Self::NAMES[1],
        }
    }

    /// The mode spelled `name`; `epsilon` is used by `"rdp"` only. The value is not checked
    /// here (selection reports [`AnchorError::BadEpsilon`]).
    pub fn from_name(name: &str, epsilon: f64) -> Option<Self> {
        match name {
            n if n == Self::NAMES[0] => Some(Self::Rdp { epsilon }),
            n if n == Self::NAMES[1] => Some(Self::Uniform),
            _ => None,
        }
    }
}

/// A mode's spelling without its ε, for the configuration tables (which carry ε as a key of its
/// own): its index in [`SelectionMode::NAMES`]. An unknown spelling is serde's "unknown variant"
/// error, naming the choices.
#[cfg(feature = "serde")]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ModeName(pub(crate) usize);

#[cfg(feature = "serde")]
impl ModeName {
    /// `mode`'s spelling.
    pub(crate) const fn of(mode: SelectionMode) -> Self {
        match mode {
            SelectionMode::Rdp { .. } => Self(0),
            SelectionMode::Uniform => Self(1),
        }
    }

    /// The mode, with `epsilon` for RDP.
    pub(crate) fn mode(self, epsilon: f64) -> SelectionMode {
        if self.0 == 0 {
            SelectionMode::Rdp { epsilon }
        } else {
            SelectionMode::Uniform
        }
    }
}

#[cfg(feature = "serde")]
impl serde::Serialize for ModeName {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(SelectionMode::NAMES[self.0])
    }
}

#[cfg(feature = "serde")]
impl<'de> serde::Deserialize<'de> for ModeName {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = ModeName;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                write!(f, "one of {:?}", SelectionMode::NAMES)
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<ModeName, E> {
                SelectionMode::NAMES.iter().position(|n| *n == v).map(ModeName).ok_or_else(|| E::unknown_variant(v, &SelectionMode::NAMES))
            }
        }
        d.deserialize_str(V)
    }
}

/// Why a selection could not be made. Every input gets either a selection or one of these.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnchorError {
    /// T = 0.
    EmptyTrajectory,
    /// T > `T_MAX`.
    TooManySteps {
        /// The T given.
        t: usize,
    },
    /// K = 0 or K > `K_MAX`.
    BadAnchorCount {
        /// The K given.
        k: usize,
    },
    /// K > T: there are not K distinct steps to choose.
    MoreAnchorsThanSteps {
        /// The K given.
        k: usize,
        /// The T given.
        t: usize,
    },
    /// A non-finite displacement at this step.
    NonFinite {
        /// 0-based step index.
        step: usize,
    },
    /// `epsilon` negative or not finite.
    BadEpsilon,
    /// A batch buffer whose length disagrees with B, T, K.
    LengthMismatch,
}

impl core::fmt::Display for AnchorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::EmptyTrajectory => write!(f, "empty trajectory (T = 0)"),
            Self::TooManySteps { t } => write!(f, "T = {t} exceeds T_MAX = {T_MAX}"),
            Self::BadAnchorCount { k } => write!(f, "K = {k} is not in 1..={K_MAX}"),
            Self::MoreAnchorsThanSteps { k, t } => write!(f, "K = {k} anchors exceed T = {t} steps"),
            Self::NonFinite { step } => write!(f, "non-finite displacement at step {step}"),
            Self::BadEpsilon => write!(f, "RDP epsilon must be finite and >= 0"),
            Self::LengthMismatch => write!(f, "buffer lengths disagree with B, T, K"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for AnchorError {}

/// The K selected anchors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnchorSelection {
    k: usize,
    indices: [u16; K_MAX],
    /// Achieved worst-case distance of the dense cumulative trajectory to the anchor polyline
    /// `0, P_{τ_1}, …, P_{τ_K}`, each point against the segment spanning it (metres).
    pub max_error: f64,
    /// Number of candidate indices the DP searched (RDP survivors, or T when it fell back).
    pub candidates: usize,
}

impl AnchorSelection {
    /// The selected 0-based step indices, strictly increasing, the last one `T − 1`.
    pub fn indices(&self) -> &[u16] {
        &self.indices[..self.k]
    }
    /// K.
    pub fn k(&self) -> usize {
        self.k
    }
}

/// Reusable workspace for anchor selection (≈ 40 KB, sized for `T_MAX`/`K_MAX` at construction,
/// allocation-free afterwards). Keep one per thread.
///
/// # Example
/// ```rust
/// use corridor::{AnchorSelector, SelectionMode, V3};
///
/// // A chunk of 50 steps: 30 forward at 8 mm/step, then 20 down at 4 mm/step.
/// let dp: Vec<V3> = (0..50).map(|i| if i < 30 { [0.008, 0.0, 0.0] } else { [0.0, 0.0, -0.004] }).collect();
/// let mut sel = AnchorSelector::new(); // at start-up; `select` allocates nothing
/// let s = sel.select(&dp, 2, SelectionMode::Rdp { epsilon: 1e-3 })?;
/// // The corner and the end: the polyline through them is the path itself.
/// assert_eq!(s.indices(), &[29, 49]);
/// assert!(s.max_error < 1e-9);
/// // K > T is an error, not a padded selection.
/// assert!(sel.select(&dp[..2], 3, SelectionMode::Uniform).is_err());
/// # Ok::<(), corridor::AnchorError>(())
/// ```
#[derive(Clone, Debug)]
pub struct AnchorSelector {
    pts: [V3; T_MAX + 1],
    keep: [bool; T_MAX + 1],
    stack: [(u16, u16); T_MAX + 1],
    nodes: [u16; T_MAX + 1],
    cost: [[f64; T_MAX + 1]; T_MAX + 1],
    f: [[f64; T_MAX + 1]; K_MAX + 1],
}

impl Default for AnchorSelector {
    fn default() -> Self {
        Self::new()
    }
}

/// Worst distance of the points strictly between `lo` and `hi` to the segment `P_lo → P_hi`.
#[inline]
fn span_cost(pts: &[V3], lo: usize, hi: usize) -> f64 {
    let a = pts[lo];
    let ab = sub(pts[hi], a);
    let inv = inv_len2(ab);
    let mut worst2 = 0.0f64;
    for p in &pts[lo + 1..hi] {
        let d2 = seg_d2(*p, a, ab, inv).0;
        if d2 > worst2 {
            worst2 = d2;
        }
    }
    libm::sqrt(worst2)
}

/// Cumulative points `P_0 = 0, …, P_T` of `dp` into `out`; checks finiteness.
fn cumulative(dp: &[V3], out: &mut [V3]) -> Result<(), AnchorError> {
    out[0] = [0.0; 3];
    for (i, d) in dp.iter().enumerate() {
        if !is_finite3(*d) {
            return Err(AnchorError::NonFinite { step: i });
        }
        out[i + 1] = add(out[i], *d);
    }
    Ok(())
}

/// How an anchor's increment is read off Δp at its step (docs/method.md, "Anchor targets"):
/// the training label, and the anchors a policy without an anchor head derives from its own
/// chunk (docs/method.md, "Policies without an anchor head").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnchorLabel {
    /// `Δp[τ_k]`, the single-step increment at the anchor step (the paper's label).
    Step,
    /// The mean increment over the segment `(τ_{k−1}, τ_k]` (`τ_{−1} = −1`).
    SegmentMean,
}

impl AnchorLabel {
    /// The spellings (the training config's `loss.anchor_target`, the bundle manifest).
    pub const NAMES: [&'static str; 2] = ["step", "segment_mean"];

    /// `"step"` or `"segment_mean"`.
    pub const fn name(&self) -> &'static str {
        match self {
            Self::Step => Self::NAMES[0],
            Self::SegmentMean => Self::NAMES[1],
        }
    }

    /// The label spelled `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            n if n == Self::NAMES[0] => Some(Self::Step),
            n if n == Self::NAMES[1] => Some(Self::SegmentMean),
            _ => None,
        }
    }
}

/// The anchor increments of `dp` at the 0-based anchor steps `idx` (strictly increasing, each
/// `< dp.len()`), written to `out[..idx.len()]`.
pub fn anchor_labels(dp: &[V3], idx: &[u16], label: AnchorLabel, out: &mut [V3]) -> Result<(), AnchorError> {
    if out.len() < idx.len() {
        return Err(AnchorError::LengthMismatch);
    }
    let mut prev: isize = -1;
    for (j, &i) in idx.iter().enumerate() {
        let i = usize::from(i);
        if i >= dp.len() || (i as isize) <= prev {
            return Err(AnchorError::LengthMismatch);
        }
        out[j] = match label {
            AnchorLabel::Step => dp[i],
            AnchorLabel::SegmentMean => {
                let lo = (prev + 1) as usize;
                let mut s = [0.0; 3];
                for d in &dp[lo..=i] {
                    s = add(s, *d);
                }
                let n = (i + 1 - lo) as f64;
                [s[0] / n, s[1] / n, s[2] / n]
            }
        };
        if !is_finite3(out[j]) {
            return Err(AnchorError::NonFinite { step: i });
        }
        prev = i as isize;
    }
    Ok(())
}

/// Worst-case error (as in [`AnchorSelection::max_error`]) of the given anchors on `dp`.
/// `anchors` are 0-based step indices, strictly increasing, ending at `T − 1`; the caller
/// guarantees that (this is the objective the DP minimises, exposed for tests and tooling).
pub fn polyline_error(dp: &[V3], anchors: &[u16]) -> Result<f64, AnchorError> {
    check_sizes(dp.len(), anchors.len())?;
    let mut pts = [[0.0; 3]; T_MAX + 1];
    cumulative(dp, &mut pts)?;
    let mut lo = 0usize;
    let mut worst = 0.0f64;
    for &a in anchors {
        let hi = a as usize + 1;
        if hi <= lo || hi > dp.len() {
            return Err(AnchorError::BadAnchorCount { k: anchors.len() });
        }
        worst = worst.max(span_cost(&pts, lo, hi));
        lo = hi;
    }
    Ok(worst)
}

fn check_sizes(t: usize, k: usize) -> Result<(), AnchorError> {
    if t == 0 {
        return Err(AnchorError::EmptyTrajectory);
    }
    if t > T_MAX {
        return Err(AnchorError::TooManySteps { t });
    }
    if k == 0 || k > K_MAX {
        return Err(AnchorError::BadAnchorCount { k });
    }
    if k > t {
        return Err(AnchorError::MoreAnchorsThanSteps { k, t });
    }
    Ok(())
}

impl AnchorSelector {
    /// A fresh workspace.
    pub const fn new() -> Self {
        Self {
            pts: [[0.0; 3]; T_MAX + 1],
            keep: [false; T_MAX + 1],
            stack: [(0, 0); T_MAX + 1],
            nodes: [0; T_MAX + 1],
            cost: [[0.0; T_MAX + 1]; T_MAX + 1],
            f: [[0.0; T_MAX + 1]; K_MAX + 1],
        }
    }

    /// Select `k` anchors on the per-step displacements `dp` (T×3, T = `dp.len()`).
    pub fn select(&mut self, dp: &[V3], k: usize, mode: SelectionMode) -> Result<AnchorSelection, AnchorError> {
        let t = dp.len();
        check_sizes(t, k)?;
        cumulative(dp, &mut self.pts)?;
        match mode {
            SelectionMode::Uniform => {
                let mut indices = [0u16; K_MAX];
                for (j, slot) in indices.iter_mut().enumerate().take(k) {
                    let kk = j + 1;
                    // round(kk·T/K), half up, as a 1-based τ; strictly increasing because T ≥ K.
                    let tau = (2 * kk * t + k) / (2 * k);
                    *slot = (tau - 1) as u16;
                }
                let max_error = self.error_of(&indices[..k]);
                Ok(AnchorSelection { k, indices, max_error, candidates: k })
            }
            SelectionMode::Rdp { epsilon } => {
                if !(epsilon.is_finite() && epsilon >= 0.0) {
                    return Err(AnchorError::BadEpsilon);
                }
                self.rdp(t, epsilon);
                // Candidate point indices 1..=T that RDP kept; fall back to all when too few.
                let mut m = 0usize;
                self.nodes[0] = 0;
                for n in 1..=t {
                    if self.keep[n] {
                        m += 1;
                        self.nodes[m] = n as u16;
                    }
                }
                if m < k {
                    m = t;
                    for n in 1..=t {
                        self.nodes[n] = n as u16;
                    }
                }
                Ok(self.minimax(m, k))
            }
        }
    }

    fn error_of(&self, anchors: &[u16]) -> f64 {
        let mut lo = 0usize;
        let mut worst = 0.0f64;
        for &a in anchors {
            let hi = a as usize + 1;
            worst = worst.max(span_cost(&self.pts, lo, hi));
            lo = hi;
        }
        worst
    }

    /// Iterative RDP on `pts[0..=t]` (segment distance), marking kept points in `keep`.
    fn rdp(&mut self, t: usize, epsilon: f64) {
        if epsilon == 0.0 {
            // Every point is a candidate, including those exactly on a chord (distance 0, which
            // the `> ε` test below would drop): ε = 0 is the global optimum.
            self.keep[..=t].fill(true);
            return;
        }
        self.keep[..=t].fill(false);
        self.keep[0] = true;
        self.keep[t] = true;
        let mut top = 0usize;
        if t >= 2 {
            self.stack[0] = (0, t as u16);
            top = 1;
        }
        while top > 0 {
            top -= 1;
            let (lo, hi) = (self.stack[top].0 as usize, self.stack[top].1 as usize);
            let a = self.pts[lo];
            let ab = sub(self.pts[hi], a);
            let inv = inv_len2(ab);
            let mut worst2 = -1.0f64;
            let mut at = lo;
            for n in lo + 1..hi {
                let d2 = seg_d2(self.pts[n], a, ab, inv).0;
                if d2 > worst2 {
                    worst2 = d2;
                    at = n;
                }
            }
            if libm::sqrt(worst2) > epsilon {
                self.keep[at] = true;
                // Pending ranges are disjoint, so at most T of them: the stack cannot overflow.
                if at - lo >= 2 {
                    self.stack[top] = (lo as u16, at as u16);
                    top += 1;
                }
                if hi - at >= 2 {
                    self.stack[top] = (at as u16, hi as u16);
                    top += 1;
                }
            }
        }
    }

    /// DP minimax over `nodes[0..=m]` (node 0 is P_0, node m is P_T) choosing `k` nodes ≥ 1.
    fn minimax(&mut self, m: usize, k: usize) -> AnchorSelection {
        for a in 0..m {
            for b in a + 1..=m {
                self.cost[a][b] = span_cost(&self.pts, self.nodes[a] as usize, self.nodes[b] as usize);
            }
        }
        // f[j][b]: best worst-case error reaching node b with j anchors (b the j-th).
        for b in 1..=m {
            self.f[1][b] = self.cost[0][b];
        }
        for j in 2..=k {
            for b in j..=m {
                let mut best = f64::INFINITY;
                for a in j - 1..b {
                    let v = self.f[j - 1][a].max(self.cost[a][b]);
                    if v < best {
                        best = v;
                    }
                }
                self.f[j][b] = best;
            }
        }
        let opt = self.f[k][m];
        // Ties under a relative tolerance (docs/method.md, "Anchor selection"): selections whose
        // error is within `TIE_RTOL · (opt + extent)` of the optimum count as optimal, so that
        // two selections equal in exact arithmetic are not told apart by round-off.
        let extent = (1..=self.nodes[m] as usize).map(|n| norm(self.pts[n])).fold(0.0, f64::max);
        let bound = opt + TIE_RTOL * (opt + extent);
        // Backtrack under that bound: the earliest feasible predecessor at every level, i.e.
        // among optimal selections the one with the smallest τ_{K−1}, then τ_{K−2}, ….
        let mut indices = [0u16; K_MAX];
        let mut cur = m;
        for j in (2..=k).rev() {
            indices[j - 1] = self.nodes[cur] - 1;
            let mut pick = j - 1;
            for a in j - 1..cur {
                if self.f[j - 1][a] <= bound && self.cost[a][cur] <= bound {
                    pick = a;
                    break;
                }
            }
            cur = pick;
        }
        indices[0] = self.nodes[cur] - 1;
        // The chosen selection's own error (within the bound of the optimum).
        let max_error = self.error_of(&indices[..k]);
        AnchorSelection { k, indices, max_error, candidates: m }
    }
}

/// RDP alone (for tests and tooling): marks in `keep[0..=T]` the cumulative points kept with
/// tolerance `epsilon`; returns how many were kept.
pub fn rdp_keep(dp: &[V3], epsilon: f64, keep: &mut [bool]) -> Result<usize, AnchorError> {
    check_sizes(dp.len(), 1)?;
    if !(epsilon.is_finite() && epsilon >= 0.0) {
        return Err(AnchorError::BadEpsilon);
    }
    let mut sel = AnchorSelector::new();
    cumulative(dp, &mut sel.pts)?;
    sel.rdp(dp.len(), epsilon);
    let t = dp.len();
    keep[..=t].copy_from_slice(&sel.keep[..=t]);
    Ok(keep[..=t].iter().filter(|k| **k).count())
}
