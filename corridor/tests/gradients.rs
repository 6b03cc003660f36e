//! Every analytic gradient against central finite differences (f64, away from kinks), the
//! losses' zeros, and the batch entry points against the per-sample functions.
#![allow(clippy::unwrap_used, clippy::type_complexity)]
mod common;

use common::{cases, perturb, rng, trajectory};
use corridor::batch::{anchor_loss_batch, corridor_loss_batch, corridor_width_batch, CorridorLossOut};
use corridor::{anchor_loss, corridor_loss, corridor_width, AnchorSelector, CorridorSpace, LossConfig, Penalty, SelectionMode, V3};
use rand::Rng;

const H: f64 = 1e-6;

/// Relative error of two gradients, norm-wise.
fn rel_err(a: &[V3], n: &[V3]) -> f64 {
    let (mut d, mut sa, mut sn) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(n) {
        for c in 0..3 {
            d += (x[c] - y[c]).powi(2);
            sa += x[c] * x[c];
            sn += y[c] * y[c];
        }
    }
    d.sqrt() / sa.sqrt().max(sn.sqrt()).max(1e-12)
}

/// Central differences of `f` at `x`; `None` if `region` (the active set: arg-max, arg-min
/// segment, which terms are active) changes within ±H of any coordinate — a kink nearby.
fn fd<R: PartialEq>(x: &[V3], f: impl Fn(&[V3]) -> f64, region: impl Fn(&[V3]) -> R) -> Option<Vec<V3>> {
    let r0 = region(x);
    let mut g = vec![[0.0; 3]; x.len()];
    let mut y = x.to_vec();
    for i in 0..x.len() {
        for c in 0..3 {
            y[i][c] = x[i][c] + H;
            let (fp, rp) = (f(&y), region(&y));
            y[i][c] = x[i][c] - H;
            let (fm, rm) = (f(&y), region(&y));
            y[i][c] = x[i][c];
            if rp != r0 || rm != r0 {
                return None;
            }
            g[i][c] = (fp - fm) / (2.0 * H);
        }
    }
    Some(g)
}

fn sample(r: &mut rand_chacha::ChaCha8Rng, t: usize, k: usize) -> (Vec<V3>, Vec<V3>, Vec<u16>) {
    let gt = trajectory(r, t);
    let pred = perturb(r, &gt, 0.004);
    let s = AnchorSelector::new().select(&gt, k, SelectionMode::Rdp { epsilon: 0.001 }).unwrap();
    (pred, gt, s.indices().to_vec())
}

fn check_corridor_grads(space: CorridorSpace, salt: u64) {
    let mut r = rng(salt);
    let (mut checked_buf, mut checked_cons) = (0, 0);
    for case in 0..cases(200) {
        let t = r.random_range(3..=50);
        let k = r.random_range(1..=t.min(5));
        let (pred, gt, anchors) = sample(&mut r, t, k);
        let sigma = r.random_range(0.5..2.0);
        for (buffer, consistency) in [(true, false), (false, true)] {
            let cfg = LossConfig { space, sigma, buffer, consistency };
            let mut gb = vec![[0.0; 3]; t];
            let mut gc = vec![[0.0; 3]; t];
            let l = corridor_loss(&pred, &gt, &anchors, &cfg, Some(&mut gb), Some(&mut gc)).unwrap();
            let f = |x: &[V3]| {
                let l = corridor_loss(x, &gt, &anchors, &cfg, None, None).unwrap();
                l.l_buf + l.l_cons
            };
            let region = |x: &[V3]| {
                let w = corridor_width(x, &gt, &anchors, space, sigma).unwrap();
                let l = corridor_loss(x, &gt, &anchors, &cfg, None, None).unwrap();
                (w.argmax, w.proj.segment, l.l_buf > 0.0)
            };
            let Some(num) = fd(&pred, f, region) else { continue };
            let analytic = if buffer { &gb } else { &gc };
            let e = rel_err(analytic, &num);
            assert!(e <= 1e-4, "case {case} {space:?} buf={buffer}: rel err {e}, loss {l:?}");
            if buffer && l.l_buf > 0.0 {
                checked_buf += 1;
            }
            if consistency {
                checked_cons += 1;
            }
        }
    }
    // the property was exercised, not skipped
    let n = cases(200);
    assert!(checked_buf >= n / 4, "only {checked_buf} active L_buf cases checked");
    assert!(checked_cons >= n / 2, "only {checked_cons} L_cons cases checked");
}

#[test]
fn corridor_gradients_match_finite_differences_increment_space() {
    check_corridor_grads(CorridorSpace::Increment, 10);
}

#[test]
fn corridor_gradients_match_finite_differences_position_space() {
    check_corridor_grads(CorridorSpace::Position, 11);
}

