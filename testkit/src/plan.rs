//! How far a commanded path is from a declared one, for the plan-agreement tests (plain
//! `[f64; 3]` points, so any chunk type can feed them).

type V3 = [f64; 3];

fn norm(v: V3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The farthest commanded waypoints get from declared ones, both integrated from the same start:
/// max over steps `i` of ‖Σ_{j≤i} (commanded_j − declared_j)‖, for per-step
/// `(commanded, declared)` displacements.
pub fn off_plan(steps: impl IntoIterator<Item = (V3, V3)>) -> f64 {
    let mut s = [0.0f64; 3];
    let mut worst: f64 = 0.0;
    for (a, d) in steps {
        for j in 0..3 {
            s[j] += a[j] - d[j];
        }
        worst = worst.max(norm(s));
    }
    worst
}

/// Distance from `p` to the polyline through `pts` (infinite for fewer than two points).
pub fn to_polyline(p: V3, pts: &[V3]) -> f64 {
    let mut best = f64::INFINITY;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
        let l2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2];
        let s = if l2 > 0.0 { ((ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]) / l2).clamp(0.0, 1.0) } else { 0.0 };
        best = best.min(norm([ap[0] - s * ab[0], ap[1] - s * ab[1], ap[2] - s * ab[2]]));
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_plan_is_the_largest_accumulated_difference() {
        let steps = [([0.0, 0.0, 0.01], [0.0; 3]), ([0.0, 0.0, 0.01], [0.0; 3]), ([0.0, 0.0, -0.015], [0.0; 3])];
        assert!((off_plan(steps) - 0.02).abs() < 1e-12);
        assert_eq!(off_plan([([0.01, 0.0, 0.0], [0.01, 0.0, 0.0])]), 0.0);
    }

    #[test]
    fn polyline_distance() {
        let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]];
        assert!((to_polyline([0.5, 0.2, 0.0], &pts) - 0.2).abs() < 1e-12);
        assert!((to_polyline([2.0, 1.0, 0.0], &pts) - 1.0).abs() < 1e-12);
        assert!((to_polyline([-3.0, 0.0, 4.0], &pts) - 5.0).abs() < 1e-12);
    }
}
