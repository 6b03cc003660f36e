//! `--mode expert`: the task library's scripted expert ([`corridor_tasks::ChunkExpert`], the
//! per-chunk adapter over the one script per task) behind the [`Policy`] interface. The
//! script, the scene geometry and the task ids are the library's; this file only adapts the
//! errors and logs each chunk's phase and how honest the previous plan was.
use corridor::msg::{layout, ActionChunk, Observation};
use corridor_tasks::{ChunkConfig, ChunkExpert, ExpertError, Phase};

use crate::policy::{ChunkShape, InferError, Policy};

/// The scripted expert policy.
#[derive(Debug)]
pub struct ScriptedExpert {
    inner: ChunkExpert,
}

impl ScriptedExpert {
    /// A new expert; `t` and `k` are clamped to the message capacities.
    pub fn new(cfg: ChunkConfig) -> Self {
        Self { inner: ChunkExpert::new(cfg) }
    }

    /// The configuration in force.
    pub fn config(&self) -> &ChunkConfig {
        self.inner.config()
    }

    /// The phase the last chunk started in.
    pub fn last_phase(&self) -> Option<Phase> {
        self.inner.last_phase()
    }

    /// Realized minus planned EE displacement over the part of the last chunk executed before
    /// `obs`; see [`ChunkExpert::plan_error`].
    pub fn plan_error(&self, obs: &Observation) -> Option<[f64; 3]> {
        self.inner.plan_error(obs)
    }
}

impl Policy for ScriptedExpert {
    fn shape(&self) -> ChunkShape {
        let c = self.inner.config();
        ChunkShape { t: c.t, d: layout::D_MIN, k: c.k, step_period_ns: c.step_period_ns }
    }

    fn name(&self) -> String {
        "scripted-expert".into()
    }

    fn reset(&mut self) {
        self.inner.reset();
    }

    fn infer(&mut self, obs: &Observation, out: &mut ActionChunk) -> Result<(), InferError> {
        // Both read the previous chunk, which `infer` replaces.
        let err = self.inner.plan_error(obs);
        let v0 = self.inner.splice_velocity(obs);
        let phase = self.inner.infer(obs, out).map_err(|e| match e {
            ExpertError::Anchors(a) => InferError::Anchors(a),
            other => InferError::Observation(other.to_string()),
        })?;
        tracing::debug!(
            plan_error_mm = err.map(|e| (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt() * 1e3),
            obs_seq = obs.seq,
            ?phase,
            ee = ?obs.ee_pos,
            object = ?obs.object,
            goal = ?obs.goal,
            gripper = obs.gripper,
            width = obs.gripper_width,
            v0 = ?v0,
            "expert chunk"
        );
        Ok(())
    }
}
