//! Policy-side perturbations for evaluation studies: observation noise and faulty chunks,
//! injected *inside* the policy process so the executor sees them exactly as it would see a
//! bad policy (`corridor-policy --obs-noise / --fault`). Off unless asked for; with nothing
//! asked for the binary does not even wrap the policy.
//!
//! ## Observation noise ([`ObsNoise`])
//! Independent N(0, M²) per coordinate (M metres) on the positions a policy reads from an
//! [`Observation`]: `ee_pos`, `object`, `goal` — the perception-like inputs (the measured EE
//! position and the scene), never the joint state or the commanded pose, which the executor
//! knows exactly. The policy infers from the noisy copy; the chunk keeps the true observation's
//! stamps, so the executor still resolves it.
//!
//! ## Chunk faults ([`ChunkFault`])
//! From `at_s` seconds after the episode's first answered observation (observation time stamps,
//! so simulated time in lockstep) every chunk is corrupted after the policy computed it:
//!
//! | kind | Δpos rows (what the arm is commanded) | planned Δp columns | anchors |
//! |---|---|---|---|
//! | `wild` | X·u, one seeded random unit direction u per chunk | as predicted | as predicted |
//! | `lying` | rotated about world z by θ (default 180°: horizontal motion reversed) | as predicted | as predicted |
//! | `lying_with_plan` | rotated as `lying` | rotated alike | as predicted |
//! | `wild_consistent` | as `wild` | = the corrupted rows | re-selected on them |
//!
//! Why these fields. A chunk carries three descriptions of one motion: the commanded Δpos
//! (executed), the planned realized Δp (the action head's "extra-A" output) and K anchor
//! increments (the backbone's sparse prediction). The corridor compares them with each other
//! and with what the arm does: the chunk's own δ (Δp against the anchor polyline, the
//! ceiling), commanded Δpos against planned Δp (the executor's `plan_agrees` at acceptance,
//! with the monitor's tolerances, capped at `monitor.plan_max`), and at run time the realized increments against the anchor
//! polyline and the realized cumulative motion against the planned one. A realistic fault the
//! corridor is built for is one where the policy's *actions* leave what the policy *declares*:
//! `wild` and `lying` corrupt only the Δpos rows and leave the declared plan (Δp, anchors) as
//! predicted; `lying_with_plan` makes the action head self-consistent but leaves the backbone's
//! anchors behind (the chunk's own δ grows: the ceiling and the increment corridor). Δrot and
//! the gripper column are never touched (the corridor checks translation only).
//! `wild_consistent` is the control: every description agrees with the corrupted motion
//! (Δp = rows, anchors selected on them as the scripted expert does), so no corridor check can
//! tell it from an honest chunk — it shows what the corridor does not cover (a policy that is
//! confidently and coherently wrong).
//!
//! Where each is caught, with the executor's corridor on (`corridor run --policy expert --task
//! pick_place`, defaults): `wild` and `lying` pass the bounds and the ceiling but
//! are refused at acceptance as `plan_mismatch` (their rows leave their own Δp by more than the
//! monitor's tolerances), before the arm moves; the plan runs dry and the arm stops on
//! `stale_chunk`. They reach the run-time monitor only if that check is off (the unit tests feed
//! the monitor such a chunk directly: it stops it). `lying_with_plan` is accepted while its δ is
//! under the ceiling (the tolerance widens with δ), and the episode fails with few corridor
//! stops. `wild_consistent` is accepted; at 10 mm per step the arm cannot follow a new
//! direction every chunk, and the monitor stops it for *that* (realized motion lagging the
//! plan), not for the lie; at 2 mm per step most episodes run unstopped to failure.
//!
//! The wild rows are straight (one direction per chunk) rather than independent per row on
//! purpose: a chunk whose rows point anywhere cannot be fitted by K anchors, so its consistent
//! version would be refused by the ceiling, and the control would not be a control. `wild`
//! and `wild_consistent` command the same motion for the same seed; only the declared plan
//! differs. ‖Δpos‖ = X per row (never above X after the f32 rounding), so with
//! X ≤ `ChunkLimits::max_step_translation` every corrupted chunk passes
//! [`ActionChunk::validate`]; rotations keep the norm.
//!
//! ## Seeding
//! Each episode's streams are seeded from (`seed`, `Observation::episode`) — noise and fault
//! on separate ChaCha8 streams — so a lockstep run is reproducible and an episode's
//! perturbation does not depend on how many draws earlier episodes made.
//!
//! Nothing here allocates per chunk: the observation copy and every buffer are fixed-size; the
//! anchor selector is allocated once in [`ChunkFault::new`].

