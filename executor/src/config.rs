//! The executor's TOML configuration. Every field has a safe default; unknown keys are errors,
//! so a typo does not silently fall back to a default.

use corridor::{ChunkLimits, CorridorSpace, CorridorSpec, MonitorConfig, SelectionMode};
use serde::{Deserialize, Serialize};

/// Top-level configuration.
///
/// # Example
/// ```rust
/// use corridor_executor::ExecutorConfig;
///
/// // What a file leaves out keeps its default.
/// let cfg = ExecutorConfig::from_toml_str("rate_hz = 2000.0\nobs_period_ms = 40.0\n", "example.toml")?;
/// assert_eq!((cfg.rate_hz, cfg.obs_period_ms), (2000.0, 40.0));
/// assert_eq!(cfg.limit_scale, ExecutorConfig::default().limit_scale);
/// assert!(cfg.check().is_ok());
///
/// // A misspelt key and a value outside its domain are errors, not silent defaults.
/// assert!(ExecutorConfig::from_toml_str("rate_hx = 2000.0\n", "example.toml").is_err());
/// assert!(ExecutorConfig::from_toml_str("limit_scale = 1.5\n", "example.toml").is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExecutorConfig {
    /// Control rate (Hz). The plant's timestep must divide the period.
    pub rate_hz: f64,
    /// Observation (and telemetry) period, the policy's chunk-step rate (ms).
    pub obs_period_ms: f64,
    /// Fraction of the arm's velocity/acceleration/jerk limits the motion generator may use.
    pub limit_scale: f64,
    /// A chunk computed from an observation older than this is rejected (ms): the floor of
    /// the age limit, which follows the policy's measured delay (`max_obs_age_follow`).
    pub max_obs_age_ms: f64,
    /// The age limit follows the policy: it is this many times the largest of the last few
    /// measured delays (observation to chunk arrival), never below `max_obs_age_ms` and never
    /// above `max_obs_age_cap_ms`, so that a slow policy is not refused for a delay it has
    /// shown, while no policy can get a chunk older than the cap accepted. 0: fixed at
    /// `max_obs_age_ms`.
    pub max_obs_age_follow: f64,
    /// The bound on the followed age limit (ms).
    pub max_obs_age_cap_ms: f64,
    /// No valid chunk accepted for this long while moving: the policy is stale or gone, stop
    /// (ms). Must exceed the policy's refresh interval plus its latency.
    pub stale_after_ms: f64,
    /// What the arm does when the policy is known gone: its chunk publisher's process died or
    /// left (iceoryx2's node liveness, checked every 50 ms off the control thread), noticed
    /// long before `stale_after_ms`. `stop` (default): brake to rest at once, counted as
    /// `policy_gone`. `finish_chunk`: keep executing the accepted plan to its last waypoint
    /// (at rest) and hold there; counted the same. Risk of `finish_chunk`: nothing will correct
    /// that plan any more, so the arm travels its whole remaining length (up to
    /// `stale_after_ms` of motion) on what the dead policy last saw, with no policy to react to
    /// what changed since; use it only where stopping mid-plan is the greater hazard.
    pub on_policy_lost: OnPolicyLost,
    /// IK iterations per tick for the upcoming waypoints (the first two of a chunk are solved
    /// fully when it is accepted).
    pub ik_iters_per_tick: usize,
    /// Lockstep: request a new chunk when at most this fraction of the plan is left.
    pub request_threshold: f64,
    /// The next waypoint's trajectory is calculated on a helper thread this many ticks before
    /// it is due, so the control tick that switches to it only swaps it in (the calculation
    /// is the costliest thing the executor does itself). Used only when its input turns out
    /// bitwise as predicted, so the commands do not change; 0: calculate at the switch.
    pub prefetch_ticks: u32,
    /// Check realized motion against the corridor (off only for comparisons).
    pub corridor_enabled: bool,
    /// A flood: the chunk queue found full (chunks beyond its depth were dropped, valid ones
    /// among them) at this many of the last 128 ticks. The arm is brought to rest and every
    /// chunk is refused (`chunk_flood`) until the queue has not been full for 128 ticks.
    pub flood_ticks: u32,
    /// After a start from standstill, chunk steps not checked while the arm accelerates to
    /// the plan's speed (a splice while moving only skips the partial step).
    pub start_grace_steps: usize,
    /// After a start from standstill, the plan's clock ramps from rest to real time over this
    /// long (ms), so the first waypoints ask for no speed step (0: no ramp).
    pub start_ramp_ms: f64,
    /// Per-step chunk bounds.
    pub chunk: ChunkBounds,
    /// Corridor monitor tolerances (`corridor::MonitorConfig`'s `[monitor]` table; metres).
    /// `selection` is how the anchor steps of a chunk are selected for the drift check:
    /// `rdp` (RDP with `rdp_epsilon`, then the minimax DP) or `uniform` (τ_k = round(k·T/K),
    /// the ablation); a policy bundle's `[corridor]` section sets it (`--bundle`).
    pub monitor: MonitorConfig,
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
            max_obs_age_follow: 2.0,
            max_obs_age_cap_ms: 1000.0,
            stale_after_ms: 2000.0,
            on_policy_lost: OnPolicyLost::Stop,
            ik_iters_per_tick: 10,
            request_threshold: 0.5,
            prefetch_ticks: 5,
            corridor_enabled: true,
            flood_ticks: 20,
            start_grace_steps: 2,
            start_ramp_ms: 200.0,
            chunk: ChunkBounds::default(),
            monitor: MonitorConfig::default(),
            fallback: FallbackSettings::default(),
            services: ServiceSettings::default(),
            rt: RtSettings::default(),
        }
    }
}

