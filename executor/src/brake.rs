//! Where a brake would take each joint, in closed form, and whether that stays within the
//! arm's limits: the invariant the motion generator keeps at every tick.
//!
//! The brake ([`crate::motion::Motion::brake`]) takes each joint to rest on its own
//! time-optimal jerk-limited profile: at most three phases of constant jerk (ramp the
//! acceleration toward a peak, hold it, ramp it back to zero as the velocity reaches zero).
//! From a state whose brake stays within the position limits (and the velocity envelope,
//! where the arm has one), every later state of that brake does too. So if every commanded
//! state is *viable* in this sense, a fault can always be answered with a brake that never
//! leaves the limits; a tracking step that would leave the viable set is refused and the
//! brake starts from the last viable state instead ([`crate::motion::MotionError::NoRoom`]).
//! `tests` checks the closed form against rsruckig's own brake.
//!
//! # Example
//! ```rust
//! use corridor_executor::brake::{profile, reach, viable, JointBounds, Violation};
//!
//! // A joint at 1 rad/s with 10 rad/s² and 5000 rad/s³ to brake with: 2 ms of jerk into the
//! // deceleration, 98 ms at it, 2 ms out.
//! let phases = profile(1.0, 0.0, 10.0, 5000.0);
//! let durations: Vec<f64> = phases.iter().map(|p| p.duration).collect();
//! assert!((durations[0] - 0.002).abs() < 1e-12 && (durations[1] - 0.098).abs() < 1e-12 && (durations[2] - 0.002).abs() < 1e-12);
//! // A symmetric deceleration stops it after half its speed times the braking time.
//! let (lo, hi, stop) = reach(0.0, 1.0, 0.0, 10.0, 5000.0);
//! assert!(lo == 0.0 && (hi - 0.051).abs() < 1e-9 && (stop - 0.051).abs() < 1e-9);
//!
//! // Viable: that brake fits inside the position limits.
//! let b = JointBounds { q_min: -1.0, q_max: 1.0, amax: 10.0, jmax: 5000.0, envelope: None };
//! assert_eq!(viable(0.9, 1.0, 0.0, &b), Ok(()));
//! assert_eq!(viable(0.97, 1.0, 0.0, &b), Err(Violation::Position)); // it would stop at 1.021
//! ```

use corridor_arm::BrakingEnvelope;

/// One constant-jerk phase.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Phase {
    /// Jerk [rad/s³].
    pub jerk: f64,
    /// Duration [s].
    pub duration: f64,
}

/// The brake of one joint from velocity `v` and acceleration `a` with acceleration limit `amax`
/// and jerk limit `jmax`: up to three phases (unused ones have zero duration).
pub fn profile(v: f64, a: f64, amax: f64, jmax: f64) -> [Phase; 3] {
    let none = Phase::default();
    // The velocity reached if the acceleration is ramped to zero at once.
    let v_ramp = v + a * a.abs() / (2.0 * jmax);
    if v_ramp == 0.0 {
        return [Phase { jerk: -a.signum() * jmax, duration: a.abs() / jmax }, none, none];
    }
    // σ: the sign of the acceleration that brings the velocity to zero.
    let s = -v_ramp.signum();
    // Peak acceleration magnitude without a constant phase: σ·ap²/J = −v + σa²/2J.
    let peak = (a * a / 2.0 - s * jmax * v).max(0.0).sqrt();
    let ap = peak.min(amax);
    let t1 = ((ap - s * a) / jmax).max(0.0);
    let t3 = ap / jmax;
    // Velocity left for the constant phase to remove.
    let dv1 = a * t1 + s * jmax * t1 * t1 / 2.0;
    let dv3 = s * ap * t3 - s * jmax * t3 * t3 / 2.0;
    let t2 = if peak > amax { ((-v - dv1 - dv3) / (s * ap)).max(0.0) } else { 0.0 };
    [Phase { jerk: s * jmax, duration: t1 }, Phase { jerk: 0.0, duration: t2 }, Phase { jerk: -s * jmax, duration: t3 }]
}

/// Position, velocity and acceleration after `t` s of constant jerk `j`.
fn advance(p: f64, v: f64, a: f64, j: f64, t: f64) -> (f64, f64, f64) {
    (p + v * t + a * t * t / 2.0 + j * t * t * t / 6.0, v + a * t + j * t * t / 2.0, a + j * t)
}

/// The range of positions the brake from `(p, v, a)` passes through, and where it stops.
pub fn reach(p: f64, v: f64, a: f64, amax: f64, jmax: f64) -> (f64, f64, f64) {
    let (mut lo, mut hi) = (p, p);
    let (mut p, mut v, mut a) = (p, v, a);
    for ph in profile(v, a, amax, jmax) {
        if ph.duration <= 0.0 {
            continue;
        }
        // Interior extrema: where the velocity (a quadratic in t) crosses zero.
        for t in zero_crossings(v, a, ph.jerk, ph.duration) {
            let (x, _, _) = advance(p, v, a, ph.jerk, t);
            lo = lo.min(x);
            hi = hi.max(x);
        }
        (p, v, a) = advance(p, v, a, ph.jerk, ph.duration);
        lo = lo.min(p);
        hi = hi.max(p);
    }
    (lo, hi, p)
}

