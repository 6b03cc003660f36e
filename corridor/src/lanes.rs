//! The lane kernel of [`crate::batch::corridor_loss_batch`]: [`LANES`] = 8 samples at a time,
//! one f64 lane per sample, in structure-of-arrays rows `[3·step + coordinate][lane]`.
//!
//! Why lanes across samples: one sample's scan is T = 50 points against K − 1 = 2 segments, too
//! short for vectors across its points to pay (tails, a horizontal max/arg-max, an AoS → SoA copy
//! per sample, a scalar, branchy consistency loop: the per-sample path ran its distance loop
//! two-wide and everything around it scalar). Across samples every step is the same
//! element-wise arithmetic with no tail, no horizontal reduction and no per-sample branch: the
//! width scans of the prediction and of the ground truth with their running max and arg-max,
//! the arg-max projections and gradients, the lane polylines, the cumulative sums of the
//! position space and of `L_cons`. What differs per sample is gathers (anchor vertices, the
//! arg-max points, `L_cons` at the anchors) and the gradient rows it writes.
//!
//! Every value is computed with the arithmetic of [`crate::loss::corridor_loss`], operation for
//! operation and in the same order (IEEE f64 add, mul, div, sqrt, min, max, compare; no fused
//! multiply-add, which Rust never forms on its own), so the results are bit for bit those of the
//! scalar path whatever instruction set the body is compiled for (`tests/kernels.rs` checks it).
//! The only per-ISA code is the 8 × 8 transpose that turns eight samples into lanes ([`Isa`]).

// Lane loops index several arrays by the lane `l`: the form the vectorizer turns into packed ops.
#![allow(clippy::needless_range_loop)]

use crate::batch::sealed::{Grads, Out};
use crate::batch::{add_s, AnchorIndex, LossBatch, Scalar};
use crate::geom::{scale, sqrt, V3};
use crate::loss::{cons_weight, LossConfig};
use crate::width::{check_anchors, CorridorSpace};
use crate::{K_MAX, T_MAX};

/// Rows of a group's buffers: row `3·i + c` holds coordinate c of step i, one f64 per lane.
type Rows<const L: usize> = [[f64; L]; 3 * T_MAX];
/// One point per lane: `[coordinate][lane]`.
type P3<const L: usize> = [[f64; L]; 3];

/// Per-call buffers of one group of `L` samples.
pub(crate) struct Workspace<const L: usize> {
    /// Prediction, then (position space) its cumulative sum.
    p: Rows<L>,
    /// Ground truth, then (position space) its cumulative sum.
    g: Rows<L>,
    /// `C(pred) − C(gt)`, accumulated as `(acc + pred) − gt`.
    d: Rows<L>,
    /// Anchor indices per lane.
    idx: [[u16; K_MAX]; L],
}

impl<const L: usize> Workspace<L> {
    #[inline(always)]
    pub(crate) fn new() -> Self {
        Self { p: [[0.0; L]; 3 * T_MAX], g: [[0.0; L]; 3 * T_MAX], d: [[0.0; L]; 3 * T_MAX], idx: [[0; K_MAX]; L] }
    }
}

/// `[f(0), …, f(L − 1)]` through a plain loop over a zeroed array: the form the vectorizer
/// reliably turns into packed ops (`array::from_fn` goes through `MaybeUninit` and a drop
/// guard, and in the AVX2 build a part of it stayed scalar).
#[inline(always)]
fn each<const L: usize>(f: impl Fn(usize) -> f64) -> [f64; L] {
    let mut r = [0.0; L];
    for (l, x) in r.iter_mut().enumerate() {
        *x = f(l);
    }
    r
}

/// Point `i` of every lane `l` at its own step `at[l]`.
#[inline(always)]
fn gather<const L: usize>(v: &Rows<L>, at: &[usize; L]) -> P3<L> {
    [each(|l| v[3 * at[l]][l]), each(|l| v[3 * at[l] + 1][l]), each(|l| v[3 * at[l] + 2][l])]
}

/// Samples per group: one f64 lane each, a 512-bit vector (two 256-bit ones, four 128-bit ones).
pub(crate) const LANES: usize = 8;
#[cfg(all(feature = "std", target_arch = "x86_64"))]
type Block = [[f64; LANES]; LANES];

