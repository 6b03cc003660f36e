//! The training losses of docs/method.md with analytic gradients with respect to the predicted
//! Δp sequence (and the predicted anchors for `L_Δp`). Max and min are subgradients at the
//! arg-max / arg-min, the first index winning ties.
//!
//! ```text
//! L_Δp   = (1/K) Σ_k ρ(‖Δp̃_k − Δp_{τ_k}‖₂)                ρ = Huber(β) | L1
//! δ(X)   = σ · max_τ dist(g(X)_τ, Polyline(Δp_{τ_1}, …, Δp_{τ_K}))
//! L_buf  = [δ(Ã) − δ(A)]₊
//! L_cons = Σ_j w_{τ_j} ‖C(g(Ã))_{τ_j} − C(g(A))_{τ_j}‖²,     w_τ = 2τ / (T(T+1))
//! L_corr = w(s) (L_buf + L_cons),                          w(s) = 1 − s
//! ```

use crate::geom::{norm, scale, sub, V3};
use crate::width::{all_finite, anchor_polyline, check_anchors, width_raw, CorridorError, CorridorSpace};
use crate::K_MAX;

/// The robust penalty ρ of `L_Δp`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Penalty {
    /// PyTorch's SmoothL1 convention: `0.5 r²/β` for `r < β`, else `r − β/2` (β > 0).
    Huber {
        /// Transition point (metres).
        beta: f64,
    },
    /// `ρ(r) = r`.
    L1,
}

impl Default for Penalty {
    fn default() -> Self {
        Self::Huber { beta: 0.01 }
    }
}

/// Which corridor terms are on, and the corridor's geometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossConfig {
    /// Increment space (the paper, default) or position space (ablation).
    pub space: CorridorSpace,
    /// Corridor scale σ (the paper's "scaled"), default 1.
    pub sigma: f64,
    /// `L_buf` on.
    pub buffer: bool,
    /// `L_cons` on.
    pub consistency: bool,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self { space: CorridorSpace::Increment, sigma: 1.0, buffer: true, consistency: true }
    }
}

/// Per-sample corridor loss terms.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct CorridorLoss {
    /// `L_buf` (0 when off).
    pub l_buf: f64,
    /// `L_cons` (0 when off).
    pub l_cons: f64,
    /// δ(Ã): the prediction's width against the ground-truth anchor polyline.
    pub delta_pred: f64,
    /// δ(A): the ground truth's own width.
    pub delta_gt: f64,
}

/// The noise-level weight `w(s) = 1 − s` of `L_corr` (s = 1 is pure noise).
#[inline]
pub fn noise_weight(s: f64) -> f64 {
    1.0 - s
}

/// `w_τ = 2τ/(T(T+1))` for the 0-based step index `i` (τ = i + 1).
#[inline]
pub fn cons_weight(i: usize, t: usize) -> f64 {
    2.0 * (i as f64 + 1.0) / (t as f64 * (t as f64 + 1.0))
}

