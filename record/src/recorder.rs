//! Demonstrations recorded **through the executor**: the task library's per-chunk expert
//! ([`ChunkExpert`], what `corridor-policy --mode expert` runs) is the policy, in lockstep,
//! and the executor carries its chunks out on the plant exactly as it carries out a trained
//! policy's: the same acceptance checks, the same integration of Δpos from the commanded pose,
//! the same IK and jerk-limited Ruckig motion, the same corridor monitor. Each frame is
//! labelled with what the executor was doing at that moment:
//!
//! * `action`: the row of the chunk being executed (Δpos, Δrot, gripper), i.e. the command the
//!   executor will turn into the same motion when a trained policy sends it again;
//! * `planned_delta`: that row's planned Δp (what the monitor compared the arm with);
//! * `realized_delta`: what the arm then did, p_{t+1} − p_t of the measured TCP.
//!
//! So the commanded action `a` and the realized `Δp` of the paper's extra-A are two different
//! columns of one run (docs/method.md, "Demonstrations"), and a policy trained on them asks the
//! executor for what the expert asked it for. Consecutive frames of a window may come from two
//! chunks (the executor splices a new one every `request_threshold · T` steps): that is the
//! stitched command stream the arm actually followed.
//!
//! Variety comes from the scenes and from Gaussian noise on each chunk's Δpos/Δrot rows (the
//! planned Δp follows the noisy Δpos, and the anchors are re-selected on it, so every chunk is
//! one the executor accepts); the expert re-plans from the measured world at each splice, so
//! the recorded states include its recoveries from the noise it was given.
use corridor::msg::{layout, SceneState, OBS_FLAG_REQUEST_CHUNK};
use corridor::{ActionChunk, AnchorSelector, SelectionMode, V3, T_MAX};
use corridor_executor::{Executor, ExecutorConfig, Fault};
use corridor_tasks::rng::Rng;
use corridor_tasks::{ChunkConfig, ChunkExpert, Task};
use corridor::FaultClass;
use nalgebra::Vector3;

use corridor_sim::drive::{begin_episode, LatchAtEpisode};
use corridor_sim::episode::{EpisodeSummary, Frame};
use corridor_sim::plant::{Plant, PlantState};
use corridor_sim::CHUNK_STEP_HZ;

use crate::RecordError;

/// Stream of the chunk-noise generator (apart from the scene's).
const NOISE_STREAM: u64 = 0x6E6F_6973_6531;

/// Recorder parameters.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// The executor, as it runs a policy (defaults: `ExecutorConfig::default()`).
    pub executor: ExecutorConfig,
    /// The expert's chunk shape and script.
    pub chunk: ChunkConfig,
    /// Std of the noise added to each chunk row's Δpos, per axis [m].
    pub noise_pos: f64,
    /// Std of the noise added to each chunk row's Δrot, per axis [rad].
    pub noise_rot: f64,
    /// Std of a per-chunk constant velocity bias added to every row's Δpos, per axis
    /// [m/step]: a smooth excursion the expert corrects at the next splice, so the states
    /// recorded include recoveries (white per-row noise is smoothed away by the motion
    /// generator and mostly adds label noise).
    pub noise_drift: f64,
    /// How long an episode goes on after it first succeeds [s]: the expert keeps converging
    /// (the reach target's centre, the cube onto the goal), so the frames near the success
    /// radius are labelled with motion that crosses it instead of a stop at its edge.
    pub settle_s: f64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self { executor: ExecutorConfig::default(), chunk: ChunkConfig::default(), noise_pos: 0.001, noise_rot: 0.005, noise_drift: 0.0, settle_s: 0.0 }
    }
}

/// What one recorded episode did besides succeeding or not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedEpisode {
    /// Task, seed, success, steps, simulated time.
    pub summary: EpisodeSummary,
    /// Chunks the executor accepted.
    pub chunks: u64,
    /// Chunks it rejected.
    pub rejected: u64,
    /// Corridor violations (the arm stopped) during the episode.
    pub corridor_violations: u64,
    /// Every fault that stopped the arm (corridor, staleness, IK, motion, plant).
    pub stops: u64,
}

/// One corridor check the monitor made while recording: what calibrating its tolerances on
/// the demonstrations needs (docs/method.md, "Calibrating the run-time corridor").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckSample {
    /// Distance of the realized increment to the anchor polyline [m].
    pub increment_distance: f64,
    /// δ_chunk of the chunk it was checked against [m].
    pub delta_chunk: f64,
    /// Drift of the cumulative displacement, where it was checked [m].
    pub drift: Option<f64>,
    /// ‖planned cumulative displacement‖ at that check [m] (recovered from the drift
    /// tolerance in force: `(tol − drift_min) / drift_frac`).
    pub planned_norm: f64,
}

