//! Batch entry points over flat, row-major slices, so a binding (pyo3/numpy) can pass its
//! buffers without copies: `dp` is B×T×3, `anchors` B×K, outputs B or B×T×3. f32 and f64 both
//! work; the math runs in f64 either way. Each sample is independent, so a caller spreads a
//! batch over threads by splitting it into contiguous sub-batches.

use crate::anchors::{AnchorError, AnchorSelector, SelectionMode};
use crate::geom::V3;
use crate::loss::{anchor_loss, corridor_loss, LossConfig, Penalty};
use crate::lanes::{self, Workspace};
use crate::width::{corridor_width, CorridorError, CorridorSpace};
use crate::{K_MAX, T_MAX};

/// A float element of a batch buffer.
pub trait Scalar: Copy {
    /// Widen to f64.
    fn to_f64(self) -> f64;
    /// Narrow from f64.
    fn from_f64(v: f64) -> Self;
    /// No inf or NaN in `v` (widened to f64, as the per-sample functions test it).
    #[inline]
    fn all_finite(v: &[Self]) -> bool {
        v.iter().all(|x| x.to_f64().is_finite())
    }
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
    /// Exponent bits all ones ⇔ inf or NaN, ORed without a branch (so it vectorizes).
    #[inline(always)]
    fn all_finite(v: &[Self]) -> bool {
        const EXP: u32 = 0x7f80_0000;
        v.iter().fold(0u32, |bad, x| bad | ((x.to_bits() & EXP) == EXP) as u32) == 0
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
    /// Exponent bits all ones ⇔ inf or NaN, ORed without a branch (so it vectorizes).
    #[inline(always)]
    fn all_finite(v: &[Self]) -> bool {
        const EXP: u64 = 0x7ff0_0000_0000_0000;
        v.iter().fold(0u64, |bad, x| bad | ((x.to_bits() & EXP) == EXP) as u64) == 0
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

/// An implementation of [`corridor_loss_batch`]. Every one computes the same arithmetic in the
/// same order, so all give the same bits; they differ only in speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// One sample at a time through [`corridor_loss`]: the reference.
    Scalar,
    /// Lanes across samples (module `lanes`), compiled for the build's baseline instruction set.
    Lanes,
    /// The lane kernel compiled for AVX2 (x86_64 with the `std` feature; detected at run time).
    Avx2,
    /// The lane kernel compiled for AVX-512F (x86_64 with the `std` feature; detected at run time).
    Avx512,
}

impl Kernel {
    /// Every kernel, slowest first.
    pub const ALL: [Self; 4] = [Self::Scalar, Self::Lanes, Self::Avx2, Self::Avx512];

    /// Whether this build on this CPU can run the kernel.
    pub fn available(self) -> bool {
        match self {
            Self::Scalar | Self::Lanes => true,
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            Self::Avx2 => lanes::Avx2::detect().is_some(),
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            Self::Avx512 => lanes::Avx512::detect().is_some(),
            #[cfg(not(all(feature = "std", target_arch = "x86_64")))]
            Self::Avx2 | Self::Avx512 => false,
        }
    }

    /// The kernel [`corridor_loss_batch`] runs: the widest available.
    pub fn best() -> Self {
        match Self::ALL.iter().rev().find(|k| k.available()) {
            Some(&k) => k,
            None => Self::Lanes,
        }
    }
}

/// `L_buf` and `L_cons` for each sample, with gradients scaled by `weights[b]` (e.g. w(s), or
/// the upstream gradient) when given, by 1 otherwise. Losses are not weighted. `out` is a
/// [`CorridorLossOut`] (the two gradients apart, each optional) or a [`CorridorLossSumOut`]
/// (their sum in one buffer). Runs [`Kernel::best`]; the results are those of
/// [`corridor_loss`] on each sample, bit for bit.
#[allow(clippy::too_many_arguments)]
pub fn corridor_loss_batch<'o, S: Scalar + 'o, I: AnchorIndex>(
    pred: &[S],
    gt: &[S],
    anchors: &[I],
    weights: Option<&[S]>,
    b: usize,
    t: usize,
    k: usize,
    cfg: &LossConfig,
    out: impl LossBuffers<'o, S>,
) -> Result<(), BatchError<CorridorError>> {
    corridor_loss_batch_with(Kernel::best(), &LossBatch { pred, gt, anchors, weights, b, t, k, cfg }, out)
}

/// [`corridor_loss_batch`] with a chosen [`Kernel`]; one this CPU cannot run
/// ([`Kernel::available`]) runs as [`Kernel::Lanes`].
pub fn corridor_loss_batch_with<'o, S: Scalar + 'o, I: AnchorIndex>(kernel: Kernel, batch: &LossBatch<'_, S, I>, out: impl LossBuffers<'o, S>) -> Result<(), BatchError<CorridorError>> {
    loss_batch(kernel, batch, out.into_out())
}

/// Buffers of [`corridor_loss_batch`] with the two gradients summed into one (what an autograd
/// adapter of `L_buf + L_cons` needs): no second buffer is written, nor added.
#[derive(Debug)]
pub struct CorridorLossSumOut<'a, S> {
    /// `L_buf` per sample (B).
    pub l_buf: &'a mut [S],
    /// `L_cons` per sample (B).
    pub l_cons: &'a mut [S],
    /// `g_buf + g_cons` (B×T×3), where `g_buf` and `g_cons` are the two gradients a
    /// [`CorridorLossOut`] receives (weighted, in `S`): the same bits as adding those buffers.
    pub grad: &'a mut [S],
}

/// The output buffers [`corridor_loss_batch`] accepts: [`CorridorLossOut`] or
/// [`CorridorLossSumOut`] (sealed).
pub trait LossBuffers<'a, S>: sealed::Into<'a, S> {}
impl<'a, S> LossBuffers<'a, S> for CorridorLossOut<'a, S> {}
impl<'a, S> LossBuffers<'a, S> for CorridorLossSumOut<'a, S> {}

/// The sealed side of [`LossBuffers`], and the one output form the kernels write through.
pub(crate) mod sealed {
    use super::{CorridorLossOut, CorridorLossSumOut};