use corridor::geom::norm;
use corridor::msg::{layout, ActionChunk, ChunkLimits, Observation};
use corridor::{AnchorError, AnchorSelector, SelectionMode, V3, T_MAX};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::noise::fill_standard_normal;
use crate::policy::{ChunkShape, InferError, Policy};
use crate::runner::StepOutcome;

/// ChaCha8 stream of the observation noise.
const NOISE_STREAM: u64 = 1;
/// ChaCha8 stream of the chunk faults.
const FAULT_STREAM: u64 = 2;

/// Why a perturbation setting was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PerturbError {
    /// Noise std negative or not finite.
    #[error("observation noise std {0} m must be finite and >= 0")]
    BadNoiseStd(f64),
    /// Fault onset negative or not finite.
    #[error("fault onset {0} s must be finite and >= 0")]
    BadOnset(f64),
    /// Wild step size outside (0, max_step_translation].
    #[error("fault magnitude {value} m must be in (0, {max}] (the chunk acceptance limit per step), else the executor refuses the chunk before any corridor check")]
    BadMagnitude {
        /// As given.
        value: f64,
        /// The per-step translation limit.
        max: f64,
    },
    /// Rotation angle not finite.
    #[error("fault angle {0} rad must be finite")]
    BadAngle(f64),
    /// RDP tolerance negative or not finite.
    #[error("anchor selection epsilon {0} m must be finite and >= 0")]
    BadEpsilon(f64),
}

/// splitmix64 finalizer: nearby inputs, unrelated outputs.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The RNG of one episode's stream: (base seed, episode, stream).
fn episode_rng(seed: u64, episode: u32, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(mix(mix(seed ^ 0x9E37_79B9_7F4A_7C15) ^ u64::from(episode)));
    rng.set_stream(stream);
    rng
}

/// Gaussian noise on the observed positions (see the module docs).
#[derive(Debug, Clone)]
pub struct ObsNoise {
    std_m: f64,
    seed: u64,
    rng: ChaCha8Rng,
}

impl ObsNoise {
    /// Noise of std `std_m` metres per coordinate; streams seeded from `seed` and the episode.
    pub fn new(std_m: f64, seed: u64) -> Result<Self, PerturbError> {
        if !(std_m.is_finite() && std_m >= 0.0) {
            return Err(PerturbError::BadNoiseStd(std_m));
        }
        Ok(Self { std_m, seed, rng: episode_rng(seed, 0, NOISE_STREAM) })
    }

    /// The std (m).
    pub fn std_m(&self) -> f64 {
        self.std_m
    }

    /// Restart the stream for `episode`.
    pub fn start_episode(&mut self, episode: u32) {
        self.rng = episode_rng(self.seed, episode, NOISE_STREAM);
    }

    /// Add the next noise draw to `obs.ee_pos`, `obs.object` and `obs.goal` (9 draws).
    pub fn apply(&mut self, obs: &mut Observation) {
        let mut n = [0.0f32; 9];
        fill_standard_normal(&mut self.rng, &mut n);
        let m = self.std_m;
        for (i, x) in obs.ee_pos.iter_mut().chain(obs.object.iter_mut()).chain(obs.goal.iter_mut()).enumerate() {
            *x += m * f64::from(n[i]);
        }
    }
}

/// Which chunk fault (see the module docs for what each corrupts).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Δpos rows replaced by a seeded straight motion of X m per step; plan and anchors kept.
    Wild,
    /// Δpos rows rotated about world z; plan and anchors kept.
    Lying,
    /// Δpos rows and planned Δp rotated about world z; anchors kept.
    LyingWithPlan,
    /// As `Wild`, with the planned Δp and the anchors made to match (undetectable by design).
    WildConsistent,
}