/// `on_policy_lost`: what a known-dead policy leaves the arm doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnPolicyLost {
    /// Brake to rest at once.
    #[default]
    Stop,
    /// Finish the accepted plan (it ends at rest), then hold.
    FinishChunk,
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
    /// Busy-wait before each deadline (µs): the smallest window of the adaptive spin, which
    /// follows the sleep's overshoot (`clock::SpinWindow`); with `spin_max_us` equal, a fixed one.
    pub spin_min_us: u64,
    /// The largest window of the adaptive spin (µs): the most of each period the control
    /// thread may busy-wait.
    pub spin_max_us: u64,
}

impl Default for RtSettings {
    fn default() -> Self {
        Self {
            fifo_priority: Some(80),
            cpu: None,
            mlockall: true,
            spin_min_us: crate::clock::SpinWindow::DEFAULT_MIN_NS / 1000,
            spin_max_us: crate::clock::SpinWindow::DEFAULT_MAX_NS / 1000,
        }
    }
}

impl RtSettings {
    /// The wall clock these settings ask for.
    pub fn wall_clock(&self) -> crate::clock::WallClock {
        crate::clock::WallClock::adaptive(self.spin_min_us * 1000, self.spin_max_us * 1000)
    }
}

/// A configuration problem, as one line for the user.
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
    /// Bad TOML or an unknown/mistyped key.
    #[error("config {path}:{line}: {message} (in `{text}`)")]
    Parse {
        /// Path.
        path: String,
        /// 1-based line of the problem (0: unknown).
        line: usize,
        /// What TOML or serde said, on one line.
        message: String,
        /// That line of the file (it names the key).
        text: String,
    },
    /// A value outside its key's domain.
    #[error("config: {key} = {value}: {domain}")]
    Invalid {
        /// The key, dotted (`monitor.alpha`).
        key: &'static str,
        /// The value as given.
        value: String,
        /// Its domain.
        domain: &'static str,
    },
}

/// Largest accepted chunk step (ms): longer steps would make an arm wait seconds per waypoint,
/// and bounding it keeps every due time far from overflow.
pub const MAX_STEP_PERIOD_MS: f64 = 10_000.0;

/// `value` of `key` must satisfy `ok`, described by `domain`.
fn need<T: core::fmt::Display + Copy>(key: &'static str, value: T, ok: bool, domain: &'static str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::Invalid { key, value: value.to_string(), domain })
    }
}

/// Finite and within `[lo, hi]`.
fn within(v: f64, lo: f64, hi: f64) -> bool {
    v.is_finite() && v >= lo && v <= hi
}

impl ExecutorConfig {
    /// The observation-age limit as [`crate::accept::Acceptance`] applies it.
    pub fn age_limit(&self) -> crate::accept::AgeLimit {
        crate::accept::AgeLimit { floor_ns: (self.max_obs_age_ms * 1e6) as u64, follow: self.max_obs_age_follow, cap_ns: (self.max_obs_age_cap_ms * 1e6) as u64 }
    }

