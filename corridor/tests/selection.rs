//! Anchor selection: the DP is the exact minimax optimum (brute force), RDP keeps every point
//! within ε, degenerate inputs give defined results.
#![allow(clippy::unwrap_used, clippy::type_complexity)]
mod common;

use common::{cases, points, rng, trajectory};
use corridor::anchors::{rdp_keep, TIE_RTOL};
use corridor::{point_segment, polyline_error, AnchorError, AnchorSelector, SelectionMode, V3};
use rand::Rng;

/// All (k−1)-subsets of `pool` (sorted), each completed with `last`, as strictly increasing
/// index lists; returns the optimum and the selection the documented tie rule picks: among the
/// selections within `TIE_RTOL · (opt + extent)` of the optimum, the smallest τ_{K−1}, then
/// τ_{K−2}, ….
fn brute_force(dp: &[V3], pool: &[u16], k: usize) -> (f64, Vec<u16>) {
    let last = (dp.len() - 1) as u16;
    let pool: Vec<u16> = pool.iter().copied().filter(|&i| i != last).collect();
    let mut all: Vec<(f64, Vec<u16>)> = Vec::new();
    let mut best: Option<(f64, Vec<u16>)> = None;
    let mut idx: Vec<usize> = (0..k - 1).collect();
    loop {
        if k - 1 <= pool.len() {
            let mut sel: Vec<u16> = idx.iter().map(|&i| pool[i]).collect();
            sel.push(last);
            let e = polyline_error(dp, &sel).unwrap();
            all.push((e, sel.clone()));
            let better = match &best {
                None => true,
                Some((be, bs)) => e < *be || (e == *be && sel.iter().rev().lt(bs.iter().rev())),
            };
            if better {
                best = Some((e, sel));
            }
        }
        // next combination
        let n = pool.len();
        let mut i = k - 1;
        loop {
            if i == 0 {
                return tie_rule(dp, best.unwrap().0, &all);
            }
            i -= 1;
            if idx[i] < n - (k - 1 - i) {
                idx[i] += 1;
                for j in i + 1..k - 1 {
                    idx[j] = idx[j - 1] + 1;
                }
                break;
            }
        }
        if k == 1 {
            return tie_rule(dp, best.unwrap().0, &all);
        }
    }
}