impl FaultKind {
    /// The spelling of the flag value.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Wild => "wild",
            Self::Lying => "lying",
            Self::LyingWithPlan => "lying_with_plan",
            Self::WildConsistent => "wild_consistent",
        }
    }
}

/// Chunk-fault settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaultConfig {
    /// Which fault.
    pub kind: FaultKind,
    /// Onset (s after the episode's first answered observation); chunks answering an
    /// observation at or after it are corrupted.
    pub at_s: f64,
    /// `wild*`: ‖Δpos‖ per corrupted row (m).
    pub magnitude_m: f64,
    /// `lying*`: rotation about world z (rad); π reverses the horizontal motion.
    pub angle_rad: f64,
    /// `wild_consistent`: how the anchors are re-selected on the corrupted Δp.
    pub selection: SelectionMode,
    /// The acceptance limits the corrupted chunk must stay inside.
    pub limits: ChunkLimits,
}

impl FaultConfig {
    /// `kind` with the defaults: onset 1 s, 0.01 m per step, 180°, RDP ε = 1 mm (the shipped
    /// bundle's), the default chunk limits.
    pub fn new(kind: FaultKind) -> Self {
        Self { kind, at_s: 1.0, magnitude_m: 0.01, angle_rad: core::f64::consts::PI, selection: SelectionMode::default(), limits: ChunkLimits::default() }
    }
}

/// Corrupts chunks from the onset on (see the module docs).
#[derive(Debug, Clone)]
pub struct ChunkFault {
    cfg: FaultConfig,
    /// `at_s` in ns.
    at_ns: u64,
    seed: u64,
    rng: ChaCha8Rng,
    /// Time of the episode's first observation (ns); `None` before the first episode.
    t0_ns: Option<u64>,
    selector: Box<AnchorSelector>,
    dp: [V3; T_MAX],
}

impl ChunkFault {
    /// A fault per `cfg`; streams seeded from `seed` and the episode. Checks the settings.
    pub fn new(cfg: FaultConfig, seed: u64) -> Result<Self, PerturbError> {
        if !(cfg.at_s.is_finite() && cfg.at_s >= 0.0) {
            return Err(PerturbError::BadOnset(cfg.at_s));
        }
        let max = cfg.limits.max_step_translation;
        if !(cfg.magnitude_m.is_finite() && cfg.magnitude_m > 0.0 && cfg.magnitude_m <= max) {
            return Err(PerturbError::BadMagnitude { value: cfg.magnitude_m, max });
        }
        if !cfg.angle_rad.is_finite() {
            return Err(PerturbError::BadAngle(cfg.angle_rad));
        }
        if let SelectionMode::Rdp { epsilon } = cfg.selection {
            if !(epsilon.is_finite() && epsilon >= 0.0) {
                return Err(PerturbError::BadEpsilon(epsilon));
            }
        }
        // Saturating: an onset beyond ~584 years simply never comes.
        let at_ns = (cfg.at_s * 1e9).min(u64::MAX as f64) as u64;
        Ok(Self { cfg, at_ns, seed, rng: episode_rng(seed, 0, FAULT_STREAM), t0_ns: None, selector: Box::new(AnchorSelector::new()), dp: [[0.0; 3]; T_MAX] })
    }

    /// The settings.
    pub fn config(&self) -> &FaultConfig {
        &self.cfg
    }

    /// A new episode whose first observation is stamped `t0_ns`.
    pub fn start_episode(&mut self, episode: u32, t0_ns: u64) {
        self.rng = episode_rng(self.seed, episode, FAULT_STREAM);
        self.t0_ns = Some(t0_ns);
    }

    /// Whether a chunk answering an observation stamped `obs_time_ns` is corrupted.
    pub fn active(&self, obs_time_ns: u64) -> bool {
        self.t0_ns.is_some_and(|t0| obs_time_ns.saturating_sub(t0) >= self.at_ns)
    }

