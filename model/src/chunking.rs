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
pub use corridor::rtc::{catch_up_weights, frozen_steps, guidance_weight, guided_overlap, soft_mask};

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
    /// Catch-up: what the policy's own first rows would have moved beyond the frozen rows
    /// (Δpos, Δrot and planned Δp summed over the frozen steps, the policy's minus the plan's)
    /// is added back over this many steps after them, so the chunk rejoins the path the policy
    /// planned instead of running it shifted; 0: off ([`freeze_with_catch_up`]).
    pub catch_up: usize,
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
    /// The default catch-up after the frozen steps (docs/method.md).
    pub const RTC_CATCH_UP: usize = 10;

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

/// [`freeze`], then the catch-up: the difference between the rows the policy computed for the
/// frozen steps and the plan's (summed per motion column: Δpos, Δrot, planned Δp) is spread
/// over the next `steps` rows (fewer if the chunk ends first) with the weights of
/// [`catch_up_weights`]. The frozen steps then run
/// as the executor will run them, and the chunk still arrives where the policy planned to be, a
/// `1/steps` share of the difference per step instead of the jump that dropping the passed
/// steps makes at once. The gripper is not touched.
pub fn freeze_with_catch_up(out: &mut ActionChunk, obs: &Observation, frozen: usize, steps: usize) {
    const MOTION: [usize; 9] = [0, 1, 2, 3, 4, 5, layout::DP.start, layout::DP.start + 1, layout::DP.start + 2];
    let mut diff = [0.0f32; 9];
    for (row, plan) in out.actions.iter().zip(&obs.plan).take(frozen) {
        for (d, &c) in diff.iter_mut().zip(&MOTION) {
            *d += row[c] - plan[c];
        }
    }
    freeze(out, obs, frozen);
    let end = (frozen + steps).min(out.t as usize);
    let n = end.saturating_sub(frozen);
    if n == 0 {
        return;
    }
    let mut w = [0.0f32; corridor::T_MAX];
    catch_up_weights(&mut w[..n]);
    for (row, &w) in out.actions[frozen..end].iter_mut().zip(&w[..n]) {
        for (d, &c) in diff.iter().zip(&MOTION) {
            row[c] += d * w;
        }
    }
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
    fn the_catch_up_keeps_the_frozen_rows_and_restores_where_the_policy_planned_to_be() {
        let o = obs_with_plan(20, 0.001, 6);
        let mut c = ActionChunk::example();
        let planned: f32 = (0..16).map(|i| c.actions[i][0]).sum();
        freeze_with_catch_up(&mut c, &o, 6, 10);
        assert_eq!(c.frozen, 6);
        for i in 0..6 {
            assert_eq!(c.actions[i][..PLAN_COLS], o.plan[i], "frozen rows exactly the plan's");
        }
        // Over the frozen steps and the catch-up, Δpos x sums to what the policy planned.
        let got: f32 = (0..16).map(|i| c.actions[i][0]).sum();
        assert!((got - planned).abs() < 1e-6, "{got} vs {planned}");
        // The gripper is left as computed after the frozen rows.
        assert_eq!(c.actions[7][layout::GRIPPER], ActionChunk::example().actions[7][layout::GRIPPER]);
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
