//! Point-to-segment and point-to-polyline distance in R³, with the arg-min segment and the
//! projection parameter that the gradients need.

/// A point or vector in R³.
pub type V3 = [f64; 3];

#[inline]
pub(crate) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub(crate) fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub(crate) fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub(crate) fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
/// IEEE `sqrt`, correctly rounded, so every build agrees bit for bit (std or no_std, any
/// instruction set). On x86_64 the SSE2 instruction through its intrinsic, which a function
/// compiled for AVX encodes as VEX; libm's inline-asm `sqrtsd` is legacy SSE, and in the AVX-512
/// lane kernel each one stalled on the upper register state (more than half of that kernel's
/// time).
#[inline(always)]
pub(crate) fn sqrt(x: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        use core::arch::x86_64::{_mm_cvtsd_f64, _mm_set_sd, _mm_sqrt_pd};
        // SAFETY: the three intrinsics need SSE2, part of every x86_64 target.
        unsafe { _mm_cvtsd_f64(_mm_sqrt_pd(_mm_set_sd(x))) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        libm::sqrt(x)
    }
}

/// Euclidean norm (a correctly rounded `sqrt`, so std and no_std builds agree bit for bit).
#[inline]
pub fn norm(a: V3) -> f64 {
    sqrt(dot(a, a))
}
#[inline]
pub(crate) fn is_finite3(a: V3) -> bool {
    a[0].is_finite() && a[1].is_finite() && a[2].is_finite()
}

/// Where a point projects onto a segment `a → b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentProjection {
    /// Distance from the point to the closest point of the segment.
    pub dist: f64,
    /// Projection parameter in [0, 1]: `closest = a + t·(b − a)`. 0 for a degenerate segment.
    pub t: f64,
    /// The closest point of the segment.
    pub closest: V3,
}

/// The prepared-segment kernel every distance in this crate goes through: squared distance from
/// `p` to the segment starting at `a` with direction `ab` and `inv_l2 = 1/|ab|²` (0 when the
/// segment is a point), the projection parameter and the closest point.
#[inline(always)]
pub(crate) fn seg_d2(p: V3, a: V3, ab: V3, inv_l2: f64) -> (f64, f64, V3) {
    let ap = sub(p, a);
    let t = (dot(ap, ab) * inv_l2).clamp(0.0, 1.0);
    let c = add(a, scale(ab, t));
    let e = sub(p, c);
    (dot(e, e), t, c)
}

/// `1/|ab|²`, or 0 for a zero-length segment.
#[inline(always)]
pub(crate) fn inv_len2(ab: V3) -> f64 {
    let l2 = dot(ab, ab);
    if l2 > 0.0 {
        1.0 / l2
    } else {
        0.0
    }
}

/// Distance from `p` to the segment `a → b`. A zero-length segment is the point `a`.
#[inline]
pub fn point_segment(p: V3, a: V3, b: V3) -> SegmentProjection {
    let ab = sub(b, a);
    let (d2, t, closest) = seg_d2(p, a, ab, inv_len2(ab));
    SegmentProjection { dist: sqrt(d2), t, closest }
}

/// Where a point projects onto a polyline.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolylineProjection {
    /// Distance to the polyline.
    pub dist: f64,
    /// Index of the arg-min segment (`vertices[segment] → vertices[segment + 1]`); the first one
    /// wins a tie. 0 for a single-vertex polyline.
    pub segment: usize,
    /// Projection parameter on that segment.
    pub t: f64,
    /// The closest point of the polyline.
    pub closest: V3,
}

impl PolylineProjection {
    /// Gradient of `dist` with respect to the query point: the unit vector from the closest
    /// point to the point (the closest point's own motion is orthogonal to it or zero, so it
    /// drops out). Zero on the polyline, where 0 is a valid subgradient.
    #[inline]
    pub fn grad(&self, p: V3) -> V3 {
        if self.dist > 0.0 {
            scale(sub(p, self.closest), 1.0 / self.dist)
        } else {
            [0.0; 3]
        }
    }
}

/// A polyline of up to `K_MAX + 1` vertices with its segments prepared once (direction and
/// inverse squared length), so projecting many points costs no division and one `sqrt` each.
#[derive(Clone, Copy, Debug)]
pub struct Polyline {
    a: [V3; crate::K_MAX + 1],
    ab: [V3; crate::K_MAX + 1],
    inv_l2: [f64; crate::K_MAX + 1],
    /// Number of vertices (≥ 1).
    n: usize,
}

impl Polyline {
    /// Prepare the polyline through `vertices`; `None` if there are none or more than
    /// `K_MAX + 1`. One vertex is a degenerate polyline: the point itself.
    #[inline(always)]
    pub fn new(vertices: &[V3]) -> Option<Self> {
        let n = vertices.len();
        if n == 0 || n > crate::K_MAX + 1 {
            return None;
        }
        let mut pl = Self { a: [[0.0; 3]; crate::K_MAX + 1], ab: [[0.0; 3]; crate::K_MAX + 1], inv_l2: [0.0; crate::K_MAX + 1], n };
        pl.a[..n].copy_from_slice(vertices);
        for i in 0..n.saturating_sub(1) {
            let ab = sub(vertices[i + 1], vertices[i]);
            pl.ab[i] = ab;
            pl.inv_l2[i] = inv_len2(ab);
        }
        Some(pl)
    }

    /// The vertices.
    pub fn vertices(&self) -> &[V3] {
        &self.a[..self.n]
    }

