//! Every implementation of `corridor_loss_batch` (the scalar reference, the lane kernel for the
//! baseline instruction set and, where the CPU has them, for AVX2 and AVX-512) against the
//! scalar reference, bit for bit: losses, both gradients, and on invalid input the error and
//! what was written before it. Random shapes, spaces, σ, terms, weights, dtypes and anchor
//! index types, with degenerate geometry mixed in (zero-length segments, a prediction equal to
//! the ground truth, ties). `CORRIDOR_TEST_CASES` sets the case count, `CORRIDOR_TEST_SEED` the
//! seed.
#![allow(clippy::unwrap_used, clippy::type_complexity)]
mod common;

use common::{cases, rng};
use corridor::batch::{corridor_loss_batch, corridor_loss_batch_with, AnchorIndex, BatchError, CorridorLossOut, CorridorLossSumOut, Kernel, LossBatch, Scalar};
use corridor::{CorridorError, CorridorSpace, LossConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// One batch: pred, gt (B×T×3, f64), anchors (B×K), weights (B).
struct Case {
    b: usize,
    t: usize,
    k: usize,
    pred: Vec<f64>,
    gt: Vec<f64>,
    anchors: Vec<i64>,
    weights: Vec<f64>,
}

fn case(r: &mut ChaCha8Rng) -> Case {
    let b = if r.random_bool(0.3) { r.random_range(0..=3) } else { r.random_range(4..=40) };
    let t = r.random_range(1..=64);
    let k = r.random_range(1..=t.min(8));
    let (mut pred, mut gt, mut anchors) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..b {
        let scale = [1e-3, 1e-2, 1.0, 1e3][r.random_range(0..4)];
        let kind = r.random_range(0..6);
        let mut v = [0.0; 3];
        let mut g = Vec::with_capacity(t * 3);
        for i in 0..t {
            if i % 9 == 0 {
                v = [r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)];
            }
            for &vc in &v {
                g.push(match kind {
                    0 => 0.0,                                            // all zero: every segment a point
                    1 => vc * scale,                                     // piecewise constant: repeated vertices
                    2 => (r.random_range(-4..=4) as f64) * 0.25 * scale, // coarse grid: ties
                    _ => (vc + r.random_range(-0.3..0.3)) * scale,
                });
            }
        }
        let p: Vec<f64> = match r.random_range(0..4) {
            0 => g.clone(), // prediction = ground truth
            1 => g.iter().map(|x| x + (r.random_range(-2..=2) as f64) * 0.125 * scale).collect(),
            _ => g.iter().map(|x| x + r.random_range(-0.5..0.5) * scale).collect(),
        };
        let mut idx: Vec<i64> = (0..t as i64).collect();
        while idx.len() > k {
            idx.remove(r.random_range(0..idx.len()));
        }
        pred.extend(p);
        gt.extend(g);
        anchors.extend(idx);
    }
    let weights = (0..b).map(|_| [1.0, 0.0, -0.5, r.random_range(0.0..1.0)][r.random_range(0..4)]).collect();
    Case { b, t, k, pred, gt, anchors, weights }
}

/// Outputs of one run, as bits; the buffers start filled with a sentinel, so what an error
/// leaves unwritten is compared too.
type Run = (Result<(), BatchError<CorridorError>>, Vec<u64>);

#[allow(clippy::too_many_arguments)]
fn run<S: Scalar + Copy + Into<f64>, I: AnchorIndex>(kernel: Kernel, c: &Case, pred: &[S], gt: &[S], anchors: &[I], weights: Option<&[S]>, cfg: &LossConfig, grads: (bool, bool)) -> Run {
    let sentinel = S::from_f64(-7.25);
    let n3 = c.b * c.t * 3;
    let (mut lb, mut lc) = (vec![sentinel; c.b], vec![sentinel; c.b]);
    let (mut gb, mut gc) = (vec![sentinel; n3], vec![sentinel; n3]);
    let out = CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: grads.0.then_some(&mut gb[..]), grad_cons: grads.1.then_some(&mut gc[..]) };
    let res = corridor_loss_batch_with(kernel, &LossBatch { pred, gt, anchors, weights, b: c.b, t: c.t, k: c.k, cfg }, out);
    let bits = lb.iter().chain(&lc).chain(&gb).chain(&gc).map(|&x| Into::<f64>::into(x).to_bits()).collect();
    (res, bits)
}

