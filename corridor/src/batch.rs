//! Batch entry points over flat, row-major slices, so a binding (pyo3/numpy) can pass its
//! buffers without copies: `dp` is B×T×3, `anchors` B×K, outputs B or B×T×3. f32 and f64 both
//! work; the math runs in f64 either way. Each sample is independent, so a caller spreads a
//! batch over threads by splitting it into contiguous sub-batches.

use crate::anchors::{AnchorError, AnchorSelector, SelectionMode};
use crate::geom::V3;
use crate::loss::{anchor_loss, corridor_loss, LossConfig, Penalty};
use crate::width::{corridor_width, CorridorError, CorridorSpace};
use crate::{K_MAX, T_MAX};

/// A float element of a batch buffer.
pub trait Scalar: Copy {
    /// Widen to f64.
    fn to_f64(self) -> f64;
    /// Narrow from f64.
    fn from_f64(v: f64) -> Self;
}
impl Scalar for f32 {
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}
impl Scalar for f64 {
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline]
    fn from_f64(v: f64) -> Self {
        v
    }
}

/// An integer element of an anchor-index buffer.
pub trait AnchorIndex: Copy {
    /// The index as `u16`, `None` if negative or too large.
    fn to_u16(self) -> Option<u16>;
}
macro_rules! anchor_index {
    ($($t:ty),*) => {$(
        impl AnchorIndex for $t {
            #[inline]
            fn to_u16(self) -> Option<u16> { u16::try_from(self).ok() }
        }
    )*};
}
anchor_index!(u16, u32, u64, usize, i32, i64);

/// Which sample of a batch failed, and why.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchError<E> {
    /// Sample index in the batch; `usize::MAX` for a problem with the batch's shape itself.
    pub sample: usize,
    /// The per-sample error.
    pub error: E,
}

impl<E: core::fmt::Display> core::fmt::Display for BatchError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.sample == usize::MAX {
            write!(f, "batch shape: {}", self.error)
        } else {
            write!(f, "sample {}: {}", self.sample, self.error)
        }
    }
}

#[cfg(feature = "std")]
impl<E: core::fmt::Debug + core::fmt::Display> std::error::Error for BatchError<E> {}

fn shape<E>(e: E) -> BatchError<E> {
    BatchError { sample: usize::MAX, error: e }
}

#[inline]
fn load3<S: Scalar>(src: &[S], dst: &mut [V3]) {
    for (d, s) in dst.iter_mut().zip(src.chunks_exact(3)) {
        *d = [s[0].to_f64(), s[1].to_f64(), s[2].to_f64()];
    }
}

#[inline]
fn store3<S: Scalar>(src: &[V3], dst: &mut [S], w: f64) {
    for (s, d) in src.iter().zip(dst.chunks_exact_mut(3)) {
        d[0] = S::from_f64(s[0] * w);
        d[1] = S::from_f64(s[1] * w);
        d[2] = S::from_f64(s[2] * w);
    }
}

fn load_idx<I: AnchorIndex>(src: &[I], dst: &mut [u16; K_MAX]) -> Result<(), CorridorError> {
    for (j, (d, s)) in dst.iter_mut().zip(src).enumerate() {
        *d = s.to_u16().ok_or(CorridorError::BadAnchorIndex { anchor: j })?;
    }
    Ok(())
}

