//! The run-time corridor monitor (docs/method.md, "what the executor checks").
//!
//! Per chunk: the chunk's own width δ_chunk (its planned Δp against the polyline through the
//! anchor increments the policy predicted) is checked against a ceiling; the anchor steps are
//! found by running the same selection on the planned Δp. Per executed chunk step: the
//! realized increment's distance to the predicted-anchor polyline against
//! `max(δ_min, α·δ_chunk)`, and at anchor steps the realized cumulative displacement against the
//! planned one (the run-time analogue of `L_cons`). A verdict turns sustained after N
//! consecutive outside checks. Everything is fixed-size; nothing allocates.

use crate::anchors::{AnchorError, AnchorSelector, SelectionMode};
use crate::geom::{add, is_finite3, norm, sub, Polyline, V3};
use crate::width::width_raw;
use crate::width::CorridorSpace;
use crate::{K_MAX, T_MAX};

/// Monitor tolerances (metres unless noted).
///
/// With the `serde` feature it reads and writes the executor's `[monitor]` table: every key
/// optional (its default), unknown keys refused, and the selection as two keys,
/// `selection = "rdp" | "uniform"` and `rdp_epsilon` (used with `"rdp"`; accepted with
/// `"uniform"`, where it must still be finite and ≥ 0, and written as
/// [`DEFAULT_RDP_EPSILON`](crate::DEFAULT_RDP_EPSILON) so the table always has every key).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MonitorConfig {
    /// A chunk whose own δ exceeds this is rejected: the action head disagrees with its own
    /// backbone.
    pub delta_ceiling: f64,
    /// Floor of the per-step increment tolerance.
    pub delta_min: f64,
    /// Increment tolerance = `max(delta_min, alpha · δ_chunk)`.
    pub alpha: f64,
    /// Floor of the cumulative-drift tolerance at anchor steps.
    pub drift_min: f64,
    /// Drift tolerance = `drift_min + drift_frac · ‖planned cumulative displacement‖`.
    pub drift_frac: f64,
    /// At acceptance, the largest difference between a chunk's commanded Δpos and its declared
    /// planned Δp, per step and accumulated over the chunk, whatever its length: no accepted
    /// chunk commands a waypoint farther than this from its declared plan. Applied by the
    /// executor's acceptance (the monitor checks the plan it was given); not calibrated (a
    /// bundle's `[monitor]` floors do not change it).
    pub plan_max: f64,
    /// Also check the drift every this many executed steps (0: only at anchor steps). The
    /// anchor steps of a nearly straight chunk bunch up at its start (the DP's ties break
    /// early), so a periodic check keeps a blocked arm from going unnoticed until the end.
    pub drift_every: u32,
    /// Consecutive outside increment checks (one per chunk step) that make a sustained
    /// violation (≥ 1).
    pub sustain_checks: u32,
    /// Consecutive outside drift checks (one per anchor step, so a few per chunk) that make a
    /// sustained violation (≥ 1). Counted apart from the increment checks: the steps between
    /// two anchors would otherwise reset a drift that never went away.
    pub drift_sustain_checks: u32,
    /// Corridor scale σ applied to δ_chunk.
    pub sigma: f64,
    /// How anchor steps are found on the planned Δp.
    pub selection: SelectionMode,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            delta_ceiling: 0.02,
            delta_min: 0.01,
            alpha: 2.0,
            drift_min: 0.02,
            drift_frac: 0.1,
            plan_max: 0.02,
            drift_every: 5,
            sustain_checks: 3,
            drift_sustain_checks: 1,
            sigma: 1.0,
            selection: SelectionMode::default(),
        }
    }
}

/// Monitor errors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MonitorError {
    /// A tolerance negative/non-finite, or `sustain_checks` = 0.
    BadConfig,
    /// T or K out of range, or K > T.
    BadShape,
    /// A non-finite planned increment, anchor or position.
    NonFinite,
    /// The chunk's own δ exceeds the ceiling.
    CeilingExceeded {
        /// The chunk's δ.
        delta: f64,
        /// The configured ceiling.
        ceiling: f64,
    },
    /// Anchor-step selection failed on the planned Δp.
    Selection(AnchorError),
    /// `observe` without a loaded chunk.
    NoChunk,
    /// `observe` past the chunk's last step, or a start step ≥ T.
    PastEnd,
}

