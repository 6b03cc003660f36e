//! Seeded standard-normal noise for the flow sampler (Box–Muller on ChaCha8: deterministic for
//! a seed on every platform, and no extra crate).

use rand::Rng;

/// Fill `out` with independent N(0, 1) samples.
pub fn fill_standard_normal<R: Rng>(rng: &mut R, out: &mut [f32]) {
    let mut chunks = out.chunks_exact_mut(2);
    for pair in &mut chunks {
        let (a, b) = box_muller(rng);
        pair[0] = a as f32;
        pair[1] = b as f32;
    }
    if let [last] = chunks.into_remainder() {
        *last = box_muller(rng).0 as f32;
    }
}

fn box_muller<R: Rng>(rng: &mut R) -> (f64, f64) {
    // u1 in (0, 1] so that ln(u1) is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    let r = (-2.0 * u1.ln()).sqrt();
    let th = core::f64::consts::TAU * u2;
    (r * th.cos(), r * th.sin())
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;

    #[test]
    fn moments_and_determinism() {
        let mut a = vec![0.0f32; 100_001];
        fill_standard_normal(&mut ChaCha8Rng::seed_from_u64(7), &mut a);
        let n = a.len() as f64;
        let mean = a.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = a.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
        assert!(a.iter().all(|x| x.is_finite()));
        let mut b = vec![0.0f32; 100_001];
        fill_standard_normal(&mut ChaCha8Rng::seed_from_u64(7), &mut b);
        assert_eq!(a, b, "same seed, same noise");
        fill_standard_normal(&mut ChaCha8Rng::seed_from_u64(8), &mut b);
        assert_ne!(a, b, "other seed, other noise");
    }
}
