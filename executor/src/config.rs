//! The executor's TOML configuration. Every field has a safe default; unknown keys are errors,
//! so a typo does not silently fall back to a default.

use corridor::{ChunkLimits, CorridorSpace, CorridorSpec, MonitorConfig, SelectionMode};
use serde::{Deserialize, Serialize};

/// Top-level configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExecutorConfig {
    /// Control rate (Hz). The plant's timestep must divide the period.
    pub rate_hz: f64,
    /// Observation (and telemetry) period, the policy's chunk-step rate (ms).
    pub obs_period_ms: f64,
    /// Fraction of the arm's velocity/acceleration/jerk limits the motion generator may use.
    pub limit_scale: f64,
    /// A chunk computed from an observation older than this is rejected (ms).
    pub max_obs_age_ms: f64,
    /// No valid chunk accepted for this long while moving: the policy is stale or gone, stop
    /// (ms). Must exceed the policy's refresh interval plus its latency.
    pub stale_after_ms: f64,
    /// IK iterations per tick for the upcoming waypoints (the first two of a chunk are solved
    /// fully when it is accepted).
    pub ik_iters_per_tick: usize,
    /// Lockstep: request a new chunk when at most this fraction of the plan is left.
    pub request_threshold: f64,
    /// Check realized motion against the corridor (off only for comparisons).
    pub corridor_enabled: bool,
    /// After a start from standstill, chunk steps not checked while the arm accelerates to
    /// the plan's speed (a splice while moving only skips the partial step).
    pub start_grace_steps: usize,
    /// After a start from standstill, the plan's clock ramps from rest to real time over this
    /// long (ms), so the first waypoints ask for no speed step (0: no ramp).
    pub start_ramp_ms: f64,
    /// Per-step chunk bounds.
    pub chunk: ChunkBounds,
    /// Corridor monitor tolerances.
    pub monitor: MonitorSettings,
    /// Fallback state machine.
    pub fallback: FallbackSettings,
    /// iceoryx2 services.
    pub services: ServiceSettings,
    /// Real-time settings (each applied when permitted, a warning when not).
    pub rt: RtSettings,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self {
            rate_hz: 1000.0,
            obs_period_ms: 50.0,
            limit_scale: 0.9,
            max_obs_age_ms: 500.0,
            stale_after_ms: 2000.0,
            ik_iters_per_tick: 10,
            request_threshold: 0.5,
            corridor_enabled: true,
            start_grace_steps: 2,
            start_ramp_ms: 200.0,
            chunk: ChunkBounds::default(),
            monitor: MonitorSettings::default(),
            fallback: FallbackSettings::default(),
            services: ServiceSettings::default(),
            rt: RtSettings::default(),
        }
    }
}

/// Per-step bounds of a chunk (see `corridor::ChunkLimits`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChunkBounds {
    /// Largest EE translation per chunk step (m).
    pub max_step_translation: f64,
    /// Largest EE rotation per chunk step (rad).
    pub max_step_rotation: f64,
    /// Shortest accepted chunk step (ms).
    pub min_step_period_ms: f64,
    /// Longest accepted chunk step (ms).
    pub max_step_period_ms: f64,
}

impl Default for ChunkBounds {
    fn default() -> Self {
        let l = ChunkLimits::default();
        Self {
            max_step_translation: l.max_step_translation,
            max_step_rotation: l.max_step_rotation,
            min_step_period_ms: l.min_step_period_ns as f64 / 1e6,
            max_step_period_ms: l.max_step_period_ns as f64 / 1e6,
        }
    }
}

impl ChunkBounds {
    /// As the core's limits.
    pub fn limits(&self) -> ChunkLimits {
        ChunkLimits {
            max_step_translation: self.max_step_translation,
            max_step_rotation: self.max_step_rotation,
            min_step_period_ns: (self.min_step_period_ms * 1e6) as u64,
            max_step_period_ns: (self.max_step_period_ms * 1e6) as u64,
        }
    }
}