impl core::fmt::Display for MonitorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::BadConfig => write!(f, "monitor config: tolerances must be finite and >= 0, sustain_checks >= 1"),
            Self::BadShape => write!(f, "chunk shape out of range (1 <= K <= T, T <= T_MAX, K <= K_MAX)"),
            Self::NonFinite => write!(f, "non-finite value"),
            Self::CeilingExceeded { delta, ceiling } => {
                write!(f, "chunk leaves its own anchors: delta {delta:.4} m > ceiling {ceiling:.4} m")
            }
            Self::Selection(e) => write!(f, "anchor-step selection: {e}"),
            Self::NoChunk => write!(f, "no chunk loaded"),
            Self::PastEnd => write!(f, "step past the end of the chunk"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for MonitorError {}

/// A chunk's own corridor, as the monitor sees it before execution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkAssessment {
    /// δ_chunk: σ · worst distance of the planned Δp to the predicted-anchor polyline.
    pub delta: f64,
    /// 0-based step of that worst distance.
    pub argmax: usize,
    /// The per-step increment tolerance `max(δ_min, α·δ_chunk)`.
    pub tolerance: f64,
    anchor_steps: [u16; K_MAX],
    k: usize,
}

impl ChunkAssessment {
    /// Anchor steps found on the planned Δp (0-based, the last one T − 1).
    pub fn anchor_steps(&self) -> &[u16] {
        &self.anchor_steps[..self.k]
    }
}

/// Outcome of one check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Within both tolerances; the consecutive counter is reset.
    Inside,
    /// Outside, but not yet sustained.
    Outside {
        /// Consecutive outside increment checks so far.
        consecutive: u32,
    },
    /// Outside `sustain_checks` increment checks in a row, or `drift_sustain_checks` drift
    /// checks in a row: fall back.
    Sustained,
}

/// One chunk-step check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepCheck {
    /// 0-based chunk step just completed.
    pub step: usize,
    /// Distance of the realized increment to the predicted-anchor polyline.
    pub increment_distance: f64,
    /// Tolerance it was held to.
    pub tolerance: f64,
    /// At anchor steps (and every `drift_every` steps): ‖realized − planned‖ of the cumulative
    /// displacement since the chunk's start step.
    pub drift: Option<f64>,
    /// Tolerance the drift was held to (0 when `drift` is `None`).
    pub drift_tolerance: f64,
    /// The verdict.
    pub verdict: Verdict,
}

/// The run-time corridor monitor. `new`/`load` do all the work that sizes things; `observe` is
/// O(K) and allocation-free.
///
/// # Example
/// ```rust
/// use corridor::{CorridorMonitor, MonitorConfig, Verdict, V3};
///
/// // A chunk's planned Δp (10 steps of 5 mm along x) and the anchor increments the policy
/// // predicted for it.
/// let planned: Vec<V3> = vec![[0.005, 0.0, 0.0]; 10];
/// let anchors: Vec<V3> = vec![[0.005, 0.0, 0.0]; 2];
/// let mut mon = CorridorMonitor::new(MonitorConfig::default())?;
/// let mut p = [0.4, 0.0, 0.3]; // the EE where the chunk starts
/// let a = mon.load(&planned, &anchors, 0, p)?;
/// assert!(a.delta < 1e-9); // a straight chunk lies on its own anchor polyline
///
/// // The arm follows the plan: every check is inside.
/// for d in &planned[..5] {
///     p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
///     assert_eq!(mon.observe(p)?.verdict, Verdict::Inside);
/// }
/// // Then something pushes it 3 cm sideways per step: three checks in a row outside the
/// // tolerance (`sustain_checks`) make a sustained violation, and the executor falls back.
/// let mut last = Verdict::Inside;
/// for _ in 0..3 {
///     p = [p[0] + 0.005, p[1] + 0.03, p[2]];
///     last = mon.observe(p)?.verdict;
/// }
/// assert_eq!(last, Verdict::Sustained);
/// # Ok::<(), corridor::MonitorError>(())
/// ```
#[derive(Clone, Debug)]
pub struct CorridorMonitor {
    cfg: MonitorConfig,
    sel: AnchorSelector,
    planned: [V3; T_MAX],
    t: usize,
    polyline: Option<Polyline>,
    assessment: Option<ChunkAssessment>,
    next_step: usize,
    start_pos: V3,
    prev_pos: V3,
    planned_cum: V3,
    next_anchor: usize,
    executed: u32,
    consecutive: u32,
    consecutive_drift: u32,
}