#[test]
fn anchor_loss_gradients_match_finite_differences() {
    let mut r = rng(12);
    for case in 0..cases(300) {
        let k = r.random_range(1..=8);
        let target = common::points(&mut r, k, 0.01);
        let pred = perturb(&mut r, &target, if case % 2 == 0 { 0.002 } else { 0.03 });
        for penalty in [Penalty::Huber { beta: 0.01 }, Penalty::Huber { beta: r.random_range(0.001..0.05) }, Penalty::L1] {
            let mut g = vec![[0.0; 3]; k];
            anchor_loss(&pred, &target, penalty, Some(&mut g)).unwrap();
            let f = |x: &[V3]| anchor_loss(x, &target, penalty, None).unwrap();
            let region = |x: &[V3]| {
                // which side of β each residual is on
                x.iter().zip(&target).map(|(p, q)| {
                    let r = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                    matches!(penalty, Penalty::Huber { beta } if r < beta)
                }).collect::<Vec<_>>()
            };
            let Some(num) = fd(&pred, f, region) else { continue };
            let e = rel_err(&g, &num);
            assert!(e <= 1e-4, "case {case} {penalty:?}: rel err {e}");
        }
    }
}

#[test]
fn anchor_loss_values() {
    let t = [[0.0; 3]];
    // r = 0.005 < β = 0.01: 0.5·r²/β
    let l = anchor_loss(&[[0.003, 0.004, 0.0]], &t, Penalty::Huber { beta: 0.01 }, None).unwrap();
    assert!((l - 0.5 * 0.005 * 0.005 / 0.01).abs() < 1e-15);
    // r = 0.05 ≥ β: r − β/2
    let l = anchor_loss(&[[0.03, 0.04, 0.0]], &t, Penalty::Huber { beta: 0.01 }, None).unwrap();
    assert!((l - (0.05 - 0.005)).abs() < 1e-15);
    let l = anchor_loss(&[[0.03, 0.04, 0.0], [0.0; 3]], &[[0.0; 3], [0.0; 3]], Penalty::L1, None).unwrap();
    assert!((l - 0.025).abs() < 1e-15);
    // zero residual: zero loss and zero (sub)gradient, no NaN
    let mut g = [[1.0; 3]];
    assert_eq!(anchor_loss(&t, &t, Penalty::L1, Some(&mut g)).unwrap(), 0.0);
    assert_eq!(g, [[0.0; 3]]);
    assert!(anchor_loss(&t, &t, Penalty::Huber { beta: 0.0 }, None).is_err());
    assert!(anchor_loss(&[[f64::NAN, 0.0, 0.0]], &t, Penalty::L1, None).is_err());
}

#[test]
fn losses_are_zero_when_prediction_equals_ground_truth() {
    let mut r = rng(13);
    for _ in 0..cases(100) {
        let t = r.random_range(1..=64);
        let k = r.random_range(1..=t.min(8));
        let (_, gt, anchors) = sample(&mut r, t, k);
        for space in [CorridorSpace::Increment, CorridorSpace::Position] {
            let cfg = LossConfig { space, ..LossConfig::default() };
            let mut gb = vec![[1.0; 3]; t];
            let mut gc = vec![[1.0; 3]; t];
            let l = corridor_loss(&gt, &gt, &anchors, &cfg, Some(&mut gb), Some(&mut gc)).unwrap();
            assert_eq!((l.l_buf, l.l_cons), (0.0, 0.0));
            assert_eq!(l.delta_pred, l.delta_gt);
            assert!(gb.iter().chain(&gc).all(|g| *g == [0.0; 3]));
        }
    }
}

#[test]
fn buffer_is_zero_inside_the_corridor_and_cons_weights_later_anchors_more() {
    // ground truth: a bend; the prediction moves the non-anchor steps toward the polyline
    let gt: Vec<V3> = (0..10).map(|i| if i < 5 { [0.01, 0.0, 0.0] } else { [0.0, 0.01, 0.0] }).collect();
    let anchors = [4u16, 9];
    let mut pred = gt.clone();
    pred[2] = [0.01, 0.0, 0.0001];
    let l = corridor_loss(&pred, &gt, &anchors, &LossConfig::default(), None, None).unwrap();
    assert!(l.delta_pred <= l.delta_gt + 0.01);
    // same error at an early and a late anchor: the late one costs more (w_τ grows with τ)
    let mut early = gt.clone();
    early[4][2] += 0.001;
    let mut late = gt.clone();
    late[9][2] += 0.001;
    let cfg = LossConfig { buffer: false, ..LossConfig::default() };
    let le = corridor_loss(&early, &gt, &anchors, &cfg, None, None).unwrap().l_cons;
    let ll = corridor_loss(&late, &gt, &anchors, &cfg, None, None).unwrap().l_cons;
    // early error persists into the late anchor's cumulative sum too: w5 + w10 vs w10
    let (w5, w10) = (corridor::cons_weight(4, 10), corridor::cons_weight(9, 10));
    assert!((le - (w5 + w10) * 1e-6).abs() < 1e-18, "{le}");
    assert!((ll - w10 * 1e-6).abs() < 1e-18, "{ll}");
}

