//! A policy's inference latency as an evaluation condition (`corridor-policy --latency-ms D
//! --latency-jitter-ms J`): every chunk takes effect D ± J ms after the observation it answers.
//!
//! In lockstep simulated time (the observation carries `OBS_FLAG_SIM_CLOCK`) the chunk is
//! sent at once, stamped `send_time_ns = obs.time_ns + delay`, and the executor keeps executing
//! until its simulated time reaches the stamp: reproducible and independent of machine load.
//! On the wall clock the policy waits until the delay has passed since it received the
//! observation (a model that slow), then sends.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The latency settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Latency {
    /// Mean delay (ms).
    pub ms: f64,
    /// Uniform jitter: each delay is drawn from `[ms − jitter_ms, ms + jitter_ms]`, at least 0.
    pub jitter_ms: f64,
    /// Seed of the jitter's stream (one draw per chunk sent).
    pub seed: u64,
}

impl Default for Latency {
    fn default() -> Self {
        Self { ms: 0.0, jitter_ms: 0.0, seed: 0 }
    }
}

/// The delays, drawn one per chunk from a seeded stream.
#[derive(Clone, Debug)]
pub struct Delays {
    cfg: Latency,
    rng: ChaCha8Rng,
}

impl Delays {
    /// The stream of `cfg`.
    pub fn new(cfg: Latency) -> Self {
        Self { cfg, rng: ChaCha8Rng::seed_from_u64(cfg.seed) }
    }

    /// No delay at all (the default): nothing to draw, nothing to wait for.
    pub fn is_zero(&self) -> bool {
        self.cfg.ms == 0.0 && self.cfg.jitter_ms == 0.0
    }

    /// The next chunk's delay (ns).
    pub fn draw_ns(&mut self) -> u64 {
        if self.is_zero() {
            return 0;
        }
        let j = self.cfg.jitter_ms;
        let ms = if j > 0.0 { self.cfg.ms + self.rng.random_range(-j..=j) } else { self.cfg.ms };
        (ms.max(0.0) * 1e6).round() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_are_reproducible_within_the_jitter_and_never_negative() {
        let cfg = Latency { ms: 300.0, jitter_ms: 50.0, seed: 7 };
        let a: Vec<u64> = {
            let mut d = Delays::new(cfg);
            (0..100).map(|_| d.draw_ns()).collect()
        };
        let b: Vec<u64> = {
            let mut d = Delays::new(cfg);
            (0..100).map(|_| d.draw_ns()).collect()
        };
        assert_eq!(a, b, "same seed, same delays");
        assert!(a.iter().all(|&x| (250_000_000..=350_000_000).contains(&x)), "{a:?}");
        assert!(a.iter().any(|&x| x < 290_000_000) && a.iter().any(|&x| x > 310_000_000), "the jitter is used");
        let mut wide = Delays::new(Latency { ms: 10.0, jitter_ms: 100.0, seed: 1 });
        assert!((0..100).map(|_| wide.draw_ns()).any(|x| x == 0), "clamped at 0");
        let mut none = Delays::new(Latency::default());
        assert!(none.is_zero() && none.draw_ns() == 0);
        assert_eq!(Delays::new(Latency { ms: 300.0, ..Latency::default() }).draw_ns(), 300_000_000);
    }
}