/// The instruction set a lane kernel is compiled for, as a value: the only thing that differs
/// between them is the 8 × 8 transpose that turns eight samples into lanes, which the compiler
/// does not vectorize on its own (it made scalar moves or scatters of it: a quarter of the
/// kernel's time).
pub(crate) trait Isa: Copy {
    /// `dst[j][l] = src[l][j]` widened to f64, for j < `dst.len()`. By default element moves.
    #[inline(always)]
    fn transpose<S: Scalar>(self, src: [&[S]; LANES], dst: &mut [[f64; LANES]]) {
        for (l, s) in src.iter().enumerate() {
            for (o, x) in dst.iter_mut().zip(s.iter()) {
                o[l] = x.to_f64();
            }
        }
    }
}

/// Any target: element moves.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Portable;

impl Isa for Portable {}

/// A token type for an instruction set detected at run time: a value exists only on a CPU
/// that has the feature, and its [`Isa::transpose`] uses the feature's 8 × 8 transpose.
macro_rules! isa_token {
    ($name:ident, $feature:tt, $transpose8:ident) => {
        #[doc = concat!("The `", $feature, "` instruction set, detected at run time.")]
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        #[derive(Clone, Copy, Debug)]
        pub(crate) struct $name(());

        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        impl $name {
            pub(crate) fn detect() -> Option<Self> {
                std::is_x86_feature_detected!($feature).then_some(Self(()))
            }
        }

        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        impl Isa for $name {
            #[inline(always)]
            fn transpose<S: Scalar>(self, src: [&[S]; LANES], dst: &mut [[f64; LANES]]) {
                // SAFETY: `self` exists only where the feature was detected (`detect`), the one
                // requirement of calling a function compiled with it.
                blocked_transpose(src, dst, |rows| unsafe { $transpose8(rows) })
            }
        }
    };
}

isa_token!(Avx2, "avx2", transpose8_avx2);
isa_token!(Avx512, "avx512f", transpose8_avx512);

/// Four 4 × 4 transposes of 256-bit rows (unpack within 128-bit halves, then swap halves).
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx2")]
#[inline]
fn transpose8_avx2(rows: Block) -> Block {
    use core::arch::x86_64::{__m256d, _mm256_permute2f128_pd, _mm256_unpackhi_pd, _mm256_unpacklo_pd};
    // SAFETY: [f64; 4] and __m256d have the same size and every bit pattern is valid in both.
    let q: [[__m256d; 2]; LANES] = unsafe { core::mem::transmute(rows) };
    let mut out = [[[0.0f64; 4]; 2]; LANES];
    for (rb, r) in [0usize, 4].into_iter().enumerate() {
        for (cb, c) in [0usize, 4].into_iter().enumerate() {
            let (r0, r1, r2, r3) = (q[r][cb], q[r + 1][cb], q[r + 2][cb], q[r + 3][cb]);
            let (t0, t1) = (_mm256_unpacklo_pd(r0, r1), _mm256_unpackhi_pd(r0, r1));
            let (t2, t3) = (_mm256_unpacklo_pd(r2, r3), _mm256_unpackhi_pd(r2, r3));
            let cols = [
                _mm256_permute2f128_pd::<0x20>(t0, t2),
                _mm256_permute2f128_pd::<0x20>(t1, t3),
                _mm256_permute2f128_pd::<0x31>(t0, t2),
                _mm256_permute2f128_pd::<0x31>(t1, t3),
            ];
            for (j, col) in cols.into_iter().enumerate() {
                // SAFETY: as above.
                out[c + j][rb] = unsafe { core::mem::transmute::<__m256d, [f64; 4]>(col) };
            }
        }
    }
    // SAFETY: [[[f64; 4]; 2]; 8] and [[f64; 8]; 8] are the same 64 f64 in the same order.
    unsafe { core::mem::transmute(out) }
}