    /// Load from a TOML file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: p.clone(), source })?;
        Self::from_toml_str(&text, &p)
    }

    /// Parse TOML text (`origin` names it in errors) and check every key's domain.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| {
            let line = e.span().map_or(0, |s| text.get(..s.start).unwrap_or(text).matches('\n').count() + 1);
            let at = text.lines().nth(line.saturating_sub(1)).unwrap_or("").trim().to_string();
            ConfigError::Parse { path: origin.to_string(), line, message: e.message().replace('\n', " ").trim().to_string(), text: at }
        })?;
        cfg.check()?;
        Ok(cfg)
    }

    /// The domain of every key (see `--print-config` for the keys and their defaults). A value
    /// outside it is an error naming the key; every value inside it runs.
    pub fn check(&self) -> Result<(), ConfigError> {
        need("rate_hz", self.rate_hz, within(self.rate_hz, 10.0, 20_000.0), "must be in [10, 20000] Hz")?;
        let period_ms = 1000.0 / self.rate_hz;
        need("obs_period_ms", self.obs_period_ms, within(self.obs_period_ms, period_ms, 10_000.0), "must be in [one control period, 10000] ms")?;
        need("limit_scale", self.limit_scale, self.limit_scale.is_finite() && self.limit_scale > 0.0 && self.limit_scale <= 1.0, "must be in (0, 1]")?;
        need("max_obs_age_ms", self.max_obs_age_ms, within(self.max_obs_age_ms, period_ms, 60_000.0), "must be in [one control period, 60000] ms")?;
        need("max_obs_age_follow", self.max_obs_age_follow, within(self.max_obs_age_follow, 0.0, 10.0), "must be in [0, 10] (0: the limit is fixed)")?;
        need("max_obs_age_cap_ms", self.max_obs_age_cap_ms, within(self.max_obs_age_cap_ms, self.max_obs_age_ms, 60_000.0), "must be in [max_obs_age_ms, 60000] ms")?;
        need("stale_after_ms", self.stale_after_ms, within(self.stale_after_ms, period_ms, 600_000.0), "must be in [one control period, 600000] ms")?;
        need("ik_iters_per_tick", self.ik_iters_per_tick, (1..=1000).contains(&self.ik_iters_per_tick), "must be in 1..=1000")?;
        need("prefetch_ticks", self.prefetch_ticks, self.prefetch_ticks <= 1000, "must be in 0..=1000")?;
        need("flood_ticks", self.flood_ticks, (1..=128).contains(&self.flood_ticks), "must be in 1..=128")?;
        need("request_threshold", self.request_threshold, within(self.request_threshold, 0.0, 1.0), "must be in [0, 1]")?;
        need("start_grace_steps", self.start_grace_steps, self.start_grace_steps <= corridor::T_MAX, "must be in 0..=64 (T_MAX)")?;
        need("start_ramp_ms", self.start_ramp_ms, within(self.start_ramp_ms, 0.0, 10_000.0), "must be in [0, 10000] ms")?;
        let c = &self.chunk;
        need("chunk.max_step_translation", c.max_step_translation, within(c.max_step_translation, 1e-6, 1.0), "must be in [1e-6, 1] m per step")?;
        need("chunk.max_step_rotation", c.max_step_rotation, within(c.max_step_rotation, 1e-6, core::f64::consts::PI), "must be in [1e-6, π] rad per step")?;
        need("chunk.min_step_period_ms", c.min_step_period_ms, within(c.min_step_period_ms, period_ms, MAX_STEP_PERIOD_MS), "must be in [one control period, 10000] ms")?;
        need("chunk.max_step_period_ms", c.max_step_period_ms, within(c.max_step_period_ms, c.min_step_period_ms, MAX_STEP_PERIOD_MS), "must be in [chunk.min_step_period_ms, 10000] ms")?;
        let m = &self.monitor;
        need("monitor.delta_ceiling", m.delta_ceiling, within(m.delta_ceiling, 1e-6, 1.0), "must be in [1e-6, 1] m")?;
        need("monitor.delta_min", m.delta_min, within(m.delta_min, 0.0, 1.0), "must be in [0, 1] m")?;
        need("monitor.alpha", m.alpha, within(m.alpha, 0.0, 1000.0), "must be in [0, 1000]")?;
        need("monitor.drift_min", m.drift_min, within(m.drift_min, 0.0, 1.0), "must be in [0, 1] m")?;
        need("monitor.drift_frac", m.drift_frac, within(m.drift_frac, 0.0, 10.0), "must be in [0, 10]")?;
        need("monitor.plan_max", m.plan_max, within(m.plan_max, 0.0, 1.0), "must be in [0, 1] m")?;
        need("monitor.drift_every", m.drift_every, m.drift_every as usize <= corridor::T_MAX, "must be in 0..=64 (0: anchor steps only)")?;
        need("monitor.sustain_checks", m.sustain_checks, (1..=1000).contains(&m.sustain_checks), "must be in 1..=1000")?;
        need("monitor.drift_sustain_checks", m.drift_sustain_checks, (1..=1000).contains(&m.drift_sustain_checks), "must be in 1..=1000")?;
        need("monitor.sigma", m.sigma, within(m.sigma, 1e-6, 100.0), "must be in [1e-6, 100]")?;
        if let SelectionMode::Rdp { epsilon } = m.selection {
            need("monitor.rdp_epsilon", epsilon, within(epsilon, 0.0, 1.0), "must be in [0, 1] m")?;
        }
        let f = &self.fallback;
        need("fallback.latch_after", f.latch_after, (1..=100_000).contains(&f.latch_after), "must be in 1..=100000")?;
        need("fallback.latch_window_s", f.latch_window_s, within(f.latch_window_s, 1e-3, 86_400.0), "must be in [0.001, 86400] s")?;
        need("fallback.rest_velocity", f.rest_velocity, within(f.rest_velocity, 1e-6, 1.0), "must be in [1e-6, 1] rad/s")?;
        let prefix = &self.services.prefix;
        let prefix_ok = !prefix.is_empty() && prefix.len() <= 64 && prefix.chars().all(|ch| ch.is_ascii_alphanumeric() || "-_./".contains(ch));
        need("services.prefix", prefix.as_str(), prefix_ok, "must be 1–64 characters of A–Z a–z 0–9 - _ . /")?;
        if let Some(p) = self.rt.fifo_priority {
            need("rt.fifo_priority", p, (1..=99).contains(&p), "must be in 1..=99")?;
        }
        let period_us = 1e6 / self.rate_hz;
        need("rt.spin_max_us", self.rt.spin_max_us, (self.rt.spin_max_us as f64) < period_us, "must be below one control period")?;
        need("rt.spin_min_us", self.rt.spin_min_us, self.rt.spin_min_us <= self.rt.spin_max_us, "must be at most rt.spin_max_us")?;
        if let Some(cpu) = self.rt.cpu {
            need("rt.cpu", cpu, cpu < libc::CPU_SETSIZE as usize, "must be a CPU index below 1024")?;
        }
        // The core's own checks (all covered above; kept as the last word).
        if corridor::CorridorMonitor::new(self.monitor).is_err() {
            return Err(ConfigError::Invalid { key: "monitor", value: "…".into(), domain: "tolerances must be finite and >= 0, sustain counts >= 1" });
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

/// The run-time corridor's tolerances as a policy bundle calibrated them on its training
/// demonstrations (the manifest's optional `[monitor]` table, written by the exporter from
/// `sim-bridge record`'s `corridor_calibration.json`; docs/method.md, "Calibrating the
/// run-time corridor"). They replace the configuration's `monitor.delta_min` and
/// `monitor.drift_min` under `--bundle`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorCalibration {
    /// Increment-tolerance floor (m).
    pub delta_min: f64,
    /// Drift-tolerance floor (m).
    pub drift_min: f64,
    /// How they were obtained (free text, logged).
    #[serde(default)]
    pub source: Option<String>,
}

impl ExecutorConfig {
    /// Read the optional `[monitor]` section of the policy bundle in `dir`: `None` when the
    /// bundle has none (the configuration's tolerances stay), an error when it is malformed or
    /// a value is outside its domain.
    pub fn bundle_monitor(dir: &std::path::Path) -> Result<Option<MonitorCalibration>, BundleCorridorError> {
        let path = dir.join("manifest.toml");
        let p = path.display().to_string();
        let text = std::fs::read_to_string(&path).map_err(|source| BundleCorridorError::Read { path: p.clone(), source })?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| BundleCorridorError::Manifest { path: p.clone(), message: e.to_string() })?;
        let Some(section) = table.get("monitor") else { return Ok(None) };
        let m: MonitorCalibration = section.clone().try_into().map_err(|e| BundleCorridorError::Manifest { path: p.clone(), message: format!("[monitor]: {e}") })?;
        for (key, v) in [("delta_min", m.delta_min), ("drift_min", m.drift_min)] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return Err(BundleCorridorError::Manifest { path: p, message: format!("[monitor] {key} = {v}: must be in (0, 1) m") });
            }
        }
        Ok(Some(m))
    }

    /// Use a bundle's calibrated tolerance floors.
    pub fn apply_monitor(&mut self, m: &MonitorCalibration) {
        self.monitor.delta_min = m.delta_min;
        self.monitor.drift_min = m.drift_min;
    }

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
        self.monitor.selection = spec.selection;
        Ok(())
    }
}