/// The per-chunk expert with the recorder's noise.
struct NoisyExpert {
    expert: ChunkExpert,
    selector: Box<AnchorSelector>,
    dp: [V3; T_MAX],
    noise_pos: f64,
    noise_rot: f64,
    noise_drift: f64,
    rdp_epsilon: f64,
    rng: Rng,
}

impl NoisyExpert {
    /// The expert's chunk for `obs` with noise (`false` when the expert has none: then the
    /// executor holds, as with a silent policy).
    fn chunk(&mut self, obs: &corridor::Observation, c: &mut ActionChunk) -> bool {
        if let Err(e) = self.expert.infer(obs, c) {
            tracing::warn!(error = %e, "expert produced no chunk");
            return false;
        }
        let t = c.t as usize;
        let (sp, sr, sd) = (self.noise_pos, self.noise_rot, self.noise_drift);
        let rng = &mut self.rng;
        let bias: [f64; 3] = core::array::from_fn(|_| if sd > 0.0 { sd * rng.normal() } else { 0.0 });
        for i in 0..t {
            let row = &mut c.actions[i];
            for k in 0..3 {
                let white = if sp > 0.0 { sp * rng.normal() } else { 0.0 };
                row[layout::DPOS.start + k] += (white + bias[k]) as f32;
                if sr > 0.0 {
                    row[layout::DROT.start + k] += (sr * rng.normal()) as f32;
                }
                // The plan is the command: the noise is part of what the expert asks for.
                row[layout::DP.start + k] = row[layout::DPOS.start + k];
            }
            self.dp[i] = core::array::from_fn(|k| f64::from(row[layout::DP.start + k]));
        }
        if sp > 0.0 || sd > 0.0 {
            let mode = SelectionMode::Rdp { epsilon: self.rdp_epsilon };
            let Ok(sel) = self.selector.select(&self.dp[..t], c.k as usize, mode) else { return false };
            for (j, &idx) in sel.indices().iter().enumerate() {
                c.anchors[j] = self.dp[idx as usize].map(|v| v as f32);
            }
        }
        true
    }
}

/// Owns an executor over a plant and the expert that feeds it; records episodes.
pub struct ExecutorRecorder<P: Plant> {
    ex: Box<Executor<P>>,
    expert: Option<NoisyExpert>,
    cfg: RecordConfig,
    chunk: Box<ActionChunk>,
    /// The last few chunks sent, by sequence number: the executor names the one it executes.
    sent: Vec<ActionChunk>,
    seq: u64,
    now_ns: u64,
    /// Every corridor check of the episodes run so far (drain with [`Self::take_checks`]).
    checks: Vec<CheckSample>,
    /// Where the plant's scene state goes before each chunk request is answered
    /// ([`Self::share_scene_states`]).
    scene: Option<std::rc::Rc<core::cell::Cell<SceneState>>>,
}

impl<P: Plant> core::fmt::Debug for ExecutorRecorder<P> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ExecutorRecorder").field("seq", &self.seq).field("now_ns", &self.now_ns).finish_non_exhaustive()
    }
}

/// A duration in seconds as the executor clock's nanoseconds (negative or NaN: zero).
fn secs_to_ns(s: f64) -> u64 {
    if s.is_finite() && s > 0.0 {
        (s * 1e9) as u64
    } else {
        0
    }
}

/// Chunks kept for labelling: the executor only ever runs the newest accepted one, so two
/// would do; a few more cover rejected ones in between.
const SENT_KEPT: usize = 4;

impl<P: Plant> ExecutorRecorder<P> {
    /// A recorder driving `plant` through an executor configured by `cfg.executor`.
    pub fn new(plant: P, cfg: RecordConfig) -> Result<Self, RecordError> {
        let ex = Box::new(Executor::new(cfg.executor.clone(), plant, 0)?);
        let expert = NoisyExpert {
            expert: ChunkExpert::new(cfg.chunk),
            selector: Box::new(AnchorSelector::new()),
            dp: [[0.0; 3]; T_MAX],
            noise_pos: cfg.noise_pos,
            noise_rot: cfg.noise_rot,
            noise_drift: cfg.noise_drift,
            rdp_epsilon: cfg.chunk.rdp_epsilon,
            rng: Rng::new(0, NOISE_STREAM),
        };
        Ok(Self { ex, expert: Some(expert), cfg, chunk: Box::new(ActionChunk::zeroed()), sent: Vec::with_capacity(SENT_KEPT), seq: 0, now_ns: 0, checks: Vec::new(), scene: None })
    }