/// Times in (0, duration) where v + a·t + j·t²/2 = 0.
fn zero_crossings(v: f64, a: f64, j: f64, duration: f64) -> impl Iterator<Item = f64> {
    let mut out = [f64::NAN; 2];
    if j == 0.0 {
        if a != 0.0 {
            out[0] = -v / a;
        }
    } else {
        let disc = a * a - 2.0 * j * v;
        if disc >= 0.0 {
            let r = disc.sqrt();
            out = [(-a + r) / j, (-a - r) / j];
        }
    }
    out.into_iter().filter(move |t| *t > 0.0 && *t < duration)
}

/// What a joint's brake must respect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointBounds {
    /// Position limits [rad].
    pub q_min: f64,
    /// Position limits [rad].
    pub q_max: f64,
    /// The brake's acceleration limit [rad/s²].
    pub amax: f64,
    /// The brake's jerk limit [rad/s³].
    pub jmax: f64,
    /// The velocity envelope, where the arm has one, and the fraction of it to stay under.
    pub envelope: Option<(BrakingEnvelope, f64)>,
}

/// Why a state is not viable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Violation {
    /// The brake would cross a position limit.
    Position,
    /// The brake would exceed the velocity envelope.
    Envelope,
}

/// Whether the brake from `(q, v, a)` stays within `b`.
pub fn viable(q: f64, v: f64, a: f64, b: &JointBounds) -> Result<(), Violation> {
    let (lo, hi, _) = reach(q, v, a, b.amax, b.jmax);
    if lo < b.q_min || hi > b.q_max {
        return Err(Violation::Position);
    }
    match b.envelope {
        Some((e, scale)) => envelope_holds(q, v, a, b, &e, scale).then_some(()).ok_or(Violation::Envelope),
        None => Ok(()),
    }
}