/// The same into a `CorridorLossSumOut`: losses and the one summed gradient.
#[allow(clippy::too_many_arguments)]
fn run_sum<S: Scalar + Copy + Into<f64>, I: AnchorIndex>(kernel: Kernel, c: &Case, pred: &[S], gt: &[S], anchors: &[I], weights: Option<&[S]>, cfg: &LossConfig) -> Run {
    let sentinel = S::from_f64(-7.25);
    let (mut lb, mut lc, mut g) = (vec![sentinel; c.b], vec![sentinel; c.b], vec![sentinel; c.b * c.t * 3]);
    let res = corridor_loss_batch_with(kernel, &LossBatch { pred, gt, anchors, weights, b: c.b, t: c.t, k: c.k, cfg }, CorridorLossSumOut { l_buf: &mut lb, l_cons: &mut lc, grad: &mut g });
    (res, lb.iter().chain(&lc).chain(&g).map(|&x| Into::<f64>::into(x).to_bits()).collect())
}

fn kernels() -> Vec<Kernel> {
    let k: Vec<Kernel> = Kernel::ALL.into_iter().filter(|k| *k != Kernel::Scalar && k.available()).collect();
    eprintln!("kernels checked against Kernel::Scalar: {k:?}");
    k
}

/// Every available kernel gives the reference's bits, for one case in one dtype / index type.
fn check<S: Scalar + Copy + Into<f64>, I: AnchorIndex + Copy>(c: &Case, to_s: impl Fn(f64) -> S, to_i: impl Fn(i64) -> I, cfg: &LossConfig, weighted: bool, grads: (bool, bool), what: &str) -> Result<(), BatchError<CorridorError>> {
    let pred: Vec<S> = c.pred.iter().map(|&x| to_s(x)).collect();
    let gt: Vec<S> = c.gt.iter().map(|&x| to_s(x)).collect();
    let anchors: Vec<I> = c.anchors.iter().map(|&x| to_i(x)).collect();
    let w: Vec<S> = c.weights.iter().map(|&x| to_s(x)).collect();
    let w = weighted.then_some(&w[..]);
    let want = run(Kernel::Scalar, c, &pred, &gt, &anchors, w, cfg, grads);
    for k in kernels() {
        let got = run(k, c, &pred, &gt, &anchors, w, cfg, grads);
        assert_eq!(got.0, want.0, "{k:?} {what}: result");
        if let Some(i) = got.1.iter().zip(&want.1).position(|(a, b)| a != b) {
            panic!("{k:?} {what}: output word {i} differs: {:e} vs {:e} (b={}, t={}, k={}, {cfg:?})", f64::from_bits(got.1[i]), f64::from_bits(want.1[i]), c.b, c.t, c.k);
        }
    }
    // The summed gradient: every kernel the reference's bits, and on success those of adding
    // the two separate gradient buffers in S.
    let want_sum = run_sum(Kernel::Scalar, c, &pred, &gt, &anchors, w, cfg);
    assert_eq!(want_sum.0, want.0, "{what}: sum result");
    for k in kernels() {
        let got = run_sum(k, c, &pred, &gt, &anchors, w, cfg);
        assert_eq!(got.0, want_sum.0, "{k:?} {what}: sum result");
        if let Some(i) = got.1.iter().zip(&want_sum.1).position(|(a, b)| a != b) {
            panic!("{k:?} {what}: summed output word {i} differs: {:e} vs {:e}", f64::from_bits(got.1[i]), f64::from_bits(want_sum.1[i]));
        }
    }
    if want.0.is_ok() {
        let both = run(Kernel::Scalar, c, &pred, &gt, &anchors, w, cfg, (true, true));
        let n3 = c.b * c.t * 3;
        let (gb, gc) = both.1[2 * c.b..].split_at(n3);
        for (i, ((x, y), z)) in gb.iter().zip(gc).zip(&want_sum.1[2 * c.b..]).enumerate() {
            let sum = Into::<f64>::into(S::from_f64(f64::from_bits(*x) + f64::from_bits(*y)));
            assert_eq!(sum.to_bits(), *z, "{what}: summed gradient {i} is not g_buf + g_cons");
        }
    }
    // The default entry point runs the best kernel: the same bits again.
    let mut out = (vec![S::from_f64(0.0); c.b], vec![S::from_f64(0.0); c.b]);
    let res = corridor_loss_batch(&pred, &gt, &anchors, w, c.b, c.t, c.k, cfg, CorridorLossOut { l_buf: &mut out.0, l_cons: &mut out.1, grad_buf: None, grad_cons: None });
    assert_eq!(res, want.0, "default {what}");
    want.0
}

