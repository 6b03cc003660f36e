//! Latency statistics for the whole workspace: one HDR histogram of nanosecond values
//! ([`LatencyHistogram`]) behind the executor's tick timing, the telemetry summaries and the
//! benchmarks, so every p50/p99 the project prints is computed the same way.
//!
//! All memory is allocated by [`LatencyHistogram::new`]; auto-resize is off, so
//! [`record`](LatencyHistogram::record), [`quantile`](LatencyHistogram::quantile),
//! [`summary`](LatencyHistogram::summary) and [`clear`](LatencyHistogram::clear) never allocate
//! and can run inside a control tick.

use hdrhistogram::Histogram as Hdr;

/// The largest value resolved (ns): 2⁴⁰ − 1 ≈ 18.3 min, the top of the histogram's last bucket,
/// so everything up to it lands in its own bucket. Larger values are *saturated*: counted at
/// this bound (quantiles then report at most `MAX_NS`) and tallied in
/// [`LatencyHistogram::saturated`]; [`max`](LatencyHistogram::max) and
/// [`mean`](LatencyHistogram::mean) keep their exact values.
pub const MAX_NS: u64 = (1 << 40) - 1;

/// Significant decimal digits kept. HDR then keeps 256 sub-buckets per power of two: values
/// below 256 ns are exact and a larger value's bucket is at most 1/128 of it wide, so a
/// quantile is at most 0.8 % above the exact order statistic. Two digits, not three: the
/// executor reads a summary into its telemetry inside the control loop, and three digits made
/// that read ~6 µs (2048 sub-buckets to walk) against ~1 µs.
pub const SIGNIFICANT_DIGITS: u8 = 2;

/// A histogram of `u64` nanoseconds with quantiles, exact max, exact mean and count.
///
/// About 250 KB of counters, allocated once at construction.
///
/// # Example
/// ```rust
/// use corridor_ipc::stats::LatencyHistogram;
///
/// let mut h = LatencyHistogram::new(); // allocates here, never afterwards
/// for v in 1..=1000 {
///     h.record(v * 1_000); // 1 µs … 1 ms
/// }
/// assert_eq!(h.count(), 1000);
/// assert_eq!(h.max(), 1_000_000);
/// let p50 = h.quantile(0.5);
/// assert!((500_000..=504_000).contains(&p50), "{p50}"); // within the bucket's 0.8 %
/// let [_p50, p99, _p999, max] = h.summary();
/// assert!(p99 <= max);
/// ```
#[derive(Clone)]
pub struct LatencyHistogram {
    h: Hdr<u64>,
    max: u64,
    sum: u128,
    saturated: u64,
    /// Count per HDR bucket (power of two), an index over `h` so a quantile walks ≤ 33 totals
    /// and then one bucket's ≤ 256 counters, not every counter below the quantile: the
    /// executor's telemetry reads six quantiles on every observation tick, and HDR's own walk
    /// made that the tick's largest cost after the physics (~170 k instructions).
    octaves: [u64; OCTAVES],
}

/// HDR buckets at [`SIGNIFICANT_DIGITS`] = 2 over 0 ..= [`MAX_NS`]: bucket 0 holds 0..256 at
/// unit width, bucket `o ≥ 1` holds `2^(o+7) .. 2^(o+8)` in 128 sub-buckets.
const OCTAVES: usize = 33;
/// Values below this are bucket 0 (256 sub-buckets at two significant digits).
const SUB_BUCKETS_LOG2: u32 = 8;

#[inline]
fn octave(v: u64) -> usize {
    let bits = 64 - v.leading_zeros();
    (bits.saturating_sub(SUB_BUCKETS_LOG2) as usize).min(OCTAVES - 1)
}

/// Lowest value of bucket `o`.
#[inline]
fn octave_low(o: usize) -> u64 {
    if o == 0 {
        0
    } else {
        1u64 << (o as u32 + SUB_BUCKETS_LOG2 - 1)
    }
}