fn tie_rule(dp: &[V3], opt: f64, all: &[(f64, Vec<u16>)]) -> (f64, Vec<u16>) {
    let mut p = [0.0f64; 3];
    let mut extent = 0.0f64;
    for d in dp {
        p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
        extent = extent.max((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt());
    }
    let bound = opt + TIE_RTOL * (opt + extent);
    let pick = all.iter().filter(|(e, _)| *e <= bound).min_by(|a, b| a.1.iter().rev().cmp(b.1.iter().rev())).unwrap();
    (opt, pick.1.clone())
}

#[test]
fn dp_with_zero_epsilon_equals_brute_force_over_all_subsets() {
    let mut r = rng(1);
    let mut sel = AnchorSelector::new();
    for case in 0..cases(300) {
        let t = r.random_range(1..=14);
        let k = r.random_range(1..=t.min(6));
        let dp = if case % 3 == 0 { points(&mut r, t, 0.01) } else { trajectory(&mut r, t) };
        let s = sel.select(&dp, k, SelectionMode::Rdp { epsilon: 0.0 }).unwrap();
        let all: Vec<u16> = (0..t as u16).collect();
        let (opt, pick) = brute_force(&dp, &all, k);
        assert!((s.max_error - opt).abs() <= 1e-12 * (1.0 + opt), "case {case}: t={t} k={k}: {} vs {opt}", s.max_error);
        assert_eq!(s.indices(), &pick[..], "case {case}: tie rule");
        assert_eq!(polyline_error(&dp, s.indices()).unwrap(), s.max_error);
        assert_eq!(*s.indices().last().unwrap() as usize, t - 1);
    }
}

/// ε = 0 is the global optimum also when points lie exactly on a chord (piecewise-constant
/// velocity: straight runs), which a strict `distance > ε` test in RDP would drop as candidates.
#[test]
fn zero_epsilon_is_the_global_optimum_on_piecewise_constant_velocity_chunks() {
    let mut sel = AnchorSelector::new();
    // With those points dropped, K = 2 would give [3, 4] (1-based) with error 1.491; the optimum
    // is [2, 4] with 0.943.
    let dp: Vec<V3> = vec![[0.0, 2.0, -1.0], [-1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 2.0, -2.0]];
    let s = sel.select(&dp, 2, SelectionMode::Rdp { epsilon: 0.0 }).unwrap();
    let (opt, _) = brute_force(&dp, &[0, 1, 2, 3], 2);
    assert_eq!(s.indices(), &[1, 3]);
    assert!((s.max_error - opt).abs() <= 1e-12 && (opt - 0.9428).abs() < 1e-3, "{} vs {opt}", s.max_error);
    let mut r = rng(7);
    for case in 0..cases(300) {
        // 1–4 runs of constant velocity (integer-valued steps, so run points are exactly on a
        // line), T ≤ 14.
        let t = r.random_range(2..=14);
        let runs = r.random_range(1..=4usize);
        let mut dp = Vec::with_capacity(t);
        let mut v = [0.0; 3];
        for i in 0..t {
            if i % t.div_ceil(runs) == 0 {
                v = [r.random_range(-2..=2) as f64, r.random_range(-2..=2) as f64, r.random_range(-2..=2) as f64];
            }
            dp.push(v);
        }
        let k = r.random_range(1..=t.min(5));
        let s = sel.select(&dp, k, SelectionMode::Rdp { epsilon: 0.0 }).unwrap();
        let all: Vec<u16> = (0..t as u16).collect();
        let (opt, _) = brute_force(&dp, &all, k);
        assert!((s.max_error - opt).abs() <= 1e-12 * (1.0 + opt), "case {case}: t={t} k={k}: {} vs optimum {opt}", s.max_error);
    }
}

#[test]
fn dp_is_exactly_optimal_over_rdp_candidates() {
    let mut r = rng(2);
    let mut sel = AnchorSelector::new();
    let mut keep = [false; 65];
    for case in 0..cases(200) {
        let t = r.random_range(4..=40);
        let k = r.random_range(1..=4.min(t));
        let eps = r.random_range(0.0..0.01);
        let dp = trajectory(&mut r, t);
        let s = sel.select(&dp, k, SelectionMode::Rdp { epsilon: eps }).unwrap();
        rdp_keep(&dp, eps, &mut keep).unwrap();
        // candidate step indices: kept points 1..=T, i.e. steps n-1
        let mut pool: Vec<u16> = (1..=t).filter(|&n| keep[n]).map(|n| (n - 1) as u16).collect();
        if pool.len() < k {
            pool = (0..t as u16).collect();
        }
        assert_eq!(s.candidates, pool.len(), "case {case}");
        // every selected index is a candidate
        assert!(s.indices().iter().all(|i| pool.contains(i)), "case {case}");
        if pool.len() <= 16 {
            let (opt, pick) = brute_force(&dp, &pool, k);
            assert!((s.max_error - opt).abs() <= 1e-12 * (1.0 + opt), "case {case}: t={t} k={k} eps={eps}");
            assert_eq!(s.indices(), &pick[..], "case {case}");
        }
        // never better than the global optimum, which ε = 0 finds (up to the tie tolerance:
        // ε = 0 may pick an earlier selection whose error is equal but for round-off)
        let g = sel.select(&dp, k, SelectionMode::Rdp { epsilon: 0.0 }).unwrap();
        assert!(g.max_error <= s.max_error + 1e-9 * (s.max_error + 1.0), "case {case}");
    }
}

#[test]
fn rdp_keeps_every_point_within_epsilon_and_the_ends() {
    let mut r = rng(3);
    let mut keep = [false; 65];
    for case in 0..cases(300) {
        let t = r.random_range(1..=64);
        let eps = r.random_range(0.0..0.02);
        let dp = trajectory(&mut r, t);
        let n = rdp_keep(&dp, eps, &mut keep).unwrap();
        assert!(keep[0] && keep[t], "case {case}: end points kept");
        assert_eq!(n, keep[..=t].iter().filter(|k| **k).count());
        let mut pts = vec![[0.0; 3]];
        for d in &dp {
            let p = *pts.last().unwrap();
            pts.push([p[0] + d[0], p[1] + d[1], p[2] + d[2]]);
        }
        let kept: Vec<usize> = (0..=t).filter(|&i| keep[i]).collect();
        for w in kept.windows(2) {
            for p in &pts[w[0] + 1..w[1]] {
                let d = point_segment(*p, pts[w[0]], pts[w[1]]).dist;
                assert!(d <= eps + 1e-15, "case {case}: point {d} > eps {eps}");
            }
        }
    }
}

#[test]
fn degenerate_inputs_give_defined_results() {
    let mut sel = AnchorSelector::new();
    let rdp = SelectionMode::Rdp { epsilon: 0.001 };
    // all-zero motion: RDP keeps only the ends, so the DP runs over all indices; error 0
    let zero = vec![[0.0; 3]; 50];
    let s = sel.select(&zero, 3, rdp).unwrap();
    assert_eq!((s.indices(), s.max_error, s.candidates), (&[0u16, 1, 49][..], 0.0, 50));
    // repeated points (a stop in the middle)
    let mut stop = vec![[0.01, 0.0, 0.0]; 10];
    stop.extend(vec![[0.0; 3]; 10]);
    stop.extend(vec![[0.0, 0.01, 0.0]; 10]);
    let s = sel.select(&stop, 3, rdp).unwrap();
    assert!(s.max_error.is_finite() && s.max_error < 1e-12, "{s:?}");
    // T = 1
    let s = sel.select(&[[0.1, 0.0, 0.0]], 1, rdp).unwrap();
    assert_eq!((s.indices(), s.max_error), (&[0u16][..], 0.0));
    // K > T
    assert_eq!(sel.select(&zero[..2], 3, rdp), Err(AnchorError::MoreAnchorsThanSteps { k: 3, t: 2 }));
    // RDP yields fewer than K candidates on a straight line: falls back to every index
    let line = vec![[0.01, 0.0, 0.0]; 20];
    let s = sel.select(&line, 4, rdp).unwrap();
    // (rounding puts the cumulative points ~1e-18 off the line, so the error is not exactly 0)
    assert_eq!(s.candidates, 20);
    assert!(s.max_error < 1e-15, "{s:?}");
    // invalid inputs
    assert_eq!(sel.select(&[], 1, rdp), Err(AnchorError::EmptyTrajectory));
    assert_eq!(sel.select(&vec![[0.0; 3]; 65], 1, rdp), Err(AnchorError::TooManySteps { t: 65 }));
    assert_eq!(sel.select(&zero, 0, rdp), Err(AnchorError::BadAnchorCount { k: 0 }));
    assert_eq!(sel.select(&zero, 9, rdp), Err(AnchorError::BadAnchorCount { k: 9 }));
    let mut nan = zero.clone();
    nan[7][1] = f64::NAN;
    assert_eq!(sel.select(&nan, 3, rdp), Err(AnchorError::NonFinite { step: 7 }));
    assert_eq!(sel.select(&zero, 3, SelectionMode::Rdp { epsilon: -1.0 }), Err(AnchorError::BadEpsilon));
    assert_eq!(sel.select(&zero, 3, SelectionMode::Rdp { epsilon: f64::NAN }), Err(AnchorError::BadEpsilon));
}

#[test]
fn uniform_mode_is_round_k_t_over_k() {
    let mut sel = AnchorSelector::new();
    let dp = vec![[0.001, 0.0, 0.0]; 50];
    let s = sel.select(&dp, 3, SelectionMode::Uniform).unwrap();
    // τ = round(50/3)=17, round(100/3)=33, 50 → 0-based 16, 32, 49
    assert_eq!(s.indices(), &[16, 32, 49]);
    let s = sel.select(&dp[..7], 2, SelectionMode::Uniform).unwrap();
    // τ = round(3.5) = 4 (half up), 7
    assert_eq!(s.indices(), &[3, 6]);
    let mut r = rng(4);
    for _ in 0..cases(200) {
        let t = r.random_range(1..=64);
        let k = r.random_range(1..=t.min(8));
        let s = sel.select(&trajectory(&mut r, t), k, SelectionMode::Uniform).unwrap();
        assert!(s.indices().windows(2).all(|w| w[0] < w[1]));
        assert_eq!(*s.indices().last().unwrap() as usize, t - 1);
    }
}

#[test]
fn selection_is_deterministic() {
    let mut r = rng(5);
    let dp = trajectory(&mut r, 50);
    let a = AnchorSelector::new().select(&dp, 3, SelectionMode::Rdp { epsilon: 0.001 }).unwrap();
    let mut sel = AnchorSelector::new();
    for _ in 0..10 {
        // reuse of the workspace after other inputs does not change the answer
        let _ = sel.select(&trajectory(&mut r, 37), 5, SelectionMode::Rdp { epsilon: 0.0 });
        assert_eq!(sel.select(&dp, 3, SelectionMode::Rdp { epsilon: 0.001 }).unwrap(), a);
    }
}

/// The labels a policy without an anchor head derives from its own chunk: `Step` reads Δp at
/// τ_k, `SegmentMean` averages Δp over (τ_{k−1}, τ_k]; bad indices are errors, not panics.
#[test]
fn anchor_labels_step_and_segment_mean() {
    use corridor::{anchor_labels, AnchorError, AnchorLabel};
    let dp: Vec<[f64; 3]> = (0..6).map(|i| [i as f64, -(i as f64) * 2.0, 1.0]).collect();
    let idx = [1u16, 2, 5];
    let mut out = [[0.0; 3]; 3];
    anchor_labels(&dp, &idx, AnchorLabel::Step, &mut out).unwrap();
    assert_eq!(out, [dp[1], dp[2], dp[5]]);
    anchor_labels(&dp, &idx, AnchorLabel::SegmentMean, &mut out).unwrap();
    // (0+1)/2, 2/1, (3+4+5)/3 on x; y = -2x; z constant 1.
    assert_eq!(out, [[0.5, -1.0, 1.0], [2.0, -4.0, 1.0], [4.0, -8.0, 1.0]]);
    assert_eq!(anchor_labels(&dp, &[2, 2], AnchorLabel::Step, &mut out), Err(AnchorError::LengthMismatch));
    assert_eq!(anchor_labels(&dp, &[6], AnchorLabel::Step, &mut out), Err(AnchorError::LengthMismatch));
    assert_eq!(anchor_labels(&dp, &[0, 1, 2, 3], AnchorLabel::Step, &mut out), Err(AnchorError::LengthMismatch));
    for l in [AnchorLabel::Step, AnchorLabel::SegmentMean] {
        assert_eq!(AnchorLabel::from_name(l.name()), Some(l));
    }
}