    /// Corrupt `c` (a chunk the policy computed for an observation stamped `obs_time_ns`) if
    /// the fault is active; returns whether it was. `c` must have its shape filled in (T, K).
    /// Errs only when `wild_consistent` finds no anchor selection (the chunk is then left
    /// half-corrupted and must not be sent: the runner drops a chunk whose `infer` failed).
    pub fn apply(&mut self, obs_time_ns: u64, c: &mut ActionChunk) -> Result<bool, AnchorError> {
        if !self.active(obs_time_ns) {
            return Ok(false);
        }
        let t = (c.t as usize).min(T_MAX);
        match self.cfg.kind {
            FaultKind::Wild => self.wild_rows(c, t, false),
            FaultKind::WildConsistent => {
                self.wild_rows(c, t, true);
                self.reselect_anchors(c, t)?;
            }
            FaultKind::Lying => rotate_z(c, t, self.cfg.angle_rad, false),
            FaultKind::LyingWithPlan => rotate_z(c, t, self.cfg.angle_rad, true),
        }
        Ok(true)
    }

    /// Rows 0..t: Δpos = X·u (and Δp too if `with_plan`), one random direction per chunk.
    fn wild_rows(&mut self, c: &mut ActionChunk, t: usize, with_plan: bool) {
        let u = self.direction();
        // 1e-6 below X: the f32 rounding of the components can then never push ‖Δpos‖ above X
        // (f32's relative step is ~6e-8), so X = the limit still validates.
        let x = self.cfg.magnitude_m * (1.0 - 1e-6);
        for row in c.actions.iter_mut().take(t) {
            for k in 0..3 {
                let v = (x * u[k]) as f32;
                row[layout::DPOS.start + k] = v;
                if with_plan {
                    row[layout::DP.start + k] = v;
                }
            }
        }
    }

    /// A uniformly random unit vector (normalized Gaussian triple).
    fn direction(&mut self) -> V3 {
        let mut g = [0.0f32; 3];
        // A triple of norm < 1e-6 has probability ~1e-19; redraw it rather than divide by ~0,
        // and give up on a fixed direction after a few (never in practice, but bounded).
        for _ in 0..8 {
            fill_standard_normal(&mut self.rng, &mut g);
            let v = [f64::from(g[0]), f64::from(g[1]), f64::from(g[2])];
            let n = norm(v);
            if n > 1e-6 {
                return [v[0] / n, v[1] / n, v[2] / n];
            }
        }
        [1.0, 0.0, 0.0]
    }

    /// Anchors = the Δp at the steps the corridor's selection picks on the (corrupted) Δp, as
    /// the scripted expert labels them.
    fn reselect_anchors(&mut self, c: &mut ActionChunk, t: usize) -> Result<(), AnchorError> {
        for (i, d) in self.dp.iter_mut().enumerate().take(t) {
            *d = c.dp(i);
        }
        let sel = self.selector.select(&self.dp[..t], c.k as usize, self.cfg.selection)?;
        for (j, &idx) in sel.indices().iter().enumerate() {
            let d = self.dp[idx as usize];
            c.anchors[j] = [d[0] as f32, d[1] as f32, d[2] as f32];
        }
        Ok(())
    }
}

/// Rotate the Δpos (and, if `with_plan`, the Δp) of rows 0..t about world z by `angle`.
fn rotate_z(c: &mut ActionChunk, t: usize, angle: f64, with_plan: bool) {
    let (s, co) = angle.sin_cos();
    let rot = |row: &mut [f32; corridor::D_MAX], at: usize| {
        let (x, y) = (f64::from(row[at]), f64::from(row[at + 1]));
        row[at] = (co * x - s * y) as f32;
        row[at + 1] = (s * x + co * y) as f32;
    };
    for row in c.actions.iter_mut().take(t) {
        rot(row, layout::DPOS.start);
        if with_plan {
            rot(row, layout::DP.start);
        }
    }
}

/// Everything the policy process may perturb. `Default`: nothing.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PerturbConfig {
    /// Observation noise std (m); `None` or 0: none.
    pub obs_noise_m: Option<f64>,
    /// Chunk fault; `None`: none.
    pub fault: Option<FaultConfig>,
    /// Base seed of the per-episode streams.
    pub seed: u64,
}

impl PerturbConfig {
    /// Check the settings without building anything (what [`Perturbed::new`] would refuse).
    pub fn validate(&self) -> Result<(), PerturbError> {
        if let Some(m) = self.obs_noise_m {
            ObsNoise::new(m, self.seed)?;
        }
        if let Some(f) = self.fault {
            ChunkFault::new(f, self.seed)?;
        }
        Ok(())
    }

