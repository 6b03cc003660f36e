//! Real-time chunking's arithmetic, shared by the policy process's sampler and the PyTorch
//! serve path (through the extension): how many steps a chunk freezes, which rows the sampler
//! guides toward the reported plan, with what weight (docs/method.md, "Latency and real-time
//! chunking"). `no_std`, heap-free.

use crate::msg::Observation;

/// The steps of `obs`'s plan a chunk of `t` steps answering it freezes: the executor's delay
/// estimate, at most the plan's rows and the chunk's length.
pub fn frozen_steps(obs: &Observation, t: usize) -> usize {
    (obs.delay_steps as usize).min(obs.plan_steps as usize).min(t)
}

/// The guided overlap: the old plan's `plan_steps`, at most `horizon` past the frozen ones.
pub fn guided_overlap(frozen: usize, plan_steps: usize, horizon: usize) -> usize {
    plan_steps.min(frozen + horizon)
}

/// The soft mask of real-time chunking over a chunk of `out.len()` steps: 1 on the `frozen`
/// steps, then decaying exponentially to 0 at the end of the overlap (the steps guided,
/// [`guided_overlap`]), 0 after it:
/// `w_i = c_i (e^{c_i} − 1)/(e − 1)` with `c_i = (overlap − i)/(overlap − frozen + 1)`.
pub fn soft_mask(frozen: usize, overlap: usize, out: &mut [f32]) {
    let overlap = overlap.max(frozen);
    let span = (overlap - frozen + 1) as f32;
    let e1 = core::f32::consts::E - 1.0;
    for (i, w) in out.iter_mut().enumerate() {
        *w = if i < frozen {
            1.0
        } else if i < overlap {
            let c = (overlap - i) as f32 / span;
            c * (libm::expf(c) - 1.0) / e1
        } else {
            0.0
        };
    }
}

/// The guidance weight at flow time `s` (our convention: s = 1 noise, s = 0 data; the paper's
/// τ = 1 − s): `min(β, (1 − τ)/(τ r²))` with `r² = (1 − τ)²/(τ² + (1 − τ)²)`, β at τ = 0.
pub fn guidance_weight(s: f32, beta: f32) -> f32 {
    let tau = 1.0 - s;
    if tau <= 0.0 {
        return beta;
    }
    let r2 = (1.0 - tau) * (1.0 - tau) / (tau * tau + (1.0 - tau) * (1.0 - tau));
    if r2 <= 0.0 {
        return beta;
    }
    ((1.0 - tau) / (tau * r2)).min(beta)
}

/// The catch-up's share per step over `out.len()` steps: Hann weights, `sin²(π(j + ½)/n)`
/// normalized to sum to 1, so the correction's rate rises from 0 and falls back to 0 and adds
/// no velocity step of its own at either end of it.
pub fn catch_up_weights(out: &mut [f32]) {
    let n = out.len();
    let mut total = 0.0f32;
    for (j, w) in out.iter_mut().enumerate() {
        let s = libm::sinf(core::f32::consts::PI * (j as f32 + 0.5) / n as f32);
        *w = s * s;
        total += *w;
    }
    if total > 0.0 {
        out.iter_mut().for_each(|w| *w /= total);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mask_is_one_on_the_frozen_steps_decays_over_the_overlap_and_is_zero_after() {
        let mut w = [0.0f32; 20];
        soft_mask(3, 10, &mut w);
        assert_eq!(&w[..3], &[1.0, 1.0, 1.0]);
        // c_3 = 7/8: just below 1; strictly decreasing to the end of the overlap.
        assert!(w[3] < 1.0 && w[3] > 0.7, "{}", w[3]);
        assert!(w[3..10].windows(2).all(|p| p[1] < p[0]), "{w:?}");
        assert!(w[9] > 0.0 && w[9] < 0.1, "{}", w[9]);
        assert!(w[10..].iter().all(|&x| x == 0.0));
        // No plan: nothing guided; a frozen count beyond the overlap freezes what there is.
        soft_mask(0, 0, &mut w);
        assert!(w.iter().all(|&x| x == 0.0));
        soft_mask(4, 2, &mut w);
        assert_eq!(&w[..5], &[1.0, 1.0, 1.0, 1.0, 0.0]);
    }

    #[test]
    fn the_guidance_weight_is_clipped_at_beta_near_noise_and_near_data() {
        assert_eq!(guidance_weight(1.0, 5.0), 5.0);
        // τ = 0.5: r² = 0.5, (1 − τ)/(τ r²) = 2.
        assert!((guidance_weight(0.5, 5.0) - 2.0).abs() < 1e-6);
        assert_eq!(guidance_weight(0.05, 5.0), 5.0);
        assert!(guidance_weight(0.5, 1.0) <= 1.0);
    }

    #[test]
    fn the_catch_up_weights_sum_to_one_and_rise_and_fall_symmetrically() {
        let mut w = [0.0f32; 10];
        catch_up_weights(&mut w);
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(w[0] < w[2] && w[2] < w[4] && (w[4] - w[5]).abs() < 1e-7 && (w[0] - w[9]).abs() < 1e-7, "{w:?}");
        let mut one = [0.0f32; 1];
        catch_up_weights(&mut one);
        assert_eq!(one, [1.0]);
        catch_up_weights(&mut []);
    }

    #[test]
    fn frozen_steps_and_the_overlap_are_capped() {
        let mut o = Observation::zeroed();
        (o.plan_steps, o.delay_steps) = (8, 6);
        assert_eq!(frozen_steps(&o, 50), 6);
        assert_eq!(frozen_steps(&o, 4), 4);
        o.plan_steps = 2;
        assert_eq!(frozen_steps(&o, 50), 2);
        o.delay_steps = 0;
        assert_eq!(frozen_steps(&o, 50), 0);
        assert_eq!(guided_overlap(0, 30, 0), 0);
        assert_eq!(guided_overlap(6, 30, 4), 10);
        assert_eq!(guided_overlap(6, 8, 4), 8);
    }
}