    /// The executor (its counters, its robot).
    pub fn executor(&self) -> &Executor<P> {
        &self.ex
    }

    /// The corridor checks recorded since the last call.
    pub fn take_checks(&mut self) -> Vec<CheckSample> {
        core::mem::take(&mut self.checks)
    }

    fn note_check(&mut self, c: &corridor::StepCheck) {
        let m = &self.cfg.executor.monitor;
        let planned_norm = if c.drift.is_some() && m.drift_frac > 0.0 { ((c.drift_tolerance - m.drift_min) / m.drift_frac).max(0.0) } else { 0.0 };
        let delta_chunk = self.ex.corridor().map_or(0.0, |(d, _)| d);
        self.checks.push(CheckSample { increment_distance: c.increment_distance, delta_chunk, drift: c.drift, planned_norm });
    }

    /// Ask `policy` for a chunk for `obs`; stamp and keep it when it gives one.
    /// From now on, before each chunk request is answered, the plant's scene state (stamped with
    /// the observation's seq, time, episode and task) is put into the returned cell: a policy
    /// that sees (a camera rendering that state) reads it there. The recorder's loop is single-
    /// threaded and the policy is called from inside it, hence a shared `Cell`.
    pub fn share_scene_states(&mut self) -> std::rc::Rc<core::cell::Cell<SceneState>> {
        self.scene.get_or_insert_with(|| std::rc::Rc::new(core::cell::Cell::new(SceneState::zeroed()))).clone()
    }

    fn share_scene(&self, obs: &corridor::Observation) {
        let Some(cell) = &self.scene else { return };
        let mut s = SceneState::zeroed();
        if self.ex.robot().scene_state(&mut s) {
            s.stamp_from(obs);
        }
        cell.set(s);
    }

    fn make_chunk(&mut self, obs: &corridor::Observation, policy: &mut dyn FnMut(&corridor::Observation, &mut ActionChunk) -> bool) -> bool {
        self.share_scene(obs);
        let c = &mut *self.chunk;
        *c = ActionChunk::zeroed();
        if !policy(obs, c) {
            return false;
        }
        self.seq += 1;
        c.seq = self.seq;
        c.session = 1;
        c.answer(obs);
        c.send_time_ns = self.now_ns;
        if self.sent.len() == SENT_KEPT {
            self.sent.remove(0);
        }
        self.sent.push(*c);
        true
    }

    /// The action row the executor is carrying out now, its planned Δp; a hold (no motion,
    /// the gripper command in force) without an active plan.
    fn current_row(&self, gripper_cmd: f64) -> ([f64; 7], Vector3<f64>) {
        if let Some((seq, i)) = self.ex.plan_step() {
            if let Some(c) = self.sent.iter().rev().find(|c| c.seq == seq) {
                let r = &c.actions[i];
                let a = core::array::from_fn(|j| f64::from(r[j]));
                let dp = Vector3::new(f64::from(r[layout::DP.start]), f64::from(r[layout::DP.start + 1]), f64::from(r[layout::DP.start + 2]));
                return (a, dp);
            }
        }
        let mut a = [0.0; 7];
        a[layout::GRIPPER] = gripper_cmd;
        (a, Vector3::zeros())
    }

    /// Runs one expert episode of `task` from `seed` (lockstep, simulated time); pushes one
    /// frame per chunk step into `frames` when given.
    pub fn run(&mut self, task: Task, seed: u64, frames: Option<&mut Vec<Frame>>) -> Result<RecordedEpisode, RecordError> {
        let Some(mut expert) = self.expert.take() else { return Err(RecordError::ExpertInUse) };
        expert.expert.reset();
        expert.rng = Rng::new(seed, NOISE_STREAM);
        let r = self.run_with(task, seed, frames, &mut |o, c| expert.chunk(o, c));
        self.expert = Some(expert);
        r
    }