impl CorridorMonitor {
    /// A monitor with `cfg`; checks the configuration.
    pub fn new(cfg: MonitorConfig) -> Result<Self, MonitorError> {
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        let eps_ok = match cfg.selection {
            SelectionMode::Rdp { epsilon } => ok(epsilon),
            SelectionMode::Uniform => true,
        };
        if !(ok(cfg.delta_ceiling) && ok(cfg.delta_min) && ok(cfg.alpha) && ok(cfg.drift_min) && ok(cfg.drift_frac) && ok(cfg.plan_max) && ok(cfg.sigma))
            || cfg.sustain_checks == 0
            || cfg.drift_sustain_checks == 0
            || !eps_ok
        {
            return Err(MonitorError::BadConfig);
        }
        Ok(Self {
            cfg,
            sel: AnchorSelector::new(),
            planned: [[0.0; 3]; T_MAX],
            t: 0,
            polyline: None,
            assessment: None,
            next_step: 0,
            start_pos: [0.0; 3],
            prev_pos: [0.0; 3],
            planned_cum: [0.0; 3],
            next_anchor: 0,
            executed: 0,
            consecutive: 0,
            consecutive_drift: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MonitorConfig {
        &self.cfg
    }

    /// Assess a chunk (planned Δp, T×3; predicted anchor increments, K×3) without loading it:
    /// its δ against the ceiling, its tolerance and its anchor steps. Rejections are errors.
    pub fn assess(&mut self, planned: &[V3], anchors: &[V3]) -> Result<ChunkAssessment, MonitorError> {
        let (t, k) = (planned.len(), anchors.len());
        if t == 0 || t > T_MAX || k == 0 || k > K_MAX || k > t {
            return Err(MonitorError::BadShape);
        }
        if !planned.iter().chain(anchors).all(|p| is_finite3(*p)) {
            return Err(MonitorError::NonFinite);
        }
        let w = width_raw(planned, anchors, CorridorSpace::Increment);
        let delta = self.cfg.sigma * w.delta;
        if delta > self.cfg.delta_ceiling {
            return Err(MonitorError::CeilingExceeded { delta, ceiling: self.cfg.delta_ceiling });
        }
        let s = self.sel.select(planned, k, self.cfg.selection).map_err(MonitorError::Selection)?;
        let mut anchor_steps = [0u16; K_MAX];
        anchor_steps[..k].copy_from_slice(s.indices());
        Ok(ChunkAssessment {
            delta,
            argmax: w.argmax,
            tolerance: self.cfg.delta_min.max(self.cfg.alpha * delta),
            anchor_steps,
            k,
        })
    }

    /// Assess and load a chunk for execution from step `start_step` (the steps before it were
    /// dropped as late), with the EE at `start_pos`. On error the previous chunk stays loaded.
    /// The consecutive-violation count carries over: a stream of fresh chunks cannot hide a
    /// violation that persists across them.
    pub fn load(&mut self, planned: &[V3], anchors: &[V3], start_step: usize, start_pos: V3) -> Result<ChunkAssessment, MonitorError> {
        if !is_finite3(start_pos) {
            return Err(MonitorError::NonFinite);
        }
        let a = self.assess(planned, anchors)?;
        if start_step >= planned.len() {
            return Err(MonitorError::PastEnd);
        }
        let polyline = Polyline::new(anchors).ok_or(MonitorError::BadShape)?;
        self.planned[..planned.len()].copy_from_slice(planned);
        self.t = planned.len();
        self.polyline = Some(polyline);
        self.assessment = Some(a);
        self.next_step = start_step;
        self.start_pos = start_pos;
        self.prev_pos = start_pos;
        self.planned_cum = [0.0; 3];
        self.next_anchor = a.anchor_steps().iter().position(|&s| s as usize >= start_step).unwrap_or(a.k);
        self.executed = 0;
        Ok(a)
    }

    /// The loaded chunk's assessment.
    pub fn current(&self) -> Option<&ChunkAssessment> {
        self.assessment.as_ref()
    }

    /// Next chunk step `observe` expects (0-based).
    pub fn next_step(&self) -> usize {
        self.next_step
    }

    /// The EE reached `pos` at the end of the next chunk step: check it.
    pub fn observe(&mut self, pos: V3) -> Result<StepCheck, MonitorError> {
        let (Some(a), Some(pl)) = (self.assessment.as_ref(), self.polyline.as_ref()) else {
            return Err(MonitorError::NoChunk);
        };
        if self.next_step >= self.t {
            return Err(MonitorError::PastEnd);
        }
        if !is_finite3(pos) {
            return Err(MonitorError::NonFinite);
        }
        let step = self.next_step;
        let inc = sub(pos, self.prev_pos);
        let increment_distance = pl.project(inc).dist;
        let tolerance = a.tolerance;
        let inc_out = increment_distance > tolerance;
        self.consecutive = if inc_out { self.consecutive.saturating_add(1) } else { 0 };
        self.planned_cum = add(self.planned_cum, self.planned[step]);
        let (mut drift, mut drift_tolerance, mut drift_out) = (None, 0.0, false);
        let at_anchor = self.next_anchor < a.k && a.anchor_steps[self.next_anchor] as usize == step;
        if at_anchor {
            self.next_anchor += 1;
        }
        self.executed += 1;
        let periodic = self.cfg.drift_every > 0 && self.executed.is_multiple_of(self.cfg.drift_every);
        if at_anchor || periodic {
            let realized = sub(pos, self.start_pos);
            let d = norm(sub(realized, self.planned_cum));
            let tol = self.cfg.drift_min + self.cfg.drift_frac * norm(self.planned_cum);
            drift_out = d > tol;
            self.consecutive_drift = if drift_out { self.consecutive_drift.saturating_add(1) } else { 0 };
            drift = Some(d);
            drift_tolerance = tol;
        }
        let verdict = if !(inc_out || drift_out) {
            Verdict::Inside
        } else if self.consecutive >= self.cfg.sustain_checks || (drift_out && self.consecutive_drift >= self.cfg.drift_sustain_checks) {
            Verdict::Sustained
        } else {
            Verdict::Outside { consecutive: self.consecutive }
        };
        self.prev_pos = pos;
        self.next_step += 1;
        Ok(StepCheck { step, increment_distance, tolerance, drift, drift_tolerance, verdict })
    }

    /// Forget the loaded chunk and the violation count (after a fallback, or a reset).
    pub fn reset(&mut self) {
        self.assessment = None;
        self.polyline = None;
        self.t = 0;
        self.next_step = 0;
        self.consecutive = 0;
        self.consecutive_drift = 0;
    }

    /// Consecutive outside checks so far.
    pub fn consecutive_outside(&self) -> u32 {
        self.consecutive
    }
}

#[cfg(feature = "serde")]
mod table {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use super::{MonitorConfig, SelectionMode};
    use crate::anchors::{ModeName, DEFAULT_RDP_EPSILON};
    use crate::spec::CorridorSpecError;

    /// The `[monitor]` table as written: [`MonitorConfig`]'s fields in its order, the selection
    /// as its name and ε.
    #[derive(Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Table {
        delta_ceiling: f64,
        delta_min: f64,
        alpha: f64,
        drift_min: f64,
        drift_frac: f64,
        plan_max: f64,
        drift_every: u32,
        sustain_checks: u32,
        drift_sustain_checks: u32,
        sigma: f64,
        selection: ModeName,
        rdp_epsilon: f64,
    }

    impl From<MonitorConfig> for Table {
        fn from(m: MonitorConfig) -> Self {
            let rdp_epsilon = match m.selection {
                SelectionMode::Rdp { epsilon } => epsilon,
                SelectionMode::Uniform => DEFAULT_RDP_EPSILON,
            };
            Self {
                delta_ceiling: m.delta_ceiling,
                delta_min: m.delta_min,
                alpha: m.alpha,
                drift_min: m.drift_min,
                drift_frac: m.drift_frac,
                plan_max: m.plan_max,
                drift_every: m.drift_every,
                sustain_checks: m.sustain_checks,
                drift_sustain_checks: m.drift_sustain_checks,
                sigma: m.sigma,
                selection: ModeName::of(m.selection),
                rdp_epsilon,
            }
        }
    }

    impl Default for Table {
        fn default() -> Self {
            MonitorConfig::default().into()
        }
    }

    impl Serialize for MonitorConfig {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            Table::from(*self).serialize(s)
        }
    }

    impl<'de> Deserialize<'de> for MonitorConfig {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let t = Table::deserialize(d)?;
            let selection = t.selection.mode(t.rdp_epsilon);
            // Unused with "uniform", but a value no selection could use is still a mistake.
            // (With "rdp" the user of the table checks ε in its own domain, naming its key.)
            if selection == SelectionMode::Uniform && !(t.rdp_epsilon.is_finite() && t.rdp_epsilon >= 0.0) {
                return Err(serde::de::Error::custom(CorridorSpecError::BadEpsilon { epsilon: t.rdp_epsilon }));
            }
            Ok(MonitorConfig {
                delta_ceiling: t.delta_ceiling,
                delta_min: t.delta_min,
                alpha: t.alpha,
                drift_min: t.drift_min,
                drift_frac: t.drift_frac,
                plan_max: t.plan_max,
                drift_every: t.drift_every,
                sustain_checks: t.sustain_checks,
                drift_sustain_checks: t.drift_sustain_checks,
                sigma: t.sigma,
                selection,
            })
        }
    }
}
