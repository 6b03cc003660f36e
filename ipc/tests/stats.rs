//! `LatencyHistogram` against exact order statistics of random data, and `record` (with the
//! other per-tick calls) allocating nothing.
use corridor_ipc::stats::{LatencyHistogram, MAX_NS};
use corridor_testkit::{count, is_counting, CountingAlloc};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[global_allocator]
static A: CountingAlloc = CountingAlloc::new();

/// The nearest-rank q-quantile of sorted data: the smallest value with at least q·n values at
/// or below it — what an exact histogram would report.
fn exact(sorted: &[u64], q: f64) -> u64 {
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Log-uniform nanoseconds from 1 ns to ~10 s, so every magnitude of bucket is exercised, and
/// a dense cluster like a real latency distribution.
fn samples(seed: u64, n: usize) -> Vec<u64> {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| if i % 2 == 0 { 10f64.powf(r.random_range(0.0..10.0)) as u64 } else { 40_000 + r.random_range(0..5_000u64) })
        .collect()
}

#[test]
fn quantiles_match_sorted_data_within_hdr_resolution() {
    for seed in 0..4 {
        let mut v = samples(seed, 50_000 + seed as usize * 777);
        let mut h = LatencyHistogram::new();
        for &x in &v {
            h.record(x);
        }
        v.sort_unstable();
        assert_eq!(h.count(), v.len() as u64);
        assert_eq!(h.max(), *v.last().expect("data"));
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        assert!((h.mean() - mean).abs() <= mean * 1e-12, "mean {} vs {mean}", h.mean());
        for q in [0.0, 0.001, 0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99, 0.999, 0.9999, 1.0] {
            let e = exact(&v, q);
            let got = h.quantile(q);
            // At or above the exact value (upper bucket edge), by at most one bucket: 1/128 of
            // the value at two significant digits (exact below 256 ns).
            assert!(got >= e && got - e <= e / 128, "seed {seed} q {q}: {got} vs exact {e}");
        }
        let s = h.summary();
        assert_eq!(s, [h.quantile(0.5), h.quantile(0.99), h.quantile(0.999), h.max()]);
        // the plot bins hold every value, in increasing order
        let b: Vec<(u64, u64)> = h.buckets().collect();
        assert_eq!(b.iter().map(|x| x.1).sum::<u64>(), h.count());
        assert!(b.windows(2).all(|w| w[0].0 < w[1].0));
        assert!(b.last().expect("bins").0 >= h.max());
    }
}

#[test]
fn record_and_summaries_allocate_nothing() {
    assert!(is_counting());
    let mut h = LatencyHistogram::new();
    let data = samples(9, 20_000);
    let (sink, n) = count(|| {
        let mut sink = 0u64;
        for (i, &x) in data.iter().enumerate() {
            h.record(x);
            if i % 1000 == 0 {
                h.record(0);
                h.record(u64::MAX); // saturated, still no allocation
                sink = h.summary().iter().fold(sink, |a, &x| a.wrapping_add(x)).wrapping_add(h.quantile(0.3) + h.count() + h.mean() as u64);
            }
        }
        h.clear();
        h.record(MAX_NS);
        sink.wrapping_add(h.max())
    });
    assert_eq!(n.events(), 0, "LatencyHistogram allocated: {n:?} ({sink})");
    assert_eq!(h.count(), 1);
}