/// The 8 × 8 transpose in 512-bit registers: unpack pairs within 128-bit lanes, then two rounds
/// of 128-bit lane shuffles.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f")]
#[inline]
fn transpose8_avx512(rows: Block) -> Block {
    use core::arch::x86_64::{__m512d, _mm512_shuffle_f64x2, _mm512_unpackhi_pd, _mm512_unpacklo_pd};
    // SAFETY: [f64; 8] and __m512d have the same size and every bit pattern is valid in both.
    let r: [__m512d; LANES] = unsafe { core::mem::transmute(rows) };
    let t = [
        _mm512_unpacklo_pd(r[0], r[1]),
        _mm512_unpackhi_pd(r[0], r[1]),
        _mm512_unpacklo_pd(r[2], r[3]),
        _mm512_unpackhi_pd(r[2], r[3]),
        _mm512_unpacklo_pd(r[4], r[5]),
        _mm512_unpackhi_pd(r[4], r[5]),
        _mm512_unpacklo_pd(r[6], r[7]),
        _mm512_unpackhi_pd(r[6], r[7]),
    ];
    // 0x88 takes 128-bit lanes 0, 2 of each source, 0xDD lanes 1, 3.
    let (lo, hi) = (|a, b| _mm512_shuffle_f64x2::<0x88>(a, b), |a, b| _mm512_shuffle_f64x2::<0xDD>(a, b));
    let mut u = t;
    for (j, (x, y)) in [(0, 2), (1, 3), (4, 6), (5, 7)].into_iter().enumerate() {
        (u[2 * j], u[2 * j + 1]) = (lo(t[x], t[y]), hi(t[x], t[y]));
    }
    let mut cols = u;
    for (j, (x, y)) in [(0, 4), (2, 6), (1, 5), (3, 7)].into_iter().enumerate() {
        (cols[j], cols[j + 4]) = (lo(u[x], u[y]), hi(u[x], u[y]));
    }
    // SAFETY: as above.
    unsafe { core::mem::transmute(cols) }
}

/// [`Isa::transpose`] in 8 × 8 blocks, each row loaded along its sample (a contiguous widening
/// load) and transposed in registers.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[inline(always)]
fn blocked_transpose<S: Scalar>(src: [&[S]; LANES], dst: &mut [[f64; LANES]], transpose8: impl Fn(Block) -> Block) {
    let n = dst.len();
    let mut blocks = dst.chunks_exact_mut(LANES);
    for (j, out) in (0..n).step_by(LANES).zip(&mut blocks) {
        let mut rows: Block = [[0.0; LANES]; LANES];
        for (row, s) in rows.iter_mut().zip(&src) {
            if let Some(r) = s[j..].first_chunk::<LANES>() {
                *row = each(|q| r[q].to_f64());
            }
        }
        out.copy_from_slice(&transpose8(rows));
    }
    let done = n - n % LANES;
    for (j, o) in blocks.into_remainder().iter_mut().enumerate() {
        *o = each(|l| src[l][done + j].to_f64());
    }
}

/// `dst` ← `v` repeated (`dst.len()` a multiple of 3), through a 24-element pattern so the
/// copies are vector stores.
#[inline(always)]
fn fill3<S: Copy>(dst: &mut [S], v: [S; 3]) {
    let pat: [S; 24] = core::array::from_fn(|i| v[i % 3]);
    let mut it = dst.chunks_exact_mut(24);
    for c in &mut it {
        c.copy_from_slice(&pat);
    }
    for c in it.into_remainder().chunks_exact_mut(3) {
        c.copy_from_slice(&v);
    }
}

#[inline(always)]
fn store<S: Scalar>(v: V3, w: f64) -> [S; 3] {
    [S::from_f64(v[0] * w), S::from_f64(v[1] * w), S::from_f64(v[2] * w)]
}

/// `a · b` per lane, summed left to right as `geom::dot`.
#[inline(always)]
fn dot<const L: usize>(a: R3<'_, L>, b: R3<'_, L>) -> [f64; L] {
    each(|l| a[0][l] * b[0][l] + a[1][l] * b[1][l] + a[2][l] * b[2][l])
}

#[inline(always)]
fn sub<const L: usize>(a: R3<'_, L>, b: R3<'_, L>) -> P3<L> {
    [each(|l| a[0][l] - b[0][l]), each(|l| a[1][l] - b[1][l]), each(|l| a[2][l] - b[2][l])]
}

/// A lane point by reference to its three coordinate rows (no copy of the rows).
type R3<'a, const L: usize> = [&'a [f64; L]; 3];

#[inline(always)]
fn r3<const L: usize>(p: &P3<L>) -> R3<'_, L> {
    [&p[0], &p[1], &p[2]]
}