/// Corridor monitor tolerances (see `corridor::MonitorConfig`; metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MonitorSettings {
    /// Reject a chunk whose own δ exceeds this.
    pub delta_ceiling: f64,
    /// Increment tolerance floor.
    pub delta_min: f64,
    /// Increment tolerance = max(delta_min, alpha·δ_chunk).
    pub alpha: f64,
    /// Drift tolerance floor.
    pub drift_min: f64,
    /// Drift tolerance = drift_min + drift_frac·‖planned‖.
    pub drift_frac: f64,
    /// Also check the drift every this many chunk steps (0: anchor steps only).
    pub drift_every: u32,
    /// Consecutive increment violations that stop the arm.
    pub sustain_checks: u32,
    /// Consecutive drift violations that stop the arm.
    pub drift_sustain_checks: u32,
    /// Corridor scale σ.
    pub sigma: f64,
    /// How the anchor steps of a chunk are selected for the drift check: `rdp` (RDP with
    /// `rdp_epsilon`, then the minimax DP) or `uniform` (τ_k = round(k·T/K), the ablation).
    /// A policy bundle's `[corridor]` section sets it (`--bundle`).
    pub selection: Selection,
    /// RDP tolerance for the anchor steps of a chunk (m; used with `selection = "rdp"`).
    pub rdp_epsilon: f64,
}

impl Default for MonitorSettings {
    fn default() -> Self {
        let m = MonitorConfig::default();
        let eps = match m.selection {
            SelectionMode::Rdp { epsilon } => epsilon,
            SelectionMode::Uniform => 0.001,
        };
        Self {
            delta_ceiling: m.delta_ceiling,
            delta_min: m.delta_min,
            alpha: m.alpha,
            drift_min: m.drift_min,
            drift_frac: m.drift_frac,
            drift_every: m.drift_every,
            sustain_checks: m.sustain_checks,
            drift_sustain_checks: m.drift_sustain_checks,
            sigma: m.sigma,
            selection: if matches!(m.selection, SelectionMode::Uniform) { Selection::Uniform } else { Selection::Rdp },
            rdp_epsilon: eps,
        }
    }
}

impl MonitorSettings {
    /// As the core's monitor configuration.
    pub fn monitor(&self) -> MonitorConfig {
        MonitorConfig {
            delta_ceiling: self.delta_ceiling,
            delta_min: self.delta_min,
            alpha: self.alpha,
            drift_min: self.drift_min,
            drift_frac: self.drift_frac,
            drift_every: self.drift_every,
            sustain_checks: self.sustain_checks,
            drift_sustain_checks: self.drift_sustain_checks,
            sigma: self.sigma,
            selection: match self.selection {
                Selection::Rdp => SelectionMode::Rdp { epsilon: self.rdp_epsilon },
                Selection::Uniform => SelectionMode::Uniform,
            },
        }
    }
}

/// Anchor selection of the run-time monitor (as `corridor::SelectionMode`, without ε).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// RDP with `rdp_epsilon`, then the minimax DP (the paper's).
    Rdp,
    /// τ_k = round(k·T/K) (the uniform-anchor ablation).
    Uniform,
}

/// Fallback state machine settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FallbackSettings {
    /// This many stopping faults within `latch_window_s` latch the executor.
    pub latch_after: u32,
    /// Window for `latch_after` (s).
    pub latch_window_s: f64,
    /// Joint speed below which the arm counts as at rest (rad/s).
    pub rest_velocity: f64,
}

impl Default for FallbackSettings {
    fn default() -> Self {
        Self { latch_after: 3, latch_window_s: 10.0, rest_velocity: 1e-3 }
    }
}

/// iceoryx2 service settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceSettings {
    /// Service-name prefix (`{prefix}/chunk`, `{prefix}/observation`, `{prefix}/telemetry`).
    pub prefix: String,
}

impl Default for ServiceSettings {
    fn default() -> Self {
        Self { prefix: "corridor".into() }
    }
}

/// Real-time settings. Applied in wall-clock runs only; each one that the process may not
/// use (no CAP_SYS_NICE / RLIMIT_MEMLOCK) is skipped with a warning.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtSettings {
    /// SCHED_FIFO priority (1–99) for the control thread; none: normal scheduling.
    pub fifo_priority: Option<i32>,
    /// Pin the control thread to this CPU.
    pub cpu: Option<usize>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE) at start.
    pub mlockall: bool,
}

impl Default for RtSettings {
    fn default() -> Self {
        Self { fifo_priority: Some(80), cpu: None, mlockall: true }
    }
}

/// A configuration problem.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable file.
    #[error("cannot read config {path}: {source}")]
    Read {
        /// Path.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Bad TOML or unknown/mistyped key.
    #[error("config {path}: {source}")]
    Parse {
        /// Path.
        path: String,
        /// Cause.
        source: toml::de::Error,
    },
    /// A value out of range.
    #[error("config: {0}")]
    Invalid(String),
}