    /// Squared distance from `p` to the polyline. Branch-free over the segments, so the
    /// width scans (the loss's inner loop) do not pay a mispredicted branch per segment.
    #[inline]
    pub fn dist2(&self, p: V3) -> f64 {
        if self.n == 1 {
            let d = sub(p, self.a[0]);
            return dot(d, d);
        }
        let mut best = f64::INFINITY;
        for i in 0..self.n - 1 {
            best = best.min(seg_d2(p, self.a[i], self.ab[i], self.inv_l2[i]).0);
        }
        best
    }

    /// `out[i] = dist2(pts[i])` for many points, segment-major so the points pipeline.
    /// Inputs are finite (callers validate), so a plain `<` is a valid min.
    #[inline(always)]
    pub fn dist2_many(&self, pts: &[V3], out: &mut [f64]) {
        let n = pts.len().min(out.len());
        if self.n == 1 {
            for (o, p) in out[..n].iter_mut().zip(pts) {
                let d = sub(*p, self.a[0]);
                *o = dot(d, d);
            }
            return;
        }
        out[..n].fill(f64::INFINITY);
        for s in 0..self.n - 1 {
            let (a, ab, inv) = (self.a[s], self.ab[s], self.inv_l2[s]);
            for (o, p) in out[..n].iter_mut().zip(pts) {
                let d2 = seg_d2(*p, a, ab, inv).0;
                *o = if d2 < *o { d2 } else { *o }; // minsd, not a branch
            }
        }
    }

    /// [`Polyline::dist2_many`] on points stored as separate x, y, z arrays (structure of
    /// arrays), whose inner loop is plain element-wise arithmetic the compiler vectorizes fully.
    #[inline(always)]
    pub fn dist2_many_soa(&self, xs: &[f64], ys: &[f64], zs: &[f64], out: &mut [f64]) {
        let n = xs.len().min(ys.len()).min(zs.len()).min(out.len());
        let (xs, ys, zs, out) = (&xs[..n], &ys[..n], &zs[..n], &mut out[..n]);
        if self.n == 1 {
            let a = self.a[0];
            for i in 0..n {
                let (dx, dy, dz) = (xs[i] - a[0], ys[i] - a[1], zs[i] - a[2]);
                out[i] = dx * dx + dy * dy + dz * dz;
            }
            return;
        }
        out.fill(f64::INFINITY);
        for s in 0..self.n - 1 {
            let (a, ab, inv) = (self.a[s], self.ab[s], self.inv_l2[s]);
            for i in 0..n {
                // the same arithmetic, in the same order, as `seg_d2`
                let (px, py, pz) = (xs[i] - a[0], ys[i] - a[1], zs[i] - a[2]);
                let t = px * ab[0] + py * ab[1] + pz * ab[2];
                let t = t * inv;
                let t = t.clamp(0.0, 1.0);
                let (cx, cy, cz) = (a[0] + ab[0] * t, a[1] + ab[1] * t, a[2] + ab[2] * t);
                let (ex, ey, ez) = (xs[i] - cx, ys[i] - cy, zs[i] - cz);
                let d2 = ex * ex + ey * ey + ez * ez;
                out[i] = if d2 < out[i] { d2 } else { out[i] };
            }
        }
    }

    /// Project `p` onto the polyline; the first segment wins a tie.
    #[inline(always)]
    pub fn project(&self, p: V3) -> PolylineProjection {
        if self.n == 1 {
            let d = sub(p, self.a[0]);
            return PolylineProjection { dist: norm(d), segment: 0, t: 0.0, closest: self.a[0] };
        }
        let mut best_d2 = f64::INFINITY;
        let mut best = (0usize, 0.0f64, self.a[0]);
        for i in 0..self.n - 1 {
            let (d2, t, c) = seg_d2(p, self.a[i], self.ab[i], self.inv_l2[i]);
            if d2 < best_d2 {
                best_d2 = d2;
                best = (i, t, c);
            }
        }
        PolylineProjection { dist: sqrt(best_d2), segment: best.0, t: best.1, closest: best.2 }
    }
}

/// Distance from `p` to the polyline through `vertices` (at most `K_MAX + 1` of them);
/// `None` if there are no vertices or too many.
pub fn point_polyline(p: V3, vertices: &[V3]) -> Option<PolylineProjection> {
    Polyline::new(vertices).map(|pl| pl.project(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segment_cases() {
        let a = [0.0, 0.0, 0.0];
        let b = [1.0, 0.0, 0.0];
        let s = point_segment([0.5, 1.0, 0.0], a, b);
        assert_eq!((s.dist, s.t), (1.0, 0.5));
        let s = point_segment([-1.0, 0.0, 0.0], a, b);
        assert_eq!((s.dist, s.t), (1.0, 0.0));
        let s = point_segment([3.0, 0.0, 4.0], a, b);
        assert_eq!((s.dist, s.t), (libm::sqrt(4.0 + 16.0), 1.0));
        let s = point_segment([0.0, 3.0, 4.0], a, a);
        assert_eq!((s.dist, s.t), (5.0, 0.0));
    }

    #[test]
    fn polyline_picks_nearest_segment_first_on_ties() {
        let v = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]];
        let p = point_polyline([2.0, 0.5, 0.0], &v).unwrap();
        assert_eq!((p.segment, p.dist), (1, 1.0));
        // equidistant from both segments' shared vertex region: first segment wins
        let p = point_polyline([1.0, 0.0, 1.0], &v).unwrap();
        assert_eq!(p.segment, 0);
        assert!(point_polyline([0.0; 3], &[]).is_none());
        assert_eq!(point_polyline([0.0, 0.0, 2.0], &v[..1]).unwrap().dist, 2.0);
    }
}
