//! Chunk smoothing: a Gaussian kernel along the chunk's steps on its motion columns (Δpos,
//! Δrot, planned Δp), not on the gripper (docs/method.md, "Chunk smoothing"). A small flow
//! expert leaves step-to-step jitter in its samples that the planned EE path carries and the
//! executor's jerk limits then smooth away late; a kernel of about one step removes the jitter
//! and keeps the chunk's shape. `corridor_vla.smooth` is the same filter in numpy; the export
//! check holds the two to 1e-4.
use corridor::msg::layout;
use corridor::{D_MAX, T_MAX};

/// Largest kernel width accepted [steps].
pub const SIGMA_MAX: f64 = corridor_bundle::SMOOTH_SIGMA_MAX;

/// The columns filtered.
const COLS: [usize; 9] = [0, 1, 2, 3, 4, 5, layout::DP.start, layout::DP.start + 1, layout::DP.start + 2];

/// A Gaussian smoother for chunks of `t` steps, weights computed once.
#[derive(Debug, Clone)]
pub struct ChunkSmoother {
    t: usize,
    /// Row-normalized weights, `t × t`, row major.
    w: Vec<f64>,
    /// The unfiltered columns of one chunk.
    src: Vec<[f64; COLS.len()]>,
}

impl ChunkSmoother {
    /// The smoother with standard deviation `sigma` steps over `t` steps: the weight of step
    /// `j` in step `i` is `exp(-(i-j)²/(2σ²))` for `|i - j| ≤ ⌈3σ⌉`, normalized over the
    /// chunk's steps (so a constant row stays constant, also at the ends). `None` for σ = 0
    /// (no smoothing) or for `t` outside `1..=T_MAX`; σ must be finite in `[0, SIGMA_MAX]`
    /// (the manifest is checked before).
    pub fn new(t: usize, sigma: f64) -> Option<Self> {
        if !(sigma > 0.0 && sigma <= SIGMA_MAX) || t == 0 || t > T_MAX {
            return None;
        }
        let r = (3.0 * sigma).ceil() as usize;
        let mut w = vec![0.0; t * t];
        for i in 0..t {
            let row = &mut w[i * t..(i + 1) * t];
            for (j, x) in row.iter_mut().enumerate() {
                if i.abs_diff(j) <= r {
                    let u = (i as f64 - j as f64) / sigma;
                    *x = (-0.5 * u * u).exp();
                }
            }
            let s: f64 = row.iter().sum();
            row.iter_mut().for_each(|x| *x /= s);
        }
        Some(Self { t, w, src: vec![[0.0; COLS.len()]; t] })
    }

    /// Filter the motion columns of `rows[..t]` in place (computed in f64).
    pub fn apply(&mut self, rows: &mut [[f32; D_MAX]]) {
        let t = self.t.min(rows.len());
        for (s, r) in self.src.iter_mut().zip(rows.iter()) {
            for (x, &c) in s.iter_mut().zip(COLS.iter()) {
                *x = f64::from(r[c]);
            }
        }
        for (i, r) in rows.iter_mut().enumerate().take(t) {
            let wi = &self.w[i * self.t..i * self.t + t];
            for (k, &c) in COLS.iter().enumerate() {
                let v: f64 = wi.iter().zip(&self.src[..t]).map(|(w, s)| w * s[k]).sum();
                r[c] = v as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_rows_stay_constant_and_the_gripper_is_untouched() {
        let mut s = ChunkSmoother::new(50, 1.0).expect("smoother");
        let mut rows = [[0.0f32; D_MAX]; T_MAX];
        for (i, r) in rows.iter_mut().enumerate().take(50) {
            r[0] = 0.002;
            r[layout::DP.start + 2] = -0.001;
            r[layout::GRIPPER] = if i % 2 == 0 { 1.0 } else { -1.0 };
        }
        s.apply(&mut rows[..50]);
        for (i, r) in rows.iter().enumerate().take(50) {
            assert!((r[0] - 0.002).abs() < 1e-9 && (r[layout::DP.start + 2] + 0.001).abs() < 1e-9);
            assert_eq!(r[layout::GRIPPER], if i % 2 == 0 { 1.0 } else { -1.0 });
        }
    }

    #[test]
    fn alternating_jitter_is_damped_and_sigma_zero_is_none() {
        assert!(ChunkSmoother::new(50, 0.0).is_none());
        assert!(ChunkSmoother::new(50, f64::NAN).is_none());
        let mut s = ChunkSmoother::new(50, 1.0).expect("smoother");
        let mut rows = [[0.0f32; D_MAX]; T_MAX];
        for (i, r) in rows.iter_mut().enumerate().take(50) {
            r[1] = if i % 2 == 0 { 0.001 } else { -0.001 };
        }
        s.apply(&mut rows[..50]);
        // The kernel's response at the Nyquist frequency is exp(-π²σ²/2) ≈ 0.007 for σ = 1
        // (away from the ends).
        assert!(rows[5..45].iter().all(|r| r[1].abs() < 2e-5), "{:?}", rows[25][1]);
    }
}