/// The lane polylines: segment s of lane l runs from `a[s][·][l]` along `ab[s][·][l]`.
struct Polylines<const L: usize> {
    a: [P3<L>; K_MAX + 1],
    ab: [P3<L>; K_MAX + 1],
    inv: [[f64; L]; K_MAX + 1],
    /// Vertices (≥ 1), the same in every lane.
    n: usize,
}

impl<const L: usize> Polylines<L> {
    /// `Polyline::new` per lane: `ab = v[s+1] − v[s]`, `inv = 1/|ab|²` or 0 for a point.
    #[inline(always)]
    fn new(a: [P3<L>; K_MAX + 1], n: usize) -> Self {
        let n = n.clamp(1, K_MAX + 1);
        let mut ab = [[[0.0; L]; 3]; K_MAX + 1];
        let mut inv = [[0.0; L]; K_MAX + 1];
        for s in 0..n - 1 {
            ab[s] = sub(r3(&a[s + 1]), r3(&a[s]));
            let l2 = dot(r3(&ab[s]), r3(&ab[s]));
            inv[s] = each(|l| if l2[l] > 0.0 { 1.0 / l2[l] } else { 0.0 });
        }
        Self { a, ab, inv, n }
    }

    /// Squared distance from `p` to segment `s` and the closest point (`geom::seg_d2`).
    #[inline(always)]
    fn seg(&self, p: R3<'_, L>, s: usize) -> ([f64; L], P3<L>) {
        let (a, ab, inv) = (&self.a[s], &self.ab[s], &self.inv[s]);
        let ap = sub(p, r3(a));
        let t = dot(r3(&ap), r3(ab));
        let t: [f64; L] = each(|l| (t[l] * inv[l]).clamp(0.0, 1.0));
        let c: P3<L> = [each(|l| a[0][l] + ab[0][l] * t[l]), each(|l| a[1][l] + ab[1][l] * t[l]), each(|l| a[2][l] + ab[2][l] * t[l])];
        let e = sub(p, r3(&c));
        (dot(r3(&e), r3(&e)), c)
    }

    /// Squared distance from `p` to the polyline, the first segment winning ties
    /// (`Polyline::dist2_many_soa`, `Polyline::project`), and the closest point.
    #[inline(always)]
    fn dist2(&self, p: R3<'_, L>) -> ([f64; L], P3<L>) {
        if self.n == 1 {
            let d = sub(p, r3(&self.a[0]));
            return (dot(r3(&d), r3(&d)), self.a[0]);
        }
        let (mut best, mut closest) = ([f64::INFINITY; L], self.a[0]);
        for s in 0..self.n - 1 {
            let (d2, c) = self.seg(p, s);
            for l in 0..L {
                let up = d2[l] < best[l];
                best[l] = if up { d2[l] } else { best[l] };
                for q in 0..3 {
                    closest[q][l] = if up { c[q][l] } else { closest[q][l] };
                }
            }
        }
        (best, closest)
    }
}

/// Running max with the first index winning ties: equal to `width_raw`'s max-then-position
/// (the last strict increase is at the first index holding the final max).
#[inline(always)]
fn arg_max<const L: usize>(m: &mut [f64; L], at: &mut [f64; L], d2: &[f64; L], i: f64) {
    for l in 0..L {
        let up = d2[l] > m[l];
        m[l] = if up { d2[l] } else { m[l] };
        at[l] = if up { i } else { at[l] };
    }
}

/// The width scans of the prediction and of the ground truth against the lane polylines:
/// per lane, the arg-max step of each (`width_raw`).
#[inline(always)]
fn scans<const L: usize>(ws: &Workspace<L>, pl: &Polylines<L>, t: usize) -> ([usize; L], [usize; L]) {
    let (mut mp, mut ap, mut mg, mut ag) = ([-1.0; L], [0.0; L], [-1.0; L], [0.0; L]);
    for (i, (p, g)) in ws.p[..3 * t].chunks_exact(3).zip(ws.g[..3 * t].chunks_exact(3)).enumerate() {
        arg_max(&mut mp, &mut ap, &pl.dist2([&p[0], &p[1], &p[2]]).0, i as f64);
        arg_max(&mut mg, &mut ag, &pl.dist2([&g[0], &g[1], &g[2]]).0, i as f64);
    }
    (core::array::from_fn(|l| ap[l] as usize), core::array::from_fn(|l| ag[l] as usize))
}