    pub trait Into<'a, S> {
        fn into_out(self) -> Out<'a, S>;
    }
    impl<'a, S> Into<'a, S> for CorridorLossOut<'a, S> {
        fn into_out(self) -> Out<'a, S> {
            Out { l_buf: self.l_buf, l_cons: self.l_cons, grads: Grads::Separate { buf: self.grad_buf, cons: self.grad_cons } }
        }
    }
    impl<'a, S> Into<'a, S> for CorridorLossSumOut<'a, S> {
        fn into_out(self) -> Out<'a, S> {
            Out { l_buf: self.l_buf, l_cons: self.l_cons, grads: Grads::Sum(self.grad) }
        }
    }

    /// Where a corridor-loss batch writes its gradients.
    #[derive(Debug)]
    pub enum Grads<'a, S> {
        /// `weight · ∂L_buf/∂pred` and `weight · ∂L_cons/∂pred`, each optional.
        Separate { buf: Option<&'a mut [S]>, cons: Option<&'a mut [S]> },
        /// Their sum, each term rounded to `S` before the addition.
        Sum(&'a mut [S]),
    }

    /// The outputs of a corridor-loss batch.
    #[derive(Debug)]
    pub struct Out<'a, S> {
        pub l_buf: &'a mut [S],
        pub l_cons: &'a mut [S],
        pub grads: Grads<'a, S>,
    }
}
use sealed::{Grads, Out};

/// `S(a) + S(b)` in `S` (exact in f64 for f32 operands, then one rounding: f32 addition).
#[inline(always)]
pub(crate) fn add_s<S: Scalar>(a: S, b: S) -> S {
    S::from_f64(a.to_f64() + b.to_f64())
}

fn loss_batch<S: Scalar, I: AnchorIndex>(kernel: Kernel, args: &LossBatch<'_, S, I>, out: Out<'_, S>) -> Result<(), BatchError<CorridorError>> {
    let (b, t, k) = (args.b, args.t, args.k);
    check_tk(b, t, k, args.pred.len(), args.anchors.len()).map_err(shape)?;
    let n3 = b * t * 3;
    let grads_ok = match &out.grads {
        Grads::Separate { buf, cons } => buf.as_ref().is_none_or(|g| g.len() == n3) && cons.as_ref().is_none_or(|g| g.len() == n3),
        Grads::Sum(g) => g.len() == n3,
    };
    if args.gt.len() != n3 || out.l_buf.len() != b || out.l_cons.len() != b || args.weights.is_some_and(|w| w.len() != b) || !grads_ok {
        return Err(shape(CorridorError::LengthMismatch));
    }
    let mut out = out;
    // A bad σ fails every sample: the scalar path reports it for the first.
    if kernel == Kernel::Scalar || !(args.cfg.sigma.is_finite() && args.cfg.sigma >= 0.0) {
        return loss_scalar(args, &mut out, 0..b);
    }
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    match kernel {
        Kernel::Avx512 => {
            if let Some(isa) = lanes::Avx512::detect() {
                // SAFETY: the token exists only where AVX-512F was detected, the one
                // requirement of calling a function compiled with that feature.
                return unsafe { loss_lanes_avx512(isa, args, &mut out) };
            }
        }
        Kernel::Avx2 => {
            if let Some(isa) = lanes::Avx2::detect() {
                // SAFETY: the token exists only where AVX2 was detected.
                return unsafe { loss_lanes_avx2(isa, args, &mut out) };
            }
        }
        Kernel::Scalar | Kernel::Lanes => {}
    }
    loss_lanes_base(args, &mut out)
}

