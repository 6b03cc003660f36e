//! Allocation-free timing statistics: a log-linear histogram (HDR-style, 1/16 relative
//! resolution) of nanosecond values with percentiles, max and count.

const SUB: usize = 16;
const EXP: usize = 40; // up to 2^40 ns ≈ 18 min
const BUCKETS: usize = SUB * EXP;

/// A fixed-size histogram of `u64` nanoseconds.
#[derive(Clone)]
pub struct Histogram {
    counts: [u64; BUCKETS],
    n: u64,
    max: u64,
    sum: u128,
}

impl core::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Histogram").field("n", &self.n).field("max", &self.max).finish()
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

fn bucket(v: u64) -> usize {
    if v < SUB as u64 {
        return v as usize;
    }
    let e = 63 - v.leading_zeros() as usize; // ≥ 4
    let sub = ((v >> (e - 4)) & (SUB as u64 - 1)) as usize;
    ((e - 3) * SUB + sub).min(BUCKETS - 1)
}

fn bucket_upper(b: usize) -> u64 {
    if b < SUB {
        return b as u64;
    }
    let e = b / SUB + 3;
    let sub = (b % SUB) as u64;
    ((SUB as u64 + sub + 1) << (e - 4)) - 1
}

impl Histogram {
    /// Empty.
    pub const fn new() -> Self {
        Self { counts: [0; BUCKETS], n: 0, max: 0, sum: 0 }
    }
    /// Record one value.
    #[inline]
    pub fn record(&mut self, v: u64) {
        self.counts[bucket(v)] += 1;
        self.n += 1;
        self.max = self.max.max(v);
        self.sum += v as u128;
    }
    /// Number of values.
    pub fn count(&self) -> u64 {
        self.n
    }
    /// Largest value.
    pub fn max(&self) -> u64 {
        self.max
    }
    /// Mean (0 when empty).
    pub fn mean(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.sum as f64 / self.n as f64
        }
    }
    /// The `q`-quantile (0..=1), as the upper edge of its bucket (≤ 1/16 above the true
    /// value), never above the max.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.n == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut acc = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            acc += c;
            if acc >= rank {
                return bucket_upper(b).min(self.max);
            }
        }
        self.max
    }
    /// p50, p99, p99.9, max.
    pub fn summary(&self) -> [u64; 4] {
        [self.quantile(0.5), self.quantile(0.99), self.quantile(0.999), self.max]
    }
    /// Forget everything.
    pub fn clear(&mut self) {
        *self = Self::new();
    }
    /// Non-empty buckets as (upper edge ns, count), for plots and reports.
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        self.counts.iter().enumerate().filter(|(_, c)| **c > 0).map(|(b, c)| (bucket_upper(b), *c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_within_one_sixteenth() {
        let mut h = Histogram::new();
        for v in 1..=100_000u64 {
            h.record(v * 10);
        }
        for (q, exact) in [(0.5, 500_000u64), (0.99, 990_000), (0.999, 999_000)] {
            let got = h.quantile(q);
            assert!(got >= exact && (got - exact) as f64 <= exact as f64 / 16.0, "{q}: {got} vs {exact}");
        }
        assert_eq!(h.max(), 1_000_000);
        assert_eq!(h.quantile(1.0), 1_000_000);
        assert_eq!(Histogram::new().quantile(0.5), 0);
        let mut s = Histogram::new();
        s.record(3);
        assert_eq!(s.summary(), [3, 3, 3, 3]);
    }

    #[test]
    fn bucket_edges_are_monotonic_and_cover_values() {
        let mut prev = 0;
        for b in 0..BUCKETS - 1 {
            let u = bucket_upper(b);
            assert!(b == 0 || u > prev);
            assert_eq!(bucket(u), b, "upper edge of {b} lies in {b}");
            prev = u;
        }
    }
}