/// The envelope along the brake: at the ends of its phases, and in the constant phase where
/// the gap between the braking speed and the envelope is smallest.
fn envelope_holds(q: f64, v: f64, a: f64, b: &JointBounds, e: &BrakingEnvelope, scale: f64) -> bool {
    let ok = |q: f64, v: f64| {
        if v > 0.0 {
            v <= scale * e.speed(e.upper - q)
        } else {
            -v <= scale * e.speed(q - e.lower)
        }
    };
    if !ok(q, v) {
        return false;
    }
    let (mut p, mut vv, mut aa) = (q, v, a);
    for ph in profile(v, a, b.amax, b.jmax) {
        if ph.duration <= 0.0 {
            continue;
        }
        if ph.jerk == 0.0 && aa != 0.0 && vv != 0.0 {
            // Constant deceleration d toward a limit: speed² = 2d·(s − s0) at room s, s0 the
            // room where it stops; envelope √(2Ds)·scale − offset·scale. Their gap has one
            // stationary point, at s* = D·s0/(D − d) when the envelope decelerates harder.
            let d = aa.abs();
            let big_d = e.deceleration * scale * scale;
            let room = |p: f64| if vv > 0.0 { e.upper - p } else { p - e.lower };
            let (s_start, s_end) = (room(p), room(advance(p, vv, aa, 0.0, ph.duration).0));
            let s0 = s_start - vv * vv / (2.0 * d);
            if big_d > d && s0 > 0.0 {
                let s_star = big_d * s0 / (big_d - d);
                if s_star < s_start && s_star > s_end {
                    let speed = (2.0 * d * (s_star - s0)).sqrt();
                    if speed > scale * e.speed(s_star) {
                        return false;
                    }
                }
            }
        }
        (p, vv, aa) = advance(p, vv, aa, ph.jerk, ph.duration);
        if !ok(p, vv) {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rsruckig::prelude::*;

    /// rsruckig's brake of one joint (velocity interface to rest, as `Motion::brake`), sampled
    /// at `dt`: the positions it passes through and where it ends.
    fn ruckig_brake(v: f64, a: f64, amax: f64, jmax: f64, dt: f64) -> (f64, f64, f64) {
        let mut otg = Ruckig::<1, crate::motion::CodesOnly>::new(None, dt);
        let mut input = InputParameter::<1>::new(None);
        input.control_interface = ControlInterface::Velocity;
        input.synchronization = Synchronization::None;
        input.current_position[0] = 0.0;
        input.current_velocity[0] = v;
        input.current_acceleration[0] = a;
        input.target_velocity[0] = 0.0;
        input.target_acceleration[0] = 0.0;
        input.max_velocity[0] = 100.0;
        input.max_acceleration[0] = amax;
        input.max_jerk[0] = jmax;
        let mut out = OutputParameter::<1>::new(None);
        let (mut lo, mut hi, mut p) = (0.0f64, 0.0f64, 0.0);
        for _ in 0..1_000_000 {
            let r = otg.update(&input, &mut out).unwrap();
            p = out.new_position[0];
            lo = lo.min(p);
            hi = hi.max(p);
            out.pass_to_input(&mut input);
            if r == RuckigResult::Finished {
                break;
            }
        }
        (lo, hi, p)
    }

    #[test]
    fn the_closed_form_brake_stops_where_rsruckigs_does() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for case in 0..2000 {
            let amax = rng.random_range(1.0..20.0);
            let jmax = rng.random_range(100.0..10_000.0);
            let v = rng.random_range(-3.0..3.0);
            let a = rng.random_range(-1.0..1.0) * amax;
            let (lo, hi, stop) = reach(0.0, v, a, amax, jmax);
            let (rlo, rhi, rstop) = ruckig_brake(v, a, amax, jmax, 1e-4);
            // The samples lie on the continuous profile, within one sample step of its ends.
            let tol = 1e-7 + v.abs().max(0.1) * 1e-4;
            assert!((stop - rstop).abs() < 1e-6, "case {case}: stop {stop} vs rsruckig {rstop} (v {v}, a {a}, A {amax}, J {jmax})");
            assert!(rlo >= lo - 1e-9 && rlo <= lo + tol, "case {case}: low {lo} vs {rlo}");
            assert!(rhi <= hi + 1e-9 && rhi >= hi - tol, "case {case}: high {hi} vs {rhi}");
        }
    }

    #[test]
    fn the_profile_ends_at_rest() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        for _ in 0..2000 {
            let (amax, jmax) = (rng.random_range(1.0..20.0), rng.random_range(100.0..10_000.0));
            let (v, a) = (rng.random_range(-3.0..3.0), rng.random_range(-1.0..1.0) * amax);
            let (mut vv, mut aa) = (v, a);
            for ph in profile(v, a, amax, jmax) {
                assert!(ph.duration >= 0.0 && ph.jerk.abs() <= jmax);
                let (_, v2, a2) = advance(0.0, vv, aa, ph.jerk, ph.duration);
                (vv, aa) = (v2, a2);
                assert!(aa.abs() <= amax * (1.0 + 1e-9));
            }
            assert!(vv.abs() < 1e-9 && aa.abs() < 1e-9, "ends at ({vv}, {aa}) from ({v}, {a})");
        }
    }

    #[test]
    fn viability_is_the_room_to_brake() {
        let b = JointBounds { q_min: -1.0, q_max: 1.0, amax: 10.0, jmax: 5000.0, envelope: None };
        // 2 rad/s needs about v²/2A = 0.2 rad.
        assert_eq!(viable(0.7, 2.0, 0.0, &b), Ok(()));
        assert_eq!(viable(0.85, 2.0, 0.0, &b), Err(Violation::Position));
        assert_eq!(viable(0.85, -2.0, 0.0, &b), Ok(()));
        assert_eq!(viable(1.0, 0.0, 0.0, &b), Ok(()), "at rest on the limit");
        // The envelope. Joint 2 of the FR3 brakes at 2.585 rad/s² by its envelope, less than
        // this brake's 9: the envelope's speed at the start is the test.
        let fr3 = corridor_arm::ArmLimits::fr3().envelope.unwrap();
        let e = fr3[1];
        let b2 = JointBounds { q_min: -1.78, q_max: 1.78, amax: 9.0, jmax: 4500.0, envelope: Some((e, 1.0)) };
        let v_env = e.speed(e.upper - 0.5);
        assert_eq!(viable(0.5, 0.99 * v_env, 0.0, &b2), Ok(()));
        assert_eq!(viable(0.5, 1.01 * v_env, 0.0, &b2), Err(Violation::Envelope));
        assert_eq!(viable(0.5, -1.01 * v_env, 0.0, &b2), Ok(()), "away from that limit");
        // Joint 5's envelope decelerates at 17: a brake at 9 that starts under it and stops
        // before it closes still crosses it on the way (room 0.1 rad, stopping 5 mrad short).
        let e = fr3[4];
        let b5 = JointBounds { q_min: -2.81, q_max: 2.81, amax: 9.0, jmax: 4500.0, envelope: Some((e, 1.0)) };
        let v = (18.0f64 * (0.1 - 0.005)).sqrt();
        assert!(v < e.speed(0.1), "under the envelope at the start");
        assert_eq!(viable(e.upper - 0.1, v, 0.0, &b5), Err(Violation::Envelope));
        assert_eq!(viable(e.upper - 0.1, 0.5 * v, 0.0, &b5), Ok(()));
    }
}