/// The inputs of a corridor-loss batch, as [`corridor_loss_batch`] takes them.
#[derive(Clone, Copy, Debug)]
pub struct LossBatch<'a, S, I> {
    /// Predicted Δp (B×T×3).
    pub pred: &'a [S],
    /// Ground-truth Δp (B×T×3).
    pub gt: &'a [S],
    /// Ground-truth anchor step indices (B×K).
    pub anchors: &'a [I],
    /// Per-sample gradient weights (B), 1 when absent.
    pub weights: Option<&'a [S]>,
    /// Batch size B.
    pub b: usize,
    /// Chunk length T.
    pub t: usize,
    /// Anchor count K.
    pub k: usize,
    /// Terms and geometry.
    pub cfg: &'a LossConfig,
}

/// The reference: samples `range`, one at a time through [`corridor_loss`].
fn loss_scalar<S: Scalar, I: AnchorIndex>(
    a: &LossBatch<'_, S, I>,
    out: &mut Out<'_, S>,
    range: core::ops::Range<usize>,
) -> Result<(), BatchError<CorridorError>> {
    let (t, k) = (a.t, a.k);
    let (mut p, mut g, mut idx) = ([[0.0; 3]; T_MAX], [[0.0; 3]; T_MAX], [0u16; K_MAX]);
    let (mut gb, mut gc) = ([[0.0; 3]; T_MAX], [[0.0; 3]; T_MAX]);
    let (want_buf, want_cons) = match &out.grads {
        Grads::Separate { buf, cons } => (buf.is_some(), cons.is_some()),
        Grads::Sum(_) => (true, true),
    };
    for i in range {
        let err = |error| BatchError { sample: i, error };
        let r = i * t * 3..(i + 1) * t * 3;
        load3(&a.pred[r.clone()], &mut p[..t]);
        load3(&a.gt[r.clone()], &mut g[..t]);
        load_idx(&a.anchors[i * k..(i + 1) * k], &mut idx).map_err(err)?;
        let w = a.weights.map_or(1.0, |w| w[i].to_f64());
        let l = corridor_loss(&p[..t], &g[..t], &idx[..k], a.cfg, want_buf.then_some(&mut gb[..t]), want_cons.then_some(&mut gc[..t])).map_err(err)?;
        out.l_buf[i] = S::from_f64(l.l_buf);
        out.l_cons[i] = S::from_f64(l.l_cons);
        match &mut out.grads {
            Grads::Separate { buf, cons } => {
                if let Some(o) = buf.as_deref_mut() {
                    store3(&gb[..t], &mut o[r.clone()], w);
                }
                if let Some(o) = cons.as_deref_mut() {
                    store3(&gc[..t], &mut o[r], w);
                }
            }
            Grads::Sum(o) => {
                for ((d, x), y) in o[r].chunks_exact_mut(3).zip(&gb[..t]).zip(&gc[..t]) {
                    for c in 0..3 {
                        d[c] = add_s(S::from_f64(x[c] * w), S::from_f64(y[c] * w));
                    }
                }
            }
        }
    }
    Ok(())
}

/// The lane kernel over the whole batch, [`lanes::LANES`] samples per group; a group holding an
/// invalid sample goes through [`loss_scalar`], which reports it.
#[inline(always)]
fn loss_lanes<S: Scalar, I: AnchorIndex, X: lanes::Isa>(
    isa: X,
    a: &LossBatch<'_, S, I>,
    out: &mut Out<'_, S>,
) -> Result<(), BatchError<CorridorError>> {
    let mut ws = Workspace::new();
    for s0 in (0..a.b).step_by(lanes::LANES) {
        if !lanes::group(isa, a, s0, out, &mut ws) {
            loss_scalar(a, out, s0..(s0 + lanes::LANES).min(a.b))?;
        }
    }
    Ok(())
}

fn loss_lanes_base<S: Scalar, I: AnchorIndex>(a: &LossBatch<'_, S, I>, out: &mut Out<'_, S>) -> Result<(), BatchError<CorridorError>> {
    loss_lanes(lanes::Portable, a, out)
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx2")]
fn loss_lanes_avx2<S: Scalar, I: AnchorIndex>(isa: lanes::Avx2, a: &LossBatch<'_, S, I>, out: &mut Out<'_, S>) -> Result<(), BatchError<CorridorError>> {
    loss_lanes(isa, a, out)
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f")]
fn loss_lanes_avx512<S: Scalar, I: AnchorIndex>(isa: lanes::Avx512, a: &LossBatch<'_, S, I>, out: &mut Out<'_, S>) -> Result<(), BatchError<CorridorError>> {
    loss_lanes(isa, a, out)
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
