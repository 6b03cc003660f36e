//! Shared helpers for the corridor tests: seeded generators and a configurable case count.
#![allow(clippy::unwrap_used, clippy::type_complexity)]
#![allow(dead_code)]

use corridor::V3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Cases per property test: `CORRIDOR_TEST_CASES` (default `default`).
pub fn cases(default: usize) -> usize {
    std::env::var("CORRIDOR_TEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

/// The seeded generator every test uses (`CORRIDOR_TEST_SEED`, default 7).
pub fn rng(salt: u64) -> ChaCha8Rng {
    let seed: u64 = std::env::var("CORRIDOR_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(7);
    ChaCha8Rng::seed_from_u64(seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// An EE-like Δp sequence: a few smooth segments of roughly constant velocity plus noise.
pub fn trajectory(rng: &mut ChaCha8Rng, t: usize) -> Vec<V3> {
    let segments = rng.random_range(1..=4);
    let mut v: V3 = [0.0; 3];
    let mut out = Vec::with_capacity(t);
    for i in 0..t {
        if i % (t / segments).max(1) == 0 {
            v = [rng.random_range(-0.01..0.01), rng.random_range(-0.01..0.01), rng.random_range(-0.01..0.01)];
        }
        out.push([
            v[0] + rng.random_range(-0.002..0.002),
            v[1] + rng.random_range(-0.002..0.002),
            v[2] + rng.random_range(-0.002..0.002),
        ]);
    }
    out
}

/// Uniform random points in a cube of half-width `r`.
pub fn points(rng: &mut ChaCha8Rng, n: usize, r: f64) -> Vec<V3> {
    (0..n).map(|_| [rng.random_range(-r..r), rng.random_range(-r..r), rng.random_range(-r..r)]).collect()
}

pub fn perturb(rng: &mut ChaCha8Rng, x: &[V3], r: f64) -> Vec<V3> {
    x.iter().map(|p| [p[0] + rng.random_range(-r..r), p[1] + rng.random_range(-r..r), p[2] + rng.random_range(-r..r)]).collect()
}