impl core::fmt::Debug for LatencyHistogram {
    // The derived form would print all ~31,000 counters.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LatencyHistogram").field("count", &self.count()).field("summary", &self.summary()).field("saturated", &self.saturated).finish()
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Upper edge of the plot bin holding `v`: 16 bins per power of two (1 ns wide below 16 ns).
/// HDR's buckets are powers of two wide and aligned like these bins, so each lies in one bin.
fn plot_bin_upper(v: u64) -> u64 {
    if v < 16 {
        return v;
    }
    let shift = 63 - v.leading_zeros() - 4;
    (((v >> shift) + 1) << shift) - 1
}

impl LatencyHistogram {
    /// Empty, covering 0 ..= [`MAX_NS`] at [`SIGNIFICANT_DIGITS`]. Allocates its counters.
    pub fn new() -> Self {
        // The bounds are constants HDR accepts (low ≥ 1, high ≥ 2·low, sigfig ≤ 5); the unit
        // test `bounds_are_valid` covers this call.
        let h = Hdr::new_with_bounds(1, MAX_NS, SIGNIFICANT_DIGITS).expect("constant HDR bounds are valid");
        debug_assert!(!h.is_auto_resize());
        Self { h, max: 0, sum: 0, saturated: 0, octaves: [0; OCTAVES] }
    }

    /// Record one value. Never allocates; a value above [`MAX_NS`] is saturated.
    #[inline]
    pub fn record(&mut self, v: u64) {
        if v > MAX_NS {
            self.saturated += 1;
        }
        self.h.saturating_record(v);
        self.octaves[octave(v.min(MAX_NS))] += 1;
        self.max = self.max.max(v);
        self.sum += u128::from(v);
    }

    /// Number of values recorded.
    pub fn count(&self) -> u64 {
        self.h.len()
    }

    /// Largest value recorded, exact (0 when empty).
    pub fn max(&self) -> u64 {
        self.max
    }

    /// Mean of the recorded values, exact (0 when empty).
    pub fn mean(&self) -> f64 {
        match self.count() {
            0 => 0.0,
            n => self.sum as f64 / n as f64,
        }
    }

    /// Values that were above [`MAX_NS`] and recorded at it.
    pub fn saturated(&self) -> u64 {
        self.saturated
    }