impl ExecutorConfig {
    /// Load from a TOML file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: p.clone(), source })?;
        let cfg: Self = toml::from_str(&text).map_err(|source| ConfigError::Parse { path: p, source })?;
        cfg.check()?;
        Ok(cfg)
    }

    /// Range checks.
    pub fn check(&self) -> Result<(), ConfigError> {
        let bad = |m: &str| Err(ConfigError::Invalid(m.into()));
        if !(self.rate_hz.is_finite() && self.rate_hz >= 10.0 && self.rate_hz <= 20_000.0) {
            return bad("rate_hz must be in 10..=20000");
        }
        if !(self.obs_period_ms.is_finite() && self.obs_period_ms >= 1000.0 / self.rate_hz) {
            return bad("obs_period_ms must be at least one control period");
        }
        if !(self.limit_scale > 0.0 && self.limit_scale <= 1.0) {
            return bad("limit_scale must be in (0, 1]");
        }
        if !(self.max_obs_age_ms > 0.0 && self.stale_after_ms > 0.0) {
            return bad("max_obs_age_ms and stale_after_ms must be > 0");
        }
        if !(0.0..=1.0).contains(&self.request_threshold) {
            return bad("request_threshold must be in [0, 1]");
        }
        if !(self.start_ramp_ms.is_finite() && self.start_ramp_ms >= 0.0) {
            return bad("start_ramp_ms must be >= 0");
        }
        if self.ik_iters_per_tick == 0 {
            return bad("ik_iters_per_tick must be >= 1");
        }
        if self.fallback.latch_after == 0 || !(self.fallback.latch_window_s > 0.0) || !(self.fallback.rest_velocity > 0.0) {
            return bad("fallback: latch_after >= 1, latch_window_s > 0, rest_velocity > 0");
        }
        if corridor::CorridorMonitor::new(self.monitor.monitor()).is_err() {
            return bad("monitor: tolerances must be finite and >= 0, sustain counts >= 1");
        }
        if let Some(p) = self.rt.fifo_priority {
            if !(1..=99).contains(&p) {
                return bad("rt.fifo_priority must be in 1..=99");
            }
        }
        Ok(())
    }
}

/// A policy bundle's corridor the executor cannot enforce.
#[derive(Debug, thiserror::Error)]
pub enum BundleCorridorError {
    /// No manifest, or not readable.
    #[error("cannot read {path}: {source}")]
    Read {
        /// Path.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The manifest is not TOML, or has no valid `[corridor]` section.
    #[error("{path}: {message}")]
    Manifest {
        /// Path.
        path: String,
        /// What is wrong (names the key).
        message: String,
    },
    /// The bundle's corridor lives in position space; the run-time monitor checks increments.
    #[error("{path}: [corridor] space = \"position\" cannot be enforced: the executor's monitor checks increments against the anchor polyline (space = \"increment\"); retrain/export with the increment-space corridor")]
    PositionSpace {
        /// Path.
        path: String,
    },
}

impl ExecutorConfig {
    /// Read the `[corridor]` section of the policy bundle in `dir` (its `manifest.toml`).
    pub fn bundle_corridor(dir: &std::path::Path) -> Result<CorridorSpec, BundleCorridorError> {
        let path = dir.join("manifest.toml");
        let p = path.display().to_string();
        let text = std::fs::read_to_string(&path).map_err(|source| BundleCorridorError::Read { path: p.clone(), source })?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| BundleCorridorError::Manifest { path: p.clone(), message: e.to_string() })?;
        let section = table.get("corridor").ok_or_else(|| BundleCorridorError::Manifest { path: p.clone(), message: "no [corridor] section (selection, rdp_epsilon, space, sigma, k): the bundle does not say which corridor it was trained with".into() })?;
        section.clone().try_into::<CorridorSpec>().map_err(|e| BundleCorridorError::Manifest { path: p, message: format!("[corridor]: {e}") })
    }

    /// Enforce `spec` (a policy bundle's corridor): its anchor selection and σ replace the
    /// monitor's. A position-space corridor is refused.
    pub fn apply_corridor(&mut self, spec: &CorridorSpec, origin: &std::path::Path) -> Result<(), BundleCorridorError> {
        if spec.space != CorridorSpace::Increment {
            return Err(BundleCorridorError::PositionSpace { path: origin.join("manifest.toml").display().to_string() });
        }
        self.monitor.sigma = spec.sigma;
        match spec.selection {
            SelectionMode::Rdp { epsilon } => {
                self.monitor.selection = Selection::Rdp;
                self.monitor.rdp_epsilon = epsilon;
            }
            SelectionMode::Uniform => self.monitor.selection = Selection::Uniform,
        }
        Ok(())
    }
}
