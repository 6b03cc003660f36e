//! Criterion micro-benchmarks of the corridor core (not tests):
//!   cargo bench -p corridor --bench corridor
//! Goals (docs/performance.md): anchor selection ≥ 100,000 chunks/s on one core;
//! loss forward + backward for B = 256, T = 50, K = 3 in ≤ 100 µs on one core. The loss group also runs the
//! scalar reference kernel (`…_scalar_reference`) on the same batch, the baseline to read the
//! dispatched kernel against within one run.
#![allow(clippy::unwrap_used, clippy::type_complexity)]
use corridor::batch::{anchor_loss_batch, corridor_loss_batch, corridor_loss_batch_with, select_anchors_batch, CorridorLossOut, Kernel, LossBatch};
use corridor::{AnchorSelector, LossConfig, Penalty, SelectionMode, V3};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

/// A manipulation-like Δp chunk: approach, slow down, turn, with 0.5 mm noise.
fn chunk(r: &mut ChaCha8Rng, t: usize) -> Vec<V3> {
    let mut v = [r.random_range(-0.01..0.01), r.random_range(-0.01..0.01), r.random_range(-0.01..0.01)];
    (0..t)
        .map(|i| {
            if i % 17 == 0 {
                v = [r.random_range(-0.01..0.01), r.random_range(-0.01..0.01), r.random_range(-0.01..0.01)];
            }
            [v[0] + r.random_range(-5e-4..5e-4), v[1] + r.random_range(-5e-4..5e-4), v[2] + r.random_range(-5e-4..5e-4)]
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut r = ChaCha8Rng::seed_from_u64(1);
    let (b, t, k) = (256usize, 50usize, 3usize);
    let chunks: Vec<Vec<V3>> = (0..b).map(|_| chunk(&mut r, t)).collect();
    let mut sel = AnchorSelector::new();

    let mut g = c.benchmark_group("anchor_selection");
    g.throughput(Throughput::Elements(1));
    for (name, mode) in [("rdp_eps1mm_T50_K3", SelectionMode::Rdp { epsilon: 0.001 }), ("dp_all_T50_K3", SelectionMode::Rdp { epsilon: 0.0 }), ("uniform_T50_K3", SelectionMode::Uniform)] {
        let mut i = 0;
        g.bench_function(name, |bch| {
            bch.iter(|| {
                i = (i + 1) % b;
                black_box(sel.select(black_box(&chunks[i]), k, mode).map(|s| s.max_error).unwrap_or(0.0))
            })
        });
    }
    g.finish();

    let gt: Vec<f32> = chunks.iter().flatten().flatten().map(|&x| x as f32).collect();
    let pred: Vec<f32> = gt.iter().map(|&x| x + r.random_range(-0.002..0.002)).collect();
    let mut idx = vec![0i64; b * k];
    select_anchors_batch(&gt, b, t, k, SelectionMode::Rdp { epsilon: 0.001 }, &mut sel, &mut idx, None).unwrap();
    let w: Vec<f32> = (0..b).map(|_| r.random_range(0.0..1.0)).collect();
    let (mut lb, mut lc) = (vec![0f32; b], vec![0f32; b]);
    let (mut gb, mut gc) = (vec![0f32; b * t * 3], vec![0f32; b * t * 3]);
    let cfg = LossConfig::default();
    let mut g = c.benchmark_group("loss");
    g.throughput(Throughput::Elements(b as u64));
    g.bench_function("corridor_fwd_bwd_B256_T50_K3", |bch| {
        bch.iter(|| {
            corridor_loss_batch(black_box(&pred), &gt, &idx, Some(&w), b, t, k, &cfg, CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: Some(&mut gb), grad_cons: Some(&mut gc) }).unwrap();
            black_box(lb[0] + lc[0])
        })
    });
    // The same batch through the per-sample scalar reference (`Kernel::Scalar`): the baseline.
    g.bench_function("corridor_fwd_bwd_B256_T50_K3_scalar_reference", |bch| {
        bch.iter(|| {
            let batch = LossBatch { pred: black_box(&pred), gt: &gt, anchors: &idx, weights: Some(&w), b, t, k, cfg: &cfg };
            corridor_loss_batch_with(Kernel::Scalar, &batch, CorridorLossOut { l_buf: &mut lb, l_cons: &mut lc, grad_buf: Some(&mut gb), grad_cons: Some(&mut gc) }).unwrap();
            black_box(lb[0] + lc[0])
        })
    });
    eprintln!("corridor_fwd_bwd_B256_T50_K3 runs Kernel::{:?}", Kernel::best());
    // The same batch split over the machine's two cores with scoped threads spawned per call
    // (the pyo3 extension instead keeps helper threads between calls, model/train/src/pool.rs).
    g.bench_function("corridor_fwd_bwd_B256_T50_K3_2threads", |bch| {
        bch.iter(|| {
            let h = b / 2;
            let (lb1, lb2) = lb.split_at_mut(h);
            let (lc1, lc2) = lc.split_at_mut(h);
            let (gb1, gb2) = gb.split_at_mut(h * t * 3);
            let (gc1, gc2) = gc.split_at_mut(h * t * 3);
            let (p1, p2) = pred.split_at(h * t * 3);
            let (t1, t2) = gt.split_at(h * t * 3);
            let (i1, i2) = idx.split_at(h * k);
            let (w1, w2) = w.split_at(h);
            std::thread::scope(|sc| {
                sc.spawn(|| corridor_loss_batch(p2, t2, i2, Some(w2), b - h, t, k, &cfg, CorridorLossOut { l_buf: lb2, l_cons: lc2, grad_buf: Some(gb2), grad_cons: Some(gc2) }));
                corridor_loss_batch(p1, t1, i1, Some(w1), h, t, k, &cfg, CorridorLossOut { l_buf: lb1, l_cons: lc1, grad_buf: Some(gb1), grad_cons: Some(gc1) }).unwrap();
            });
            black_box(lb[0] + lc[0])
        })
    });
    let pa: Vec<f32> = pred[..b * k * 3].to_vec();
    let ta: Vec<f32> = gt[..b * k * 3].to_vec();
    let mut la = vec![0f32; b];
    let mut ga = vec![0f32; b * k * 3];
    g.bench_function("anchor_fwd_bwd_B256_K3", |bch| {
        bch.iter(|| {
            anchor_loss_batch(black_box(&pa), &ta, b, k, Penalty::default(), &mut la, Some(&mut ga)).unwrap();
            black_box(la[0])
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