/// In-place cumulative sum over the steps, `acc = acc + x` (as `width_raw` / `anchor_polyline`).
#[inline(always)]
fn cumsum<const L: usize>(v: &mut [[f64; L]]) {
    let mut acc = [[0.0; L]; 3];
    for step in v.chunks_exact_mut(3) {
        for (row, acc) in step.iter_mut().zip(&mut acc) {
            for l in 0..L {
                acc[l] += row[l];
            }
            *row = *acc;
        }
    }
}

/// `L_buf` per lane and its gradient row `u` (`σ · ∂δ/∂point` at the arg-max step `am`, zero
/// where `L_buf` is not active), as `corridor_loss` computes them.
#[inline(always)]
fn buffer<const L: usize>(ws: &mut Workspace<L>, cfg: &LossConfig, t: usize, k: usize) -> ([f64; L], P3<L>, [usize; L]) {
    if cfg.space == CorridorSpace::Position {
        cumsum(&mut ws.p[..3 * t]);
        cumsum(&mut ws.g[..3 * t]);
    }
    let (nv, off) = match cfg.space {
        CorridorSpace::Increment => (k, 0),
        CorridorSpace::Position => (k + 1, 1),
    };
    let mut verts = [[[0.0; L]; 3]; K_MAX + 1];
    for j in 0..k {
        verts[j + off] = gather(&ws.g, &core::array::from_fn(|l| ws.idx[l][j] as usize));
    }
    let pl = Polylines::new(verts, nv);
    let (am, ag) = scans(ws, &pl, t);
    let pt = gather(&ws.p, &am);
    let (dp2, closest) = pl.dist2(r3(&pt));
    let (dg2, _) = pl.dist2(r3(&gather(&ws.g, &ag)));
    let sigma = cfg.sigma;
    let mut lb = [0.0; L];
    let mut u = [[0.0; L]; 3];
    for l in 0..L {
        let (dist, dist_g) = (sqrt(dp2[l]), sqrt(dg2[l]));
        let (dp, dg) = (sigma * dist, sigma * dist_g);
        let active = dp > dg;
        lb[l] = if active { dp - dg } else { 0.0 };
        // PolylineProjection::grad, then scaled by σ
        let inv = 1.0 / dist;
        for c in 0..3 {
            let g = if dist > 0.0 { (pt[c][l] - closest[c][l]) * inv } else { 0.0 };
            u[c][l] = if active { g * sigma } else { 0.0 };
        }
    }
    (lb, u, am)
}

