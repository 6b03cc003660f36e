//! The per-chunk adapter: an [`Observation`] in, an [`ActionChunk`] out — the script rolled
//! out T steps **open-loop** on the predicted TCP pose, the first step continuing the velocity
//! of the previous chunk at the splice point. This is `corridor-policy --mode expert`.
//!
//! Columns: Δpos is the step, the planned realized Δp equals it (the arm tracks with velocity
//! feed-forward, and contact phases are planned so that nothing blocks the TCP), Δrot is the
//! orientation servo, the gripper column the command (−1 open, +1 closed). Anchors are the Δp
//! of the steps [`AnchorSelector`] picks (RDP + minimax DP).
use corridor::msg::{layout, ActionChunk, Observation, ObservationError};
use corridor::{AnchorError, AnchorSelector, SelectionMode, V3, K_MAX, T_MAX};
use nalgebra::Vector3;

use crate::script::{plan, Arrival, Phase, Rollout, ScriptConfig};
use crate::task::Task;
use crate::view::WorldView;
use crate::STEP_PERIOD_NS;

/// Why the chunk adapter produced no chunk.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ExpertError {
    /// The observation fails [`Observation::validate`].
    #[error("{0}")]
    Observation(#[from] ObservationError),
    /// The observation's task id is none of [`Task::ALL`].
    #[error("task_id {0} unknown to the scripted expert (0 reach, 1 push, 2 pick_place)")]
    UnknownTask(u32),
    /// The planned displacements admit no anchor selection.
    #[error("anchor selection failed: {0}")]
    Anchors(#[from] AnchorError),
}

/// Chunk adapter parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChunkConfig {
    /// The script.
    pub script: ScriptConfig,
    /// Chunk length T.
    pub t: usize,
    /// Anchors K.
    pub k: usize,
    /// Chunk step period (ns); the script's speeds are per 50 ms step.
    pub step_period_ns: u64,
    /// RDP tolerance of the anchor selection [m].
    pub rdp_epsilon: f64,
}

impl Default for ChunkConfig {
    fn default() -> Self {
        Self { script: ScriptConfig::default(), t: 50, k: 3, step_period_ns: STEP_PERIOD_NS, rdp_epsilon: 0.002 }
    }
}

/// What the adapter remembers of its last chunk (for velocity continuity at the splice).
#[derive(Clone, Copy, Debug)]
struct LastChunk {
    obs_seq: u64,
    t: usize,
    /// EE position of the observation it was planned from.
    ee: V3,
}

/// The scripted expert, one chunk per observation.
#[derive(Debug)]
pub struct ChunkExpert {
    cfg: ChunkConfig,
    selector: Box<AnchorSelector>,
    dp: [V3; T_MAX],
    /// Δpos of the last chunk sent (as sent, f32 → f64).
    last_dp: [V3; T_MAX],
    last: Option<LastChunk>,
    phase: Option<Phase>,
}

impl ChunkExpert {
    /// A new expert; `t` and `k` are clamped to the message capacities.
    pub fn new(mut cfg: ChunkConfig) -> Self {
        cfg.t = cfg.t.clamp(1, T_MAX);
        cfg.k = cfg.k.clamp(1, K_MAX.min(cfg.t));
        Self { cfg, selector: Box::new(AnchorSelector::new()), dp: [[0.0; 3]; T_MAX], last_dp: [[0.0; 3]; T_MAX], last: None, phase: None }
    }

    /// The configuration in force.
    pub fn config(&self) -> &ChunkConfig {
        &self.cfg
    }

    /// A new episode: forget the last chunk.
    pub fn reset(&mut self) {
        self.last = None;
        self.phase = None;
    }

    /// The phase the last chunk started in.
    pub fn last_phase(&self) -> Option<Phase> {
        self.phase
    }

    /// Velocity (m/step) the arm is commanded to move at when a chunk for `obs` is spliced in:
    /// the last executed step of the previous chunk, or zero at rest / without one.
    pub fn splice_velocity(&self, obs: &Observation) -> V3 {
        let Some(last) = self.last else { return [0.0; 3] };
        let n = obs.n_joints.min(corridor::JOINTS_MAX as u32) as usize;
        let resting = obs.qd[..n].iter().all(|v| v.abs() < 1e-3);
        if resting || obs.seq <= last.obs_seq {
            return [0.0; 3];
        }
        let used = obs.seq - last.obs_seq;
        if used > last.t as u64 {
            return [0.0; 3];
        }
        self.last_dp[used as usize - 1]
    }

    /// Realized minus planned EE displacement over the part of the last chunk executed before
    /// `obs` (None without a previous chunk in this episode): how honest the plan was.
    pub fn plan_error(&self, obs: &Observation) -> Option<V3> {
        let last = self.last?;
        let used = usize::try_from(obs.seq.checked_sub(last.obs_seq)?).ok()?.min(last.t);
        let planned = self.last_dp[..used].iter().fold(Vector3::from(last.ee), |acc, d| acc + Vector3::from(*d));
        Some((Vector3::from(obs.ee_pos) - planned).into())
    }

    /// Computes the chunk for `obs` into `out` (which arrives zeroed; the stamps are left to the
    /// caller) and returns the phase it starts in.
    pub fn infer(&mut self, obs: &Observation, out: &mut ActionChunk) -> Result<Phase, ExpertError> {
        obs.validate()?;
        let task = Task::from_task_id(obs.task_id).ok_or(ExpertError::UnknownTask(obs.task_id))?;
        let c = self.cfg;
        let view = WorldView::from_observation(obs);
        let (script, phase) = plan(task, &view, &c.script);
        let v0 = Vector3::from(self.splice_velocity(obs));
        let mut roll = Rollout::new(script, &c.script, Arrival::EXACT, &view.ee, v0, view.gripper_cmd);
        let t = c.t;
        for i in 0..t {
            let s = roll.next_step();
            let row = &mut out.actions[i];
            for k in 0..3 {
                row[layout::DPOS.start + k] = s.dpos[k] as f32;
                row[layout::DROT.start + k] = s.drot[k] as f32;
                row[layout::DP.start + k] = s.dpos[k] as f32;
            }
            row[layout::GRIPPER] = s.grip as f32;
            // What the executor's monitor will see: the f32 values actually sent.
            self.dp[i] = [row[layout::DP.start] as f64, row[layout::DP.start + 1] as f64, row[layout::DP.start + 2] as f64];
        }
        let sel = self.selector.select(&self.dp[..t], c.k, SelectionMode::Rdp { epsilon: c.rdp_epsilon })?;
        for (j, &idx) in sel.indices().iter().enumerate() {
            let d = self.dp[idx as usize];
            out.anchors[j] = [d[0] as f32, d[1] as f32, d[2] as f32];
        }
        out.t = t as u32;
        out.d = layout::D_MIN as u32;
        out.k = c.k as u32;
        out.step_period_ns = c.step_period_ns;
        self.last_dp[..t].copy_from_slice(&self.dp[..t]);
        self.last = Some(LastChunk { obs_seq: obs.seq, t, ee: obs.ee_pos });
        self.phase = Some(phase);
        Ok(phase)
    }
}