/// `L_buf` and `L_cons` of one sample.
///
/// `pred`, `gt`: T×3 predicted and ground-truth Δp; `anchors`: the ground-truth anchor step
/// indices (0-based, strictly increasing). `grad_buf` / `grad_cons` (T×3 each, optional)
/// receive `∂L_buf/∂pred` and `∂L_cons/∂pred` (overwritten; zero for a term that is off).
///
/// # Example
/// ```rust
/// use corridor::{corridor_loss, LossConfig, V3};
///
/// // Ground truth: 20 steps along x, then 10 up; its anchors at the corner and the end.
/// let gt: Vec<V3> = (0..30).map(|i| if i < 20 { [0.01, 0.0, 0.0] } else { [0.0, 0.0, 0.01] }).collect();
/// let anchors = [19u16, 29];
/// let cfg = LossConfig::default();
///
/// // A prediction equal to the ground truth costs nothing.
/// let l = corridor_loss(&gt, &gt, &anchors, &cfg, None, None)?;
/// assert_eq!((l.l_buf, l.l_cons), (0.0, 0.0));
///
/// // One that wobbles 4 mm sideways at step 5 is wider than the ground truth's corridor;
/// // descending the gradient of L_buf takes the wobble out.
/// let mut pred = gt.clone();
/// pred[5][1] = 0.004;
/// let mut grad = vec![[0.0; 3]; 30];
/// let l = corridor_loss(&pred, &gt, &anchors, &cfg, Some(&mut grad), None)?;
/// assert!(l.delta_pred > l.delta_gt && l.l_buf > 0.0 && l.l_cons > 0.0);
/// assert!(grad[5][1] > 0.0);
/// # Ok::<(), corridor::CorridorError>(())
/// ```
pub fn corridor_loss(
    pred: &[V3],
    gt: &[V3],
    anchors: &[u16],
    cfg: &LossConfig,
    grad_buf: Option<&mut [V3]>,
    grad_cons: Option<&mut [V3]>,
) -> Result<CorridorLoss, CorridorError> {
    let t = pred.len();
    if gt.len() != t {
        return Err(CorridorError::LengthMismatch);
    }
    check_anchors(t, anchors)?;
    if !(cfg.sigma.is_finite() && cfg.sigma >= 0.0) {
        return Err(CorridorError::BadParameter);
    }
    if grad_buf.as_ref().is_some_and(|g| g.len() != t) || grad_cons.as_ref().is_some_and(|g| g.len() != t) {
        return Err(CorridorError::LengthMismatch);
    }
    if !all_finite(pred) || !all_finite(gt) {
        return Err(CorridorError::NonFinite);
    }
    let mut out = CorridorLoss::default();

    if cfg.buffer {
        let mut verts = [[0.0; 3]; K_MAX + 1];
        let n = anchor_polyline(gt, anchors, cfg.space, &mut verts);
        let wp = width_raw(pred, &verts[..n], cfg.space);
        let wg = width_raw(gt, &verts[..n], cfg.space);
        out.delta_pred = cfg.sigma * wp.delta;
        out.delta_gt = cfg.sigma * wg.delta;
        let active = out.delta_pred > out.delta_gt;
        out.l_buf = if active { out.delta_pred - out.delta_gt } else { 0.0 };
        if let Some(g) = grad_buf {
            g.fill([0.0; 3]);
            if active {
                let u = scale(wp.proj.grad(wp.point), cfg.sigma);
                match cfg.space {
                    CorridorSpace::Increment => g[wp.argmax] = u,
                    // P̃_m = Σ_{j≤m} Δp̃_j, so every step up to the arg-max moves it.
                    CorridorSpace::Position => g[..=wp.argmax].fill(u),
                }
            }
        }
    } else if let Some(g) = grad_buf {
        g.fill([0.0; 3]);
    }

    if cfg.consistency {
        // Cumulative difference at each anchor step, then the reverse cumulative sum of
        // 2·w·diff gives ∂/∂pred_m = Σ_{j: τ_j ≥ m} 2 w_{τ_j} diff_j.
        let mut diffs = [[0.0; 3]; K_MAX];
        let mut acc = [0.0; 3];
        let mut next = 0usize;
        for i in 0..t {
            acc = [acc[0] + pred[i][0] - gt[i][0], acc[1] + pred[i][1] - gt[i][1], acc[2] + pred[i][2] - gt[i][2]];
            if next < anchors.len() && anchors[next] as usize == i {
                let w = cons_weight(i, t);
                out.l_cons += w * (acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]);
                diffs[next] = scale(acc, 2.0 * w);
                next += 1;
            }
        }
        if let Some(g) = grad_cons {
            let mut run = [0.0; 3];
            let mut j = anchors.len();
            for i in (0..t).rev() {
                while j > 0 && anchors[j - 1] as usize >= i {
                    if anchors[j - 1] as usize == i {
                        run = [run[0] + diffs[j - 1][0], run[1] + diffs[j - 1][1], run[2] + diffs[j - 1][2]];
                    }
                    j -= 1;
                }
                g[i] = run;
            }
        }
    } else if let Some(g) = grad_cons {
        g.fill([0.0; 3]);
    }
    Ok(out)
}

/// `L_Δp` of one sample: predicted anchor increments against their targets `Δp_{τ_k}` (K×3
/// each). `grad` (K×3, optional) receives `∂L_Δp/∂pred` (overwritten).
///
/// # Example
/// ```rust
/// use corridor::{anchor_loss, Penalty};
///
/// let target = [[0.01, 0.0, 0.0], [0.0, 0.0, 0.01]];
/// let pred = [[0.01, 0.0, 0.0], [0.0, 0.0, 0.04]]; // the second anchor 3 cm off
/// let mut grad = [[0.0; 3]; 2];
/// let l = anchor_loss(&pred, &target, Penalty::Huber { beta: 0.01 }, Some(&mut grad))?;
/// // Beyond β, SmoothL1 is linear: (r − β/2), averaged over K = 2.
/// assert!((l - (0.03 - 0.005) / 2.0).abs() < 1e-12);
/// assert!(grad[1][2] > 0.0 && grad[0] == [0.0; 3]);
/// # Ok::<(), corridor::CorridorError>(())
/// ```
pub fn anchor_loss(pred: &[V3], target: &[V3], penalty: Penalty, grad: Option<&mut [V3]>) -> Result<f64, CorridorError> {
    let k = pred.len();
    if k == 0 || k > K_MAX {
        return Err(CorridorError::BadAnchorCount { k });
    }
    if target.len() != k || grad.as_ref().is_some_and(|g| g.len() != k) {
        return Err(CorridorError::LengthMismatch);
    }
    if let Penalty::Huber { beta } = penalty {
        if !(beta.is_finite() && beta > 0.0) {
            return Err(CorridorError::BadParameter);
        }
    }
    if !all_finite(pred) || !all_finite(target) {
        return Err(CorridorError::NonFinite);
    }
    let inv_k = 1.0 / k as f64;
    let mut loss = 0.0;
    let mut grad = grad;
    for j in 0..k {
        let d = sub(pred[j], target[j]);
        let r = norm(d);
        let (rho, g) = match penalty {
            Penalty::Huber { beta } if r < beta => (0.5 * r * r / beta, scale(d, 1.0 / beta)),
            Penalty::Huber { beta } => (r - 0.5 * beta, scale(d, 1.0 / r)),
            Penalty::L1 if r > 0.0 => (r, scale(d, 1.0 / r)),
            Penalty::L1 => (0.0, [0.0; 3]),
        };
        loss += rho;
        if let Some(gr) = grad.as_deref_mut() {
            gr[j] = scale(g, inv_k);
        }
    }
    Ok(loss * inv_k)
}