/// One group: samples `s0 .. s0 + min(L, b − s0)`; lanes past the batch repeat its last sample
/// and are not written. Returns false, having written nothing, when a sample of the group is
/// invalid (bad anchor index, non-finite input): the caller then runs the scalar path on the
/// group, which reports the error exactly as `corridor_loss` does.
#[inline(always)]
pub(crate) fn group<S: Scalar, I: AnchorIndex, X: Isa>(isa: X, args: &LossBatch<'_, S, I>, s0: usize, out: &mut Out<'_, S>, ws: &mut Workspace<LANES>) -> bool {
    const L: usize = LANES;
    let LossBatch { pred, gt, anchors, weights, b, t, k, cfg } = *args;
    let n = (b - s0).min(L);
    let (t, k) = (t.min(T_MAX), k.min(K_MAX));
    let lane = |l: usize| s0 + l.min(n - 1);

    let one = t * 3;
    if !(S::all_finite(&pred[s0 * one..(s0 + n) * one]) && S::all_finite(&gt[s0 * one..(s0 + n) * one])) {
        return false;
    }
    for l in 0..L {
        let s = lane(l);
        for (d, a) in ws.idx[l][..k].iter_mut().zip(&anchors[s * k..(s + 1) * k]) {
            match a.to_u16() {
                Some(v) => *d = v,
                None => return false,
            }
        }
        if check_anchors(t, &ws.idx[l][..k]).is_err() {
            return false;
        }
    }
    isa.transpose(core::array::from_fn(|l| &pred[lane(l) * one..(lane(l) + 1) * one]), &mut ws.p[..one]);
    isa.transpose(core::array::from_fn(|l| &gt[lane(l) * one..(lane(l) + 1) * one]), &mut ws.g[..one]);

    if cfg.consistency {
        let mut acc = [[0.0; L]; 3];
        for ((p, g), d) in ws.p[..one].chunks_exact(3).zip(ws.g[..one].chunks_exact(3)).zip(ws.d[..one].chunks_exact_mut(3)) {
            for c in 0..3 {
                for l in 0..L {
                    acc[c][l] = acc[c][l] + p[c][l] - g[c][l];
                }
                d[c] = acc[c];
            }
        }
    }
    let (lb, u, am) = if cfg.buffer { buffer(ws, cfg, t, k) } else { ([0.0; L], [[0.0; L]; 3], [0; L]) };

    for l in 0..n {
        let s = s0 + l;
        let w = weights.map_or(1.0, |w| w[s].to_f64());
        let zero = S::from_f64(0.0 * w);
        out.l_buf[s] = S::from_f64(lb[l]);

        // ∂L_cons/∂pred_m = Σ_{j: τ_j ≥ m} diffs_j: constant on the pieces between anchors,
        // summed from the last anchor down. Piece j covers steps pieces[j].0 .. pieces[j + 1].0.
        let mut lc = 0.0;
        let mut pieces = [(0usize, [zero; 3]); K_MAX + 2];
        let mut np = 1;
        pieces[0] = (0, [zero; 3]);
        if cfg.consistency {
            let mut diffs = [[0.0; 3]; K_MAX];
            for (df, &a) in diffs.iter_mut().zip(&ws.idx[l][..k]) {
                let a = a as usize;
                let acc = [ws.d[3 * a][l], ws.d[3 * a + 1][l], ws.d[3 * a + 2][l]];
                let wj = cons_weight(a, t);
                lc += wj * (acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]);
                *df = scale(acc, 2.0 * wj);
            }
            let mut run = [0.0; 3];
            let mut rev = [(0usize, [zero; 3]); K_MAX + 1];
            for j in (0..k).rev() {
                rev[k - 1 - j] = (ws.idx[l][j] as usize + 1, store::<S>(run, w));
                run = [run[0] + diffs[j][0], run[1] + diffs[j][1], run[2] + diffs[j][2]];
            }
            pieces[0] = (0, store::<S>(run, w));
            for (p, r) in pieces[1..=k].iter_mut().zip(rev[..k].iter().rev()) {
                *p = *r;
            }
            np = k + 1;
        }
        pieces[np] = (t, [zero; 3]);
        out.l_cons[s] = S::from_f64(lc);

        // ∂L_buf/∂pred: `row` on steps bl..bh, zero elsewhere (an inactive lane has u = 0, whose
        // row is `zero` too). P̃_m = Σ_{j≤m} Δp̃_j, so in position space every step up to the
        // arg-max moves it.
        let row = store::<S>([u[0][l], u[1][l], u[2][l]], w);
        let (bl, bh) = match cfg.space {
            CorridorSpace::Increment => (am[l], am[l] + 1),
            CorridorSpace::Position => (0, am[l] + 1),
        };
        let r = s * one..(s + 1) * one;
        match &mut out.grads {
            Grads::Separate { buf, cons } => {
                if let Some(o) = buf.as_deref_mut() {
                    let o = &mut o[r.clone()];
                    o[..bl * 3].fill(zero);
                    fill3(&mut o[bl * 3..bh * 3], row);
                    o[bh * 3..].fill(zero);
                }
                if let Some(o) = cons.as_deref_mut() {
                    let o = &mut o[r];
                    for j in 0..np {
                        fill3(&mut o[pieces[j].0 * 3..pieces[j + 1].0 * 3], pieces[j].1);
                    }
                }
            }
            Grads::Sum(o) => {
                let o = &mut o[r];
                for j in 0..np {
                    let ((lo, c), hi) = (pieces[j], pieces[j + 1].0);
                    let (m0, m1) = (lo.max(bl).min(hi), hi.min(bh).max(lo));
                    let plain = [add_s(zero, c[0]), add_s(zero, c[1]), add_s(zero, c[2])];
                    fill3(&mut o[lo * 3..m0 * 3], plain);
                    fill3(&mut o[m0 * 3..m1 * 3], [add_s(row[0], c[0]), add_s(row[1], c[1]), add_s(row[2], c[2])]);
                    fill3(&mut o[m1 * 3..hi * 3], plain);
                }
            }
        }
    }
    true
}