    /// A takeover episode (DAgger-style coverage of the states a learned policy gets itself
    /// into; docs/method.md, "Takeover demonstrations"): `policy` answers the executor's chunk
    /// requests until `switch_s` of simulated time into the episode, the (noisy) expert every
    /// request after that. Frames executing the policy's rows are states the expert then
    /// recovers from, not labels: they are recorded with `expert_label = false`.
    pub fn run_takeover(&mut self, task: Task, seed: u64, frames: Option<&mut Vec<Frame>>, policy: &mut dyn FnMut(&corridor::Observation, &mut ActionChunk) -> bool, switch_s: f64) -> Result<RecordedEpisode, RecordError> {
        let Some(mut expert) = self.expert.take() else { return Err(RecordError::ExpertInUse) };
        expert.expert.reset();
        expert.rng = Rng::new(seed, NOISE_STREAM);
        let switch_ns = secs_to_ns(switch_s);
        let first_seq = self.seq + 1;
        // All the policy's chunks come before all the expert's: counting what the policy gave
        // tells which sequence numbers are the expert's.
        let given = core::cell::Cell::new(0u64);
        let expert_on = core::cell::Cell::new(false);
        let start = self.now_ns;
        let mut answer = |o: &corridor::Observation, c: &mut ActionChunk| {
            if !expert_on.get() && o.time_ns.saturating_sub(start) < switch_ns {
                let ok = policy(o, c);
                given.set(given.get() + u64::from(ok));
                return ok;
            }
            expert_on.set(true);
            expert.chunk(o, c)
        };
        let label = |seq: Option<u64>| expert_on.get() && seq.is_none_or(|s| s >= first_seq + given.get());
        let r = self.run_inner(task, seed, frames, &mut answer, &label);
        self.expert = Some(expert);
        r
    }

    /// Runs one episode of `task` from `seed` with `policy` answering the executor's chunk
    /// requests (lockstep): the expert for [`Self::run`], anything else for tests (a replay).
    pub fn run_with(&mut self, task: Task, seed: u64, frames: Option<&mut Vec<Frame>>, policy: &mut dyn FnMut(&corridor::Observation, &mut ActionChunk) -> bool) -> Result<RecordedEpisode, RecordError> {
        self.run_inner(task, seed, frames, policy, &|_| true)
    }

    /// `label(chunk seq being executed, None for a hold)`: whether the frame's row is a label.
    fn run_inner(&mut self, task: Task, seed: u64, mut frames: Option<&mut Vec<Frame>>, policy: &mut dyn FnMut(&corridor::Observation, &mut ActionChunk) -> bool, label: &dyn Fn(Option<u64>) -> bool) -> Result<RecordedEpisode, RecordError> {
        let start = self.now_ns;
        let mut sup = begin_episode(&mut self.ex, task, seed, start, LatchAtEpisode::OperatorReset)?.settle_after_success(secs_to_ns(self.cfg.settle_s));
        self.sent.clear();
        let faults_before = *self.ex.faults();
        let accepted_before = self.ex.chunks_accepted();
        let period = self.ex.period_ns();
        let mut state = PlantState::default();
        let mut pending: Option<Frame> = None;
        let mut prev_ee = None;
        let mut steps = 0usize;
        loop {
            let now = self.now_ns;
            let info = self.ex.tick(now);
            if let Some(c) = info.check {
                self.note_check(&c);
            }
            if info.observation_due {
                {
                    let (robot, obs) = self.ex.observation_mut();
                    corridor_executor::runner::Supervisor::observe(&mut sup, robot, obs);
                }
                let obs = *self.ex.observation();
                if obs.flags & OBS_FLAG_REQUEST_CHUNK != 0 && self.make_chunk(&obs, policy) {
                    // Rejections are counted by the executor and reported per episode.
                    let _ = self.ex.offer_chunk(&self.chunk, now);
                }
                self.ex.robot().read_world(&mut state);
                let ee = state.arm.ee.pos;
                if let Some(mut f) = pending.take() {
                    f.realized_delta = ee - f.state.arm.ee.pos;
                    if let Some(out) = frames.as_deref_mut() {
                        out.push(f);
                    }
                }
                let (action, planned) = self.current_row(state.arm.gripper_cmd);
                pending = Some(Frame {
                    frame_index: steps,
                    timestamp: steps as f64 / CHUNK_STEP_HZ,
                    state,
                    action,
                    ee_delta: prev_ee.map_or(Vector3::zeros(), |p| ee - p),
                    realized_delta: Vector3::zeros(),
                    planned_delta: planned,
                    ee_cmd: Vector3::from(obs.ee_cmd_pos),
                    chunk_row: self.ex.plan_step(),
                    expert_label: label(self.ex.plan_step().map(|(seq, _)| seq)),
                });
                prev_ee = Some(ee);
                steps += 1;
            }
            self.now_ns += period;
            if corridor_executor::runner::Supervisor::after_tick(&mut sup, &mut self.ex, now) == corridor_executor::runner::Stop::Stop {
                break;
            }
        }
        self.ex.robot().read_world(&mut state);
        if let Some(mut f) = pending.take() {
            f.realized_delta = state.arm.ee.pos - f.state.arm.ee.pos;
            if let Some(out) = frames {
                out.push(f);
            }
        }
        let faults = self.ex.faults();
        let diff = |f: Fault| faults[f.index()] - faults_before[f.index()];
        let stops: u64 = corridor_sim::drive::STOPPING_FAULTS.iter().map(|&f| diff(f)).sum();
        // Every other counted fault is a chunk refused (or a plan's tail cut short).
        let all: u64 = faults.iter().zip(faults_before.iter()).map(|(a, b)| a - b).sum();
        let rejected = all - stops;
        let summary = EpisodeSummary { task, seed, success: sup.success, steps, sim_time: (self.now_ns - start) as f64 * 1e-9 };
        Ok(RecordedEpisode { summary, chunks: self.ex.chunks_accepted() - accepted_before, rejected, corridor_violations: diff(Fault::Class(FaultClass::CorridorViolation)), stops })
    }
}