    /// Whether anything is perturbed.
    pub fn is_active(&self) -> bool {
        self.obs_noise_m.is_some_and(|m| m > 0.0) || self.fault.is_some()
    }
}

/// What was perturbed, counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct PerturbCounters {
    /// Episodes started.
    pub episodes: u64,
    /// Observations the policy inferred from with noise added.
    pub observations_noised: u64,
    /// Chunks sent corrupted.
    pub chunks_corrupted: u64,
    /// Chunks corrupted but not sent (the runner's counters say why).
    pub corrupted_not_sent: u64,
    /// `seq` of the first chunk sent corrupted.
    pub first_corrupted_seq: Option<u64>,
    /// `obs_seq` of that chunk.
    pub first_corrupted_obs_seq: Option<u64>,
}

/// A [`Policy`] with observation noise before and a chunk fault after the inner policy.
///
/// Episodes: a new one starts at [`Policy::reset`] (the runner calls it on
/// `OBS_FLAG_EPISODE_START`) or when `Observation::episode` changes; its first answered
/// observation fixes the onset clock and seeds the streams. Report each [`StepOutcome`] to
/// [`Perturbed::note`] so the counters know the sequence numbers of what was sent.
#[derive(Debug)]
pub struct Perturbed<P: Policy> {
    inner: P,
    noise: Option<ObsNoise>,
    fault: Option<ChunkFault>,
    episode: Option<u32>,
    episode_pending: bool,
    /// The last `infer` corrupted its chunk (not yet reported to `note`).
    last_corrupted: Option<u64>,
    counters: PerturbCounters,
}

impl<P: Policy> Perturbed<P> {
    /// Wrap `inner` with `cfg` (checked).
    pub fn new(inner: P, cfg: &PerturbConfig) -> Result<Self, PerturbError> {
        // Checked even when 0 (then off: adding zeros would change nothing but the cost).
        let noise = match cfg.obs_noise_m {
            Some(m) => Some(ObsNoise::new(m, cfg.seed)?).filter(|_| m > 0.0),
            None => None,
        };
        let fault = cfg.fault.map(|f| ChunkFault::new(f, cfg.seed)).transpose()?;
        Ok(Self { inner, noise, fault, episode: None, episode_pending: true, last_corrupted: None, counters: PerturbCounters::default() })
    }

    /// The wrapped policy.
    pub fn inner(&self) -> &P {
        &self.inner
    }

    /// The counters so far.
    pub fn counters(&self) -> &PerturbCounters {
        &self.counters
    }

    /// Whether the last `infer` corrupted its chunk.
    pub fn last_corrupted(&self) -> bool {
        self.last_corrupted.is_some()
    }

    /// Report what the runner did with the last due chunk.
    pub fn note(&mut self, outcome: &StepOutcome) {
        match *outcome {
            StepOutcome::Sent { seq, obs_seq, .. } => {
                if self.last_corrupted.take().is_some() {
                    self.counters.chunks_corrupted += 1;
                    if self.counters.first_corrupted_seq.is_none() {
                        self.counters.first_corrupted_seq = Some(seq);
                        self.counters.first_corrupted_obs_seq = Some(obs_seq);
                    }
                }
            }
            StepOutcome::Dropped { .. } => {
                if self.last_corrupted.take().is_some() {
                    self.counters.corrupted_not_sent += 1;
                }
            }
            StepOutcome::Idle | StepOutcome::Waiting => {}
        }
    }
}

impl<P: Policy> Policy for Perturbed<P> {
    fn shape(&self) -> ChunkShape {
        self.inner.shape()
    }

    fn name(&self) -> String {
        self.inner.name()
    }

    fn reset(&mut self) {
        self.episode_pending = true;
        self.inner.reset();
    }

    fn image_spec(&self) -> Option<corridor::msg::FrameSpec> {
        self.inner.image_spec()
    }

    fn set_image(&mut self, frame: &corridor::msg::ImageFrame) -> Result<(), InferError> {
        self.inner.set_image(frame)
    }