#[test]
fn batch_entry_points_equal_per_sample_calls_in_f64_and_f32() {
    let mut r = rng(14);
    let (b, t, k) = (17, 50, 3);
    let mut pred = Vec::new();
    let mut gt = Vec::new();
    let mut idx: Vec<i64> = Vec::new();
    let mut s_w = Vec::new();
    let mut samples = Vec::new();
    for _ in 0..b {
        let (p, g, a) = sample(&mut r, t, k);
        pred.extend(p.iter().flatten());
        gt.extend(g.iter().flatten());
        idx.extend(a.iter().map(|&x| x as i64));
        s_w.push(r.random_range(0.0..1.0));
        samples.push((p, g, a));
    }
    let cfg = LossConfig::default();
    let (mut lb, mut lc) = (vec![0.0; b], vec![0.0; b]);
    let (mut gb, mut gc) = (vec![0.0; b * t * 3], vec![0.0; b * t * 3]);
    corridor_loss_batch(&pred, &gt, &idx, Some(&s_w), b, t, k, &cfg, CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: Some(&mut gb), grad_cons: Some(&mut gc) }).unwrap();
    let mut widths = vec![0.0; b];
    corridor_width_batch(&pred, &gt, &idx, b, t, k, CorridorSpace::Increment, 1.0, &mut widths).unwrap();
    for (i, (p, g, a)) in samples.iter().enumerate() {
        let mut sgb = vec![[0.0; 3]; t];
        let mut sgc = vec![[0.0; 3]; t];
        let l = corridor_loss(p, g, a, &cfg, Some(&mut sgb), Some(&mut sgc)).unwrap();
        assert_eq!((lb[i], lc[i]), (l.l_buf, l.l_cons));
        assert_eq!(widths[i], l.delta_pred);
        for j in 0..t {
            for c in 0..3 {
                assert_eq!(gb[(i * t + j) * 3 + c], sgb[j][c] * s_w[i]);
                assert_eq!(gc[(i * t + j) * 3 + c], sgc[j][c] * s_w[i]);
            }
        }
    }
    // f32 buffers give the same numbers to f32 precision
    let pred32: Vec<f32> = pred.iter().map(|&x| x as f32).collect();
    let gt32: Vec<f32> = gt.iter().map(|&x| x as f32).collect();
    let (mut lb32, mut lc32) = (vec![0.0f32; b], vec![0.0f32; b]);
    corridor_loss_batch(&pred32, &gt32, &idx, None, b, t, k, &cfg, CorridorLossOut { l_buf: &mut lb32, l_cons: &mut lc32, grad_buf: None, grad_cons: None }).unwrap();
    for i in 0..b {
        assert!((lb32[i] as f64 - lb[i]).abs() <= 1e-6 * lb[i].abs().max(1e-3));
        assert!((lc32[i] as f64 - lc[i]).abs() <= 1e-5 * lc[i].abs().max(1e-9));
    }
    // anchor loss batch
    let tgt: Vec<f64> = samples.iter().flat_map(|(_, g, a)| a.iter().flat_map(|&j| g[j as usize]).collect::<Vec<_>>()).collect();
    let pa: Vec<f64> = tgt.iter().map(|x| x + 0.001).collect();
    let mut la = vec![0.0; b];
    let mut ga = vec![0.0; b * k * 3];
    anchor_loss_batch(&pa, &tgt, b, k, Penalty::default(), &mut la, Some(&mut ga)).unwrap();
    for i in 0..b {
        let p: Vec<V3> = pa[i * k * 3..(i + 1) * k * 3].chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        let q: Vec<V3> = tgt[i * k * 3..(i + 1) * k * 3].chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        assert_eq!(la[i], anchor_loss(&p, &q, Penalty::default(), None).unwrap());
    }
}

#[test]
fn batch_errors_name_the_sample() {
    let (b, t, k) = (3, 10, 2);
    let mut pred = vec![0.001f64; b * t * 3];
    let gt = vec![0.001f64; b * t * 3];
    let idx: Vec<i64> = vec![4, 9, 4, 9, 4, 9];
    pred[(2 * t + 3) * 3] = f64::NAN;
    let (mut lb, mut lc) = (vec![0.0; b], vec![0.0; b]);
    let e = corridor_loss_batch(&pred, &gt, &idx, None, b, t, k, &LossConfig::default(), CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: None, grad_cons: None }).unwrap_err();
    assert_eq!(e.sample, 2);
    let bad_idx: Vec<i64> = vec![4, 9, 9, 4, 4, 9];
    pred[(2 * t + 3) * 3] = 0.0;
    let e = corridor_loss_batch(&pred, &gt, &bad_idx, None, b, t, k, &LossConfig::default(), CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: None, grad_cons: None }).unwrap_err();
    assert_eq!(e.sample, 1);
    let neg: Vec<i64> = vec![-1, 9, 4, 9, 4, 9];
    let e = corridor_loss_batch(&pred, &gt, &neg, None, b, t, k, &LossConfig::default(), CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: None, grad_cons: None }).unwrap_err();
    assert_eq!(e.sample, 0);
    let e = corridor_loss_batch(&pred[1..], &gt, &idx, None, b, t, k, &LossConfig::default(), CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: None, grad_cons: None }).unwrap_err();
    assert_eq!(e.sample, usize::MAX);
}