/// Run-time corridor tolerances derived from the corridor checks of demonstrations recorded
/// through the executor (docs/method.md, "Calibrating the run-time corridor"): the floor of
/// each tolerance is `margin ×` a high quantile of what the expert itself produced, so the
/// monitor does not stop the expert (nor a policy as precise as it), and no wider than that.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Calibration {
    /// Episodes the figures come from.
    pub episodes: usize,
    /// Increment checks in them.
    pub checks: usize,
    /// Drift checks among them.
    pub drift_checks: usize,
    /// The quantile of the per-episode maxima used.
    pub quantile: f64,
    /// Factor on the quantile.
    pub margin: f64,
    /// Increment checks in a row that stop the arm; the increment statistic is the smallest
    /// distance over that many consecutive checks.
    pub sustain: usize,
    /// Quantile over episodes of the largest increment distance to the anchor polyline held
    /// for `sustain` checks [m].
    pub increment_quantile_m: f64,
    /// Its largest value [m].
    pub increment_max_m: f64,
    /// Quantile over episodes of the largest drift beyond `drift_frac · ‖planned‖` [m].
    pub drift_excess_quantile_m: f64,
    /// Its largest value [m].
    pub drift_excess_max_m: f64,
    /// `drift_frac` the drift excess was measured against.
    pub drift_frac: f64,
    /// Calibrated increment-tolerance floor (`monitor.delta_min`) [m].
    pub delta_min: f64,
    /// Calibrated drift-tolerance floor (`monitor.drift_min`) [m].
    pub drift_min: f64,
    /// What the checks came from (written into the bundle manifest's `[monitor] source`).
    #[serde(default = "expert_source")]
    pub source: String,
}

fn expert_source() -> String {
    "successful expert episodes recorded through the executor".into()
}

impl Calibration {
    /// Floors that stop neither the episodes behind `self` nor those behind `other`: each floor
    /// the larger of the two (the statistics are `self`'s; `source` names both).
    pub fn or_looser(mut self, other: &Calibration) -> Calibration {
        self.source = format!(
            "the larger of two calibrations: delta_min {:.1} / {:.1} mm, drift_min {:.1} / {:.1} mm from {} / {}",
            self.delta_min * 1e3,
            other.delta_min * 1e3,
            self.drift_min * 1e3,
            other.drift_min * 1e3,
            self.source,
            other.source
        );
        self.delta_min = self.delta_min.max(other.delta_min);
        self.drift_min = self.drift_min.max(other.drift_min);
        self
    }
}