    /// The `q`-quantile, `q` in 0..=1 (clamped; NaN counts as 0): the smallest recorded value
    /// that at least `q`·count values do not exceed (at least one value, so `q = 0` gives the
    /// minimum), reported as the upper edge of its bucket — at most 0.1 % above the exact
    /// value — and never above [`max`](Self::max). 0 when empty.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.count() == 0 {
            return 0;
        }
        // HDR treats exactly 0 specially (lower bucket edge); a tiny positive q selects the same
        // first value but keeps the upper-edge convention of every other quantile.
        let q = if q > 0.0 { q.min(1.0) } else { f64::MIN_POSITIVE };
        // HDR's rank, computed as `value_at_quantile` computes it; then the same first counter
        // that reaches it, found through the bucket totals (the test `quantiles_match_hdr`).
        let rank = ((q * self.count() as f64).ceil() as u64).max(1);
        let mut below = 0u64;
        for (o, &n) in self.octaves.iter().enumerate() {
            if below + n < rank {
                below += n;
                continue;
            }
            let mut v = octave_low(o);
            loop {
                below += self.h.count_at(v);
                if below >= rank || v >= MAX_NS {
                    return self.h.highest_equivalent(v).min(self.max);
                }
                v = self.h.next_non_equivalent(v);
            }
        }
        self.max
    }

    /// p50, p99, p99.9 and max.
    pub fn summary(&self) -> [u64; 4] {
        [self.quantile(0.5), self.quantile(0.99), self.quantile(0.999), self.max]
    }

    /// Forget every value; keeps the counters' memory. Never allocates.
    pub fn clear(&mut self) {
        self.h.reset();
        self.octaves = [0; OCTAVES];
        self.max = 0;
        self.sum = 0;
        self.saturated = 0;
    }

    /// Non-empty bins as (upper edge ns, count), in increasing order, for plots and reports.
    ///
    /// The bins are coarser than the quantile resolution (16 per power of two, ≤ 1/16 of the
    /// value wide) so a plot of a long run stays a few hundred bars.
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        let mut it = self.h.iter_recorded().map(|v| (plot_bin_upper(v.value_iterated_to()), v.count_at_value())).peekable();
        core::iter::from_fn(move || {
            let (upper, mut n) = it.next()?;
            while let Some((_, c)) = it.next_if(|&(u, _)| u == upper) {
                n += c;
            }
            Some((upper, n))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bucket-total walk against HDR's own `value_at_quantile`, on seeded log-uniform data
    /// (1 ns .. beyond `MAX_NS`), sizes and quantiles; `CORRIDOR_TEST_CASES` sets the count.
    #[test]
    fn quantiles_match_hdr() {
        let cases: u64 = std::env::var("CORRIDOR_TEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(200);
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut checked = 0u64;
        for case in 0..cases {
            let mut h = LatencyHistogram::new();
            let n = 1 + next() % [3, 50, 2000][case as usize % 3];
            for _ in 0..n {
                let bits = next() % 44;
                h.record(next() >> (64 - bits.max(1)));
            }
            for q in [0.0, 1e-9, 0.1, 0.5, 0.9, 0.99, 0.999, 0.9999, 1.0, (next() % 1000) as f64 / 1000.0] {
                let hq = if q > 0.0 { q } else { f64::MIN_POSITIVE };
                assert_eq!(h.quantile(q), h.h.value_at_quantile(hq).min(h.max), "case {case}, q {q}, n {n}");
                checked += 1;
            }
        }
        assert!(checked >= cases * 10);
    }

    #[test]
    fn octave_bounds_match_hdr_buckets() {
        let h = LatencyHistogram::new();
        for o in 1..OCTAVES {
            let lo = octave_low(o);
            assert_eq!(octave(lo), o);
            assert_eq!(octave(lo - 1), o - 1);
            // A bucket boundary of HDR is a sub-bucket boundary.
            assert_eq!(h.h.lowest_equivalent(lo), lo, "octave {o}");
        }
        assert_eq!(octave(MAX_NS), OCTAVES - 1);
        assert_eq!(octave(u64::MAX), OCTAVES - 1);
    }

    #[test]
    fn bounds_are_valid() {
        let h = LatencyHistogram::new();
        assert_eq!(h.h.high(), MAX_NS);
        assert!(!h.h.is_auto_resize());
        assert_eq!(h.summary(), [0; 4]);
        assert_eq!(h.mean(), 0.0);
        assert_eq!(h.buckets().count(), 0);
    }

    #[test]
    fn small_values_are_exact() {
        let mut h = LatencyHistogram::new();
        for v in [0, 3, 3, 7, 2047] {
            h.record(v);
        }
        assert_eq!(h.quantile(0.0), 0);
        assert_eq!(h.quantile(0.4), 3);
        assert_eq!(h.quantile(0.6), 3);
        assert_eq!(h.quantile(0.7), 7);
        assert_eq!(h.quantile(1.0), 2047);
        assert_eq!(h.quantile(f64::NAN), 0);
        assert_eq!(h.count(), 5);
        assert_eq!(h.mean(), (3 + 3 + 7 + 2047) as f64 / 5.0);
        let mut s = LatencyHistogram::new();
        s.record(3);
        assert_eq!(s.summary(), [3, 3, 3, 3]);
    }

    #[test]
    fn out_of_range_saturates_and_is_counted() {
        let mut h = LatencyHistogram::new();
        h.record(5);
        h.record(u64::MAX);
        h.record(MAX_NS);
        assert_eq!(h.saturated(), 1);
        assert_eq!(h.max(), u64::MAX);
        assert_eq!(h.quantile(1.0), MAX_NS);
        assert_eq!(h.quantile(0.3), 5);
        assert_eq!(h.count(), 3);
        h.clear();
        assert_eq!((h.count(), h.max(), h.saturated(), h.quantile(0.5)), (0, 0, 0, 0));
        h.record(9);
        assert_eq!(h.summary(), [9, 9, 9, 9]);
    }

    #[test]
    fn plot_bins_are_one_sixteenth_wide_and_hold_whole_hdr_buckets() {
        let h = LatencyHistogram::new();
        let mut v = 0u64;
        while v < MAX_NS {
            let lo = h.h.lowest_equivalent(v);
            let hi = h.h.highest_equivalent(v);
            let up = plot_bin_upper(hi);
            assert_eq!(plot_bin_upper(lo), up, "HDR bucket {lo}..={hi} straddles a plot bin");
            assert!(up >= hi && (up - lo) as f64 <= (lo.max(16)) as f64 / 16.0, "bin of {v}: {lo}..={up}");
            v = hi + 1 + v / 7;
        }
        assert_eq!(plot_bin_upper(MAX_NS), MAX_NS);
    }

    #[test]
    fn buckets_merge_into_plot_bins() {
        let mut h = LatencyHistogram::new();
        for v in [1, 1, 15, 1000, 1001, 1020, 100_000, 100_500] {
            h.record(v);
        }
        let b: Vec<_> = h.buckets().collect();
        // 1000 and 1001 share the bin 992..=1023 with 1020; 100_000 and 100_500 share
        // 98_304..=102_399.
        assert_eq!(b, vec![(1, 2), (15, 1), (1023, 3), (102_399, 2)]);
        assert_eq!(b.iter().map(|x| x.1).sum::<u64>(), h.count());
    }
}