fn check_tk(b: usize, t: usize, k: usize, len3: usize, lenk: usize) -> Result<(), CorridorError> {
    if t == 0 || t > T_MAX {
        return Err(CorridorError::BadSteps { t });
    }
    if k == 0 || k > K_MAX {
        return Err(CorridorError::BadAnchorCount { k });
    }
    if len3 != b * t * 3 || lenk != b * k {
        return Err(CorridorError::LengthMismatch);
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
/// Select K anchors for each of B chunks of `dp` (B×T×3). Writes the 0-based step indices into
/// `out_idx` (B×K) and, if given, each selection's worst-case error into `out_err` (B).
pub fn select_anchors_batch<S: Scalar>(
    dp: &[S],
    b: usize,
    t: usize,
    k: usize,
    mode: SelectionMode,
    sel: &mut AnchorSelector,
    out_idx: &mut [i64],
    mut out_err: Option<&mut [S]>,
) -> Result<(), BatchError<AnchorError>> {
    if t == 0 {
        return Err(shape(AnchorError::EmptyTrajectory));
    }
    if t > T_MAX {
        return Err(shape(AnchorError::TooManySteps { t }));
    }
    if k == 0 || k > K_MAX {
        return Err(shape(AnchorError::BadAnchorCount { k }));
    }
    if dp.len() != b * t * 3 || out_idx.len() != b * k || out_err.as_ref().is_some_and(|e| e.len() != b) {
        return Err(shape(AnchorError::LengthMismatch));
    }
    let mut buf = [[0.0; 3]; T_MAX];
    for i in 0..b {
        load3(&dp[i * t * 3..(i + 1) * t * 3], &mut buf[..t]);
        let s = sel.select(&buf[..t], k, mode).map_err(|error| BatchError { sample: i, error })?;
        for (o, &x) in out_idx[i * k..(i + 1) * k].iter_mut().zip(s.indices()) {
            *o = x as i64;
        }
        if let Some(e) = out_err.as_deref_mut() {
            e[i] = S::from_f64(s.max_error);
        }
    }
    Ok(())
}

/// δ of each chunk of `dp` against the anchor polyline of `gt` at `anchors` (B×K), into `out` (B).
#[allow(clippy::too_many_arguments)]
pub fn corridor_width_batch<S: Scalar, I: AnchorIndex>(
    dp: &[S],
    gt: &[S],
    anchors: &[I],
    b: usize,
    t: usize,
    k: usize,
    space: CorridorSpace,
    sigma: f64,
    out: &mut [S],
) -> Result<(), BatchError<CorridorError>> {
    check_tk(b, t, k, dp.len(), anchors.len()).map_err(shape)?;
    if gt.len() != dp.len() || out.len() != b {
        return Err(shape(CorridorError::LengthMismatch));
    }
    let (mut p, mut g, mut idx) = ([[0.0; 3]; T_MAX], [[0.0; 3]; T_MAX], [0u16; K_MAX]);
    for i in 0..b {
        let err = |error| BatchError { sample: i, error };
        load3(&dp[i * t * 3..(i + 1) * t * 3], &mut p[..t]);
        load3(&gt[i * t * 3..(i + 1) * t * 3], &mut g[..t]);
        load_idx(&anchors[i * k..(i + 1) * k], &mut idx).map_err(err)?;
        out[i] = S::from_f64(corridor_width(&p[..t], &g[..t], &idx[..k], space, sigma).map_err(err)?.delta);
    }
    Ok(())
}

/// Buffers a corridor-loss batch writes into; every slice optional except the losses.
#[derive(Debug)]
pub struct CorridorLossOut<'a, S> {
    /// `L_buf` per sample (B).
    pub l_buf: &'a mut [S],
    /// `L_cons` per sample (B).
    pub l_cons: &'a mut [S],
    /// `weight_b · ∂L_buf/∂pred` (B×T×3).
    pub grad_buf: Option<&'a mut [S]>,
    /// `weight_b · ∂L_cons/∂pred` (B×T×3).
    pub grad_cons: Option<&'a mut [S]>,
}

/// `L_buf` and `L_cons` for each sample, with gradients scaled by `weights[b]` (e.g. w(s), or
/// the upstream gradient) when given, by 1 otherwise. Losses are not weighted.
#[allow(clippy::too_many_arguments)]
pub fn corridor_loss_batch<S: Scalar, I: AnchorIndex>(
    pred: &[S],
    gt: &[S],
    anchors: &[I],
    weights: Option<&[S]>,
    b: usize,
    t: usize,
    k: usize,
    cfg: &LossConfig,
    out: CorridorLossOut<'_, S>,
) -> Result<(), BatchError<CorridorError>> {
    check_tk(b, t, k, pred.len(), anchors.len()).map_err(shape)?;
    let CorridorLossOut { l_buf, l_cons, mut grad_buf, mut grad_cons } = out;
    let n3 = b * t * 3;
    if gt.len() != n3
        || l_buf.len() != b
        || l_cons.len() != b
        || weights.is_some_and(|w| w.len() != b)
        || grad_buf.as_ref().is_some_and(|g| g.len() != n3)
        || grad_cons.as_ref().is_some_and(|g| g.len() != n3)
    {
        return Err(shape(CorridorError::LengthMismatch));
    }
    let (mut p, mut g, mut idx) = ([[0.0; 3]; T_MAX], [[0.0; 3]; T_MAX], [0u16; K_MAX]);
    let (mut gb, mut gc) = ([[0.0; 3]; T_MAX], [[0.0; 3]; T_MAX]);
    for i in 0..b {
        let err = |error| BatchError { sample: i, error };
        let r = i * t * 3..(i + 1) * t * 3;
        load3(&pred[r.clone()], &mut p[..t]);
        load3(&gt[r.clone()], &mut g[..t]);
        load_idx(&anchors[i * k..(i + 1) * k], &mut idx).map_err(err)?;
        let w = weights.map_or(1.0, |w| w[i].to_f64());
        let l = corridor_loss(
            &p[..t],
            &g[..t],
            &idx[..k],
            cfg,
            grad_buf.is_some().then_some(&mut gb[..t]),
            grad_cons.is_some().then_some(&mut gc[..t]),
        )
        .map_err(err)?;
        l_buf[i] = S::from_f64(l.l_buf);
        l_cons[i] = S::from_f64(l.l_cons);
        if let Some(o) = grad_buf.as_deref_mut() {
            store3(&gb[..t], &mut o[r.clone()], w);
        }
        if let Some(o) = grad_cons.as_deref_mut() {
            store3(&gc[..t], &mut o[r], w);
        }
    }
    Ok(())
}

/// `L_Δp` for each sample (`pred`, `target`: B×K×3) into `out` (B); `grad` (B×K×3) optional.
pub fn anchor_loss_batch<S: Scalar>(
    pred: &[S],
    target: &[S],
    b: usize,
    k: usize,
    penalty: Penalty,
    out: &mut [S],
    mut grad: Option<&mut [S]>,
) -> Result<(), BatchError<CorridorError>> {
    if k == 0 || k > K_MAX {
        return Err(shape(CorridorError::BadAnchorCount { k }));
    }
    let n3 = b * k * 3;
    if pred.len() != n3 || target.len() != n3 || out.len() != b || grad.as_ref().is_some_and(|g| g.len() != n3) {
        return Err(shape(CorridorError::LengthMismatch));
    }
    let (mut p, mut q, mut gr) = ([[0.0; 3]; K_MAX], [[0.0; 3]; K_MAX], [[0.0; 3]; K_MAX]);
    for (i, o_i) in out.iter_mut().enumerate() {
        let r = i * k * 3..(i + 1) * k * 3;
        load3(&pred[r.clone()], &mut p[..k]);
        load3(&target[r.clone()], &mut q[..k]);
        let l = anchor_loss(&p[..k], &q[..k], penalty, grad.is_some().then_some(&mut gr[..k]))
            .map_err(|error| BatchError { sample: i, error })?;
        *o_i = S::from_f64(l);
        if let Some(o) = grad.as_deref_mut() {
            store3(&gr[..k], &mut o[r], 1.0);
        }
    }
    Ok(())
}