/// Smallest calibrated floors: below these the checks would judge sensor-level noise.
pub const CALIBRATION_FLOOR_DELTA_M: f64 = 0.002;
/// See [`CALIBRATION_FLOOR_DELTA_M`].
pub const CALIBRATION_FLOOR_DRIFT_M: f64 = 0.005;

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Calibrate the monitor's floors on the checks of each episode (`None` without any).
///
/// The goal is a false-stop rate per *episode*, so the statistic is per episode: its largest
/// trip statistic, the increment distance held over `sustain` consecutive checks (what stops
/// the arm: `monitor.sustain_checks`) and the drift beyond `drift_frac · ‖planned‖`; each floor
/// is `margin ×` the `q` quantile of those episode maxima, so at most a fraction `1 − q` of the
/// calibration episodes would have been stopped. `drift_frac`: the executor's, under which
/// the checks were made.
pub fn calibrate(episodes: &[Vec<CheckSample>], q: f64, margin: f64, drift_frac: f64, sustain: usize) -> Option<Calibration> {
    let sustain = sustain.max(1);
    let mut inc: Vec<f64> = Vec::new();
    let mut drift: Vec<f64> = Vec::new();
    let mut checks = 0;
    let mut drift_checks = 0;
    for ep in episodes {
        let d: Vec<f64> = ep.iter().map(|c| c.increment_distance).filter(|v| v.is_finite()).collect();
        checks += d.len();
        if d.is_empty() {
            continue;
        }
        let held = d.windows(sustain.min(d.len())).map(|w| w.iter().copied().fold(f64::INFINITY, f64::min)).fold(0.0, f64::max);
        inc.push(held);
        let ex: Vec<f64> = ep.iter().filter_map(|c| c.drift.map(|v| (v - drift_frac * c.planned_norm).max(0.0))).filter(|v| v.is_finite()).collect();
        drift_checks += ex.len();
        drift.push(ex.iter().copied().fold(0.0, f64::max));
    }
    if inc.is_empty() {
        return None;
    }
    inc.sort_by(f64::total_cmp);
    drift.sort_by(f64::total_cmp);
    let iq = quantile(&inc, q);
    let dq = quantile(&drift, q);
    // Rounded up to 0.1 mm: a manifest value a person can read.
    let up = |v: f64| (v * 1e4).ceil() / 1e4;
    Some(Calibration {
        episodes: inc.len(),
        checks,
        drift_checks,
        quantile: q,
        margin,
        sustain,
        increment_quantile_m: iq,
        increment_max_m: inc.last().copied().unwrap_or(0.0),
        drift_excess_quantile_m: dq,
        drift_excess_max_m: drift.last().copied().unwrap_or(0.0),
        drift_frac,
        delta_min: up((margin * iq).max(CALIBRATION_FLOOR_DELTA_M)),
        drift_min: up((margin * dq).max(CALIBRATION_FLOOR_DRIFT_M)),
        source: expert_source(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(inc: f64, drift: Option<f64>, planned: f64) -> CheckSample {
        CheckSample { increment_distance: inc, delta_chunk: 0.005, drift, planned_norm: planned }
    }

    #[test]
    fn floors_come_from_the_per_episode_worst_held_checks() {
        // Episode 1: a single 30 mm spike (not held over 3 checks) and 8 mm held; drift 12 mm
        // against a 50 mm plan (excess 12 − 0.1·50 = 7 mm). Episode 2: 4 mm held, no drift.
        let e1 = vec![check(0.008, None, 0.0), check(0.030, None, 0.0), check(0.008, None, 0.0), check(0.008, Some(0.012), 0.05), check(0.008, None, 0.0)];
        let e2 = vec![check(0.004, None, 0.0), check(0.004, None, 0.0), check(0.004, None, 0.0)];
        let c = calibrate(&[e1, e2], 1.0, 1.25, 0.1, 3).expect("calibration");
        assert_eq!(c.episodes, 2);
        assert!((c.increment_quantile_m - 0.008).abs() < 1e-12, "the spike is not held: {}", c.increment_quantile_m);
        assert!((c.drift_excess_quantile_m - 0.007).abs() < 1e-12, "{}", c.drift_excess_quantile_m);
        assert!((c.delta_min - 0.01).abs() < 1e-12 && (c.drift_min - 0.0088).abs() < 1e-12, "{} {}", c.delta_min, c.drift_min);
        assert!(calibrate(&[], 0.99, 1.25, 0.1, 3).is_none());
    }

    #[test]
    fn the_combined_calibration_takes_the_looser_floor_of_each() {
        let e = vec![check(0.008, Some(0.02), 0.0); 3];
        let expert = calibrate(std::slice::from_ref(&e), 0.99, 1.0, 0.1, 3).expect("calibration");
        let mut policy = expert.clone();
        policy.delta_min = 0.004;
        policy.drift_min = 0.05;
        policy.source = "policy".into();
        let both = policy.or_looser(&expert);
        assert_eq!((both.delta_min, both.drift_min), (expert.delta_min, 0.05));
        assert!(both.source.contains("policy") && both.source.contains("expert"), "{}", both.source);
    }
}