    fn infer(&mut self, obs: &Observation, out: &mut ActionChunk) -> Result<(), InferError> {
        self.last_corrupted = None;
        if self.episode_pending || self.episode != Some(obs.episode) {
            self.episode_pending = false;
            self.episode = Some(obs.episode);
            self.counters.episodes += 1;
            if let Some(n) = self.noise.as_mut() {
                n.start_episode(obs.episode);
            }
            if let Some(f) = self.fault.as_mut() {
                f.start_episode(obs.episode, obs.time_ns);
            }
        }
        match self.noise.as_mut() {
            Some(n) => {
                // A copy (fixed size, on the stack): the caller's observation stays true.
                let mut noisy = *obs;
                n.apply(&mut noisy);
                self.counters.observations_noised += 1;
                self.inner.infer(&noisy, out)?;
            }
            None => self.inner.infer(obs, out)?,
        }
        if let Some(f) = self.fault.as_mut() {
            if f.apply(obs.time_ns, out)? {
                self.last_corrupted = Some(obs.seq);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(t: usize, k: usize, step: V3) -> ActionChunk {
        let mut c = ActionChunk::zeroed();
        c.t = t as u32;
        c.d = layout::D_MIN as u32;
        c.k = k as u32;
        c.step_period_ns = 50_000_000;
        for row in c.actions.iter_mut().take(t) {
            for j in 0..3 {
                row[layout::DPOS.start + j] = step[j] as f32;
                row[layout::DP.start + j] = step[j] as f32;
            }
            row[layout::GRIPPER] = -1.0;
        }
        for a in c.anchors.iter_mut().take(k) {
            *a = [step[0] as f32, step[1] as f32, step[2] as f32];
        }
        c
    }

    #[test]
    fn settings_are_checked() {
        assert_eq!(ObsNoise::new(-1e-3, 0).err(), Some(PerturbError::BadNoiseStd(-1e-3)));
        assert!(ObsNoise::new(f64::NAN, 0).is_err());
        let bad = |f: FaultConfig| ChunkFault::new(f, 0).err();
        let base = FaultConfig::new(FaultKind::Wild);
        assert!(matches!(bad(FaultConfig { magnitude_m: 0.0, ..base }), Some(PerturbError::BadMagnitude { .. })));
        assert!(matches!(bad(FaultConfig { magnitude_m: 0.0501, ..base }), Some(PerturbError::BadMagnitude { .. })));
        assert_eq!(bad(FaultConfig { at_s: -0.1, ..base }), Some(PerturbError::BadOnset(-0.1)));
        assert!(bad(FaultConfig { angle_rad: f64::INFINITY, ..base }).is_some());
        assert!(bad(FaultConfig { magnitude_m: 0.05, ..base }).is_none(), "the limit itself is allowed");
    }

    #[test]
    fn wild_at_the_limit_still_validates_after_f32_rounding() {
        let mut f = ChunkFault::new(FaultConfig { magnitude_m: 0.05, at_s: 0.0, ..FaultConfig::new(FaultKind::Wild) }, 3).expect("cfg");
        for ep in 0..200 {
            f.start_episode(ep, 0);
            let mut c = chunk(50, 3, [0.001, 0.0, 0.0]);
            assert_eq!(f.apply(0, &mut c), Ok(true));
            for i in 0..50 {
                assert!(norm(c.dpos(i)) <= 0.05, "episode {ep} row {i}: {}", norm(c.dpos(i)));
            }
            assert_eq!(c.validate(&ChunkLimits::default()), Ok(()));
        }
    }

    #[test]
    fn rotation_by_pi_reverses_the_horizontal_motion_and_keeps_the_vertical() {
        let mut c = chunk(4, 2, [0.003, -0.002, 0.001]);
        rotate_z(&mut c, 4, core::f64::consts::PI, false);
        let d = c.dpos(2);
        assert!((d[0] + 0.003).abs() < 1e-9 && (d[1] - 0.002).abs() < 1e-9 && (d[2] - 0.001).abs() < 1e-9, "{d:?}");
        assert_eq!(c.dp(2), chunk(4, 2, [0.003, -0.002, 0.001]).dp(2), "plan untouched");
    }
}
