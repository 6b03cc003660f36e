//! What a policy does about its own latency: the plan in force keeps executing while it
//! computes, so the chunk it sends takes effect some steps after the observation it answers.
//! The observation reports that plan (`Observation::plan`, `plan_steps`) and the executor's
//! estimate of the delay (`delay_steps`); docs/method.md ("Latency and real-time chunking").
//!
//! * [`Chunking::Drop`]: send the chunk as computed; the executor drops the steps that have
//!   passed by the time it arrives and splices the rest in (no continuity with the old plan).
//! * [`Chunking::Aggregate`]: LeRobot's async-inference aggregation, reimplemented from its
//!   documentation: where the new chunk overlaps the old plan (the same future time steps), the
//!   sent action is a weighted average, `w_old · old + (1 − w_old) · new` (LeRobot's
//!   `weighted_average`: 0.3 / 0.7); the executor then drops the passed steps as for `Drop`.
//! * [`Chunking::Rtc`]: real-time chunking (Black et al. 2025): the steps that will have run
//!   before the chunk arrives are frozen to the old plan (copied, so the executor can check them
//!   bit for bit and splice after them), and a flow-matching sampler is guided toward the old
//!   plan on them (and, with a horizon, over more of the overlap with a soft mask:
//!   [`soft_mask`], [`GuideMethod`]).

use corridor::msg::{layout, ActionChunk, Observation, PLAN_COLS};
pub use corridor::rtc::{frozen_steps, guidance_weight, guided_overlap, soft_mask};

/// How a chunk answers an observation made while an older plan runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Chunking {
    /// As computed; the executor drops the passed steps.
    Drop,
    /// Overlapping steps averaged with the old plan, `old_weight` on the old one.
    Aggregate {
        /// Weight of the old plan's action, in [0, 1].
        old_weight: f32,
    },
    /// Frozen prefix plus guided sampling (the guidance in samplers that support it).
    Rtc(RtcGuide),
}

/// Real-time chunking's guidance of a flow-matching sampler toward the reported plan Y, row
/// weights W from the soft mask ([`soft_mask`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RtcGuide {
    /// How the sampler is steered.
    pub method: GuideMethod,
    /// Steps after the frozen ones over which the soft mask decays to 0 (at most the old
    /// plan's rest); 0: only the frozen rows are guided. The paper guides the whole overlap.
    pub horizon: usize,
}

/// How a guided sampler is steered toward the plan (docs/method.md, "Latency and real-time
/// chunking").
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GuideMethod {
    /// No guidance: the chunk is sampled as without a plan, and only its frozen rows are
    /// replaced (by the runner) with the plan's.
    None,
    /// Inpainting: after each Euler step the guided rows are set to where the flow path from
    /// the chunk's own noise ξ to the plan is at the new time, weighted by W:
    /// `z ← W·((1 − s')Y + s'ξ) + (1 − W)·z`. The network then sees the frozen rows as it
    /// would see data, and conditions the rest on them.
    Inpaint,
    /// The paper's pull toward the plan with its clipped weight β, the identity standing in for
    /// the network's Jacobian: `z ← z − Δv + Δ·min(β, (1 − τ)/(τ r²))·W ⊙ (Y − x̂)`.
    Pull {
        /// Largest guidance weight (the paper's 5).
        beta: f32,
    },
}

impl Chunking {
    /// LeRobot's default aggregation weight on the old chunk.
    pub const LEROBOT_OLD_WEIGHT: f32 = 0.3;
    /// The RTC paper's guidance clip β.
    pub const RTC_BETA: f32 = 5.0;
    /// The default guidance horizon after the frozen steps: none (measured, docs/method.md).
    pub const RTC_HORIZON: usize = 0;

    /// Short name (logs, summaries).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Drop => "drop",
            Self::Aggregate { .. } => "aggregate",
            Self::Rtc { .. } => "rtc",
        }
    }
}

/// Real-time chunking's hard part: copy the first `frozen` rows of the observation's plan
/// into `out` (columns `..PLAN_COLS`, exactly as reported) and declare them frozen.
pub fn freeze(out: &mut ActionChunk, obs: &Observation, frozen: usize) {
    for (row, plan) in out.actions.iter_mut().zip(&obs.plan).take(frozen) {
        row[..PLAN_COLS].copy_from_slice(plan);
    }
    out.frozen = frozen as u32;
}

/// LeRobot's aggregation over the overlap of `out` with the observation's plan: every
/// column of the action and planned Δp, `old_weight · old + (1 − old_weight) · new`; the
/// gripper stays within its range (a convex combination of two values in it).
pub fn aggregate(out: &mut ActionChunk, obs: &Observation, old_weight: f32) {
    let overlap = (obs.plan_steps as usize).min(out.t as usize);
    for (row, plan) in out.actions.iter_mut().zip(&obs.plan).take(overlap) {
        for (x, &old) in row[..PLAN_COLS].iter_mut().zip(plan) {
            *x = old_weight * old + (1.0 - old_weight) * *x;
        }
        row[layout::GRIPPER] = row[layout::GRIPPER].clamp(-1.0, 1.0);
    }
    out.frozen = 0;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs_with_plan(rows: usize, value: f32, delay: u32) -> Observation {
        let mut o = Observation::zeroed();
        o.plan_seq = 9;
        o.plan_steps = rows as u32;
        o.delay_steps = delay;
        for r in o.plan.iter_mut().take(rows) {
            r.fill(value);
            r[layout::GRIPPER] = 1.0;
        }
        o
    }

    #[test]
    fn freezing_copies_the_reported_rows_exactly_and_no_more() {
        let o = obs_with_plan(8, 0.004, 6);
        let mut c = ActionChunk::example();
        let before = c;
        let f = frozen_steps(&o, c.t as usize);
        assert_eq!(f, 6);
        freeze(&mut c, &o, f);
        assert_eq!(c.frozen, 6);
        for i in 0..6 {
            assert_eq!(c.actions[i][..PLAN_COLS], o.plan[i]);
            assert_eq!(c.actions[i][PLAN_COLS..], before.actions[i][PLAN_COLS..], "columns past the plan's are the policy's");
        }
        assert_eq!(c.actions[6], before.actions[6]);
        // The delay is capped by the plan's rows and the chunk's length.
        assert_eq!(frozen_steps(&obs_with_plan(2, 0.0, 6), 50), 2);
        assert_eq!(frozen_steps(&obs_with_plan(8, 0.0, 6), 4), 4);
    }

    #[test]
    fn with_no_delay_measured_and_no_horizon_nothing_is_frozen_or_guided() {
        // `rtc` is then `drop` exactly (lockstep without a simulated latency).
        let o = obs_with_plan(30, 0.004, 0);
        assert_eq!(frozen_steps(&o, 50), 0);
        assert_eq!(guided_overlap(0, 30, Chunking::RTC_HORIZON), 0);
    }

    #[test]
    fn aggregation_averages_the_overlap_only() {
        let o = obs_with_plan(5, 0.01, 0);
        let mut c = ActionChunk::example();
        let before = c;
        aggregate(&mut c, &o, 0.3);
        for i in 0..5 {
            let want = 0.3 * 0.01 + 0.7 * before.actions[i][0];
            assert!((c.actions[i][0] - want).abs() < 1e-9);
            assert!((c.actions[i][layout::GRIPPER] - (0.3 + 0.7 * before.actions[i][layout::GRIPPER])).abs() < 1e-6);
        }
        assert_eq!(c.actions[5..], before.actions[5..]);
        assert_eq!(c.frozen, 0);
    }
}