fn random_cfg(r: &mut ChaCha8Rng) -> LossConfig {
    let (buffer, consistency) = [(true, true), (true, false), (false, true), (false, false)][r.random_range(0..4)];
    LossConfig {
        space: if r.random_bool(0.5) { CorridorSpace::Increment } else { CorridorSpace::Position },
        sigma: [1.0, 0.0, 0.5, r.random_range(0.1..3.0)][r.random_range(0..4)],
        buffer,
        consistency,
    }
}

#[test]
fn lane_kernels_give_the_scalar_reference_bits() {
    let mut r = rng(40);
    let mut active = 0;
    for n in 0..cases(300) {
        let c = case(&mut r);
        let cfg = random_cfg(&mut r);
        let weighted = r.random_bool(0.7);
        let grads = [(true, true), (true, false), (false, true), (false, false)][r.random_range(0..4)];
        check::<f64, i64>(&c, |x| x, |x| x, &cfg, weighted, grads, &format!("case {n} f64/i64")).unwrap();
        check::<f32, u16>(&c, |x| x as f32, |x| x as u16, &cfg, weighted, grads, &format!("case {n} f32/u16")).unwrap();
        check::<f32, i32>(&c, |x| x as f32, |x| x as i32, &cfg, weighted, grads, &format!("case {n} f32/i32")).unwrap();
        active += usize::from(cfg.buffer && c.b > 0);
    }
    assert!(active >= cases(300) / 4, "only {active} cases exercised L_buf");
}

#[test]
fn lane_kernels_report_errors_as_the_scalar_reference() {
    let mut r = rng(41);
    let mut seen = [0usize; 3];
    for n in 0..cases(200) {
        let mut c = case(&mut r);
        if c.b == 0 {
            continue;
        }
        let cfg = random_cfg(&mut r);
        let bad = r.random_range(0..c.b);
        let kind = r.random_range(0..3);
        match kind {
            // a non-finite value, in pred or gt
            0 => {
                let v = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][r.random_range(0..3)];
                let i = bad * c.t * 3 + r.random_range(0..c.t * 3);
                if r.random_bool(0.5) { c.pred[i] = v } else { c.gt[i] = v }
            }
            // an index out of range, or negative
            1 => c.anchors[bad * c.k + r.random_range(0..c.k)] = if r.random_bool(0.5) { c.t as i64 } else { -1 },
            // not strictly increasing (needs K ≥ 2)
            _ if c.k >= 2 => {
                let j = r.random_range(1..c.k);
                c.anchors[bad * c.k + j] = c.anchors[bad * c.k + j - 1];
            }
            _ => c.anchors[bad * c.k] = c.t as i64 + 3,
        }
        let want = check::<f64, i64>(&c, |x| x, |x| x, &cfg, true, (true, true), &format!("error case {n}"));
        let e = want.expect_err("an invalid sample must fail");
        assert_eq!(e.sample, bad, "case {n}");
        seen[kind] += 1;
    }
    // a bad σ fails at the first sample, in every kernel
    let c = case(&mut r);
    for sigma in [f64::NAN, -1.0] {
        let cfg = LossConfig { sigma, ..LossConfig::default() };
        check::<f64, i64>(&c, |x| x, |x| x, &cfg, false, (true, true), "bad sigma").unwrap_or_else(|e| assert_eq!(e.sample, 0));
    }
    assert!(seen.iter().all(|&s| s > 0), "{seen:?}");
}
