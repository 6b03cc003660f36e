//! [`StreamCheck`]: what the robot's joint-position checks would say about our command stream.
//!
//! The robot differentiates the commanded positions by backward Euler with Δt = 1 ms and stops
//! with a reflex when the position, velocity, acceleration ("velocity_discontinuity") or jerk
//! ("acceleration_discontinuity") leaves the interface limits. franky-sim checks none of this,
//! so the client checks its own stream: every command is counted against the limits before it
//! is sent. Each command names the robot cycle it answers (the state's `message_id`); for the
//! cycles in between that got no command, the robot extrapolates with constant acceleration
//! (libfranka's documentation), and so does this check before it differentiates the next
//! command.
use corridor_arm::{ArmLimits, ARM_DOF};

const DT: f64 = 1e-3;
/// Missing cycles extrapolated at most (the robot gives up after 20 with
/// `communication_constraints_violation`).
const MAX_EXTRAPOLATED: u64 = 100;
/// Round-off allowed above a limit (the limits are the robot's, not a margin).
const TOL: f64 = 1e-9;

/// How many commands exceeded each limit (a command exceeding several counts in each).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamExcess {
    /// Outside the position limits.
    pub position: u64,
    /// Above the velocity bound (position dependent on the FR3).
    pub velocity: u64,
    /// Above the acceleration limit: the robot's `joint_motion_generator_velocity_discontinuity`.
    pub acceleration: u64,
    /// Above the jerk limit: the robot's `joint_motion_generator_acceleration_discontinuity`.
    pub jerk: u64,
}

impl StreamExcess {
    /// No excess of any kind.
    pub fn is_clean(&self) -> bool {
        *self == Self::default()
    }
}

/// The largest values seen, as fractions of their limits (1.0 = at the limit).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StreamPeaks {
    /// Velocity / its bound.
    pub velocity: f64,
    /// Acceleration / its limit.
    pub acceleration: f64,
    /// Jerk / its limit.
    pub jerk: f64,
}

/// A point of the command stream: the position and its backward differences (Δt = 1 ms), as
/// the robot sees them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StreamState {
    /// Commanded positions [rad].
    pub q: [f64; ARM_DOF],
    /// Backward-difference velocity [rad/s].
    pub v: [f64; ARM_DOF],
    /// Backward-difference acceleration [rad/s²].
    pub a: [f64; ARM_DOF],
}

/// The command stream's derivatives checked against an arm's limits.
#[derive(Debug, Clone)]
pub struct StreamCheck {
    limits: ArmLimits,
    q: [f64; ARM_DOF],
    v: [f64; ARM_DOF],
    a: [f64; ARM_DOF],
    /// The cycle the last command answered.
    id: u64,
    /// Counts since the last [`StreamCheck::start`].
    pub excess: StreamExcess,
    /// Peaks since the last [`StreamCheck::start`].
    pub peaks: StreamPeaks,
}

impl StreamCheck {
    /// A check against `limits`, at rest at the origin until [`StreamCheck::start`].
    pub fn new(limits: ArmLimits) -> Self {
        Self { limits, q: [0.0; ARM_DOF], v: [0.0; ARM_DOF], a: [0.0; ARM_DOF], id: 0, excess: StreamExcess::default(), peaks: StreamPeaks::default() }
    }

    /// A motion starts at rest at `q` (the robot's desired position) in cycle `id` (the state
    /// whose answer will be the first command): clears the counts.
    pub fn start(&mut self, q: &[f64; ARM_DOF], id: u64) {
        self.q = *q;
        self.id = id.saturating_sub(1);
        self.v = [0.0; ARM_DOF];
        self.a = [0.0; ARM_DOF];
        self.excess = StreamExcess::default();
        self.peaks = StreamPeaks::default();
    }

    /// The cycle the last checked command answered.
    pub fn last_id(&self) -> u64 {
        self.id
    }

    /// Where the robot's extrapolation takes the command stream after `cycles` cycles without a
    /// command: position, backward-difference velocity and acceleration, as [`StreamCheck::push`]
    /// continues it before differencing the next command. Allocates nothing.
    pub fn continued(&self, cycles: u64) -> StreamState {
        let (mut q, mut v, a) = (self.q, self.v, self.a);
        for _ in 0..cycles.min(MAX_EXTRAPOLATED) {
            for i in 0..ARM_DOF {
                v[i] += a[i] * DT;
                q[i] += v[i] * DT;
            }
        }
        StreamState { q, v, a }
    }

    /// Checks the command answering cycle `id` (after the previous command's cycle); `true`
    /// when it is inside every limit. Allocates nothing.
    pub fn push(&mut self, q_c: &[f64; ARM_DOF], id: u64) -> bool {
        let missing = id.saturating_sub(self.id).saturating_sub(1);
        self.id = id;
        let c = self.continued(missing);
        (self.q, self.v) = (c.q, c.v);
        let l = &self.limits;
        let (mut pos, mut vel, mut acc, mut jerk) = (false, false, false, false);
        for i in 0..ARM_DOF {
            let v = (q_c[i] - self.q[i]) / DT;
            let a = (v - self.v[i]) / DT;
            let j = (a - self.a[i]) / DT;
            pos |= q_c[i] < l.q_min[i] - TOL || q_c[i] > l.q_max[i] + TOL;
            let (lo, hi) = l.qd_bounds_at(i, q_c[i]);
            vel |= v < lo - TOL || v > hi + TOL;
            acc |= a.abs() > l.qdd_max[i] + TOL;
            jerk |= j.abs() > l.qddd_max[i] + TOL;
            let bound = if v >= 0.0 { hi } else { -lo };
            let pv = if bound > 0.0 { v.abs() / bound } else if v == 0.0 { 0.0 } else { f64::INFINITY };
            self.peaks.velocity = self.peaks.velocity.max(pv);
            self.peaks.acceleration = self.peaks.acceleration.max(a.abs() / l.qdd_max[i]);
            self.peaks.jerk = self.peaks.jerk.max(j.abs() / l.qddd_max[i]);
            self.q[i] = q_c[i];
            self.v[i] = v;
            self.a[i] = a;
        }
        self.excess.position += u64::from(pos);
        self.excess.velocity += u64::from(vel);
        self.excess.acceleration += u64::from(acc);
        self.excess.jerk += u64::from(jerk);
        !(pos || vel || acc || jerk)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const Q0: [f64; ARM_DOF] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

    fn min_jerk(s: f64) -> f64 {
        let s = s.clamp(0.0, 1.0);
        s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
    }

    #[test]
    fn a_smooth_motion_is_clean_and_its_peaks_are_its_derivatives() {
        let mut c = StreamCheck::new(ArmLimits::fr3());
        c.start(&Q0, 1);
        // 0.1 rad in 1 s: peak velocity 0.1875 rad/s, acceleration 0.577 rad/s², jerk 6 rad/s³.
        for k in 0..=1200 {
            let mut q = Q0;
            q[0] += 0.1 * min_jerk(k as f64 / 1000.0);
            assert!(c.push(&q, 1 + k), "tick {k}");
        }
        assert!(c.excess.is_clean());
        assert!((c.peaks.velocity - 0.1875 / 2.62).abs() < 1e-3, "{:?}", c.peaks);
        assert!((c.peaks.acceleration - 0.577 / 10.0).abs() < 1e-3, "{:?}", c.peaks);
        assert!((c.peaks.jerk - 6.0 / 5000.0).abs() < 1e-4, "{:?}", c.peaks);
    }

    #[test]
    fn a_step_is_an_acceleration_and_jerk_excess() {
        let mut c = StreamCheck::new(ArmLimits::fr3());
        c.start(&Q0, 1);
        let mut q = Q0;
        // 1 mrad in one tick: 1 rad/s (allowed), but 1000 rad/s² and 1e6 rad/s³ from rest.
        q[1] += 1e-3;
        assert!(!c.push(&q, 1));
        assert_eq!(c.excess, StreamExcess { position: 0, velocity: 0, acceleration: 1, jerk: 1 });
        // Holding it stops as abruptly: the same excess again.
        assert!(!c.push(&q, 2));
        assert_eq!(c.excess.acceleration, 2);
    }

    #[test]
    fn skipped_cycles_are_extrapolated_as_the_robot_does() {
        // The same smooth motion sampled at the robot's time, with every 7th cycle skipped (no
        // command): against a 1 ms-per-command model the skips would be velocity jumps; with
        // the robot's extrapolation they stay far inside the limits.
        let mut c = StreamCheck::new(ArmLimits::fr3());
        c.start(&Q0, 1);
        for k in 0..=1200u64 {
            if k % 7 == 3 {
                continue;
            }
            let mut q = Q0;
            q[0] += 0.1 * min_jerk(k as f64 / 1000.0);
            assert!(c.push(&q, 1 + k), "tick {k}: {:?}", c.peaks);
        }
        assert!(c.peaks.acceleration < 0.2 && c.peaks.jerk < 0.2, "{:?}", c.peaks);
    }

    #[test]
    fn commanding_the_continuation_is_what_the_robot_would_have_done() {
        // Mid-motion, after 4 missed cycles: the command the robot's own extrapolation reaches
        // one cycle later has the held acceleration and no jerk.
        let mut c = StreamCheck::new(ArmLimits::fr3());
        c.start(&Q0, 1);
        let mut id = 1;
        for k in 0..300u64 {
            let mut q = Q0;
            q[0] += 0.1 * min_jerk(k as f64 / 1000.0);
            id = 1 + k;
            assert!(c.push(&q, id));
        }
        let before = c.continued(0);
        assert_eq!(before.q, c.q);
        let next = c.continued(5);
        let peaks = c.peaks;
        assert!(c.push(&next.q, id + 5));
        assert!((c.a[0] - before.a[0]).abs() < 1e-6 && (c.v[0] - next.v[0]).abs() < 1e-9, "{:?} vs {:?}", c.a, before.a);
        assert_eq!(c.peaks.jerk, peaks.jerk, "no jerk of its own");
    }

    #[test]
    fn the_fr3_velocity_bound_closes_near_a_limit() {
        let l = ArmLimits::fr3();
        let mut c = StreamCheck::new(l);
        // Joint 4 a hair below its upper limit, moving up at 0.5 rad/s (reached gently).
        let mut q = Q0;
        q[3] = l.q_max[3] - 0.001;
        c.start(&q, 1);
        c.v[3] = 0.5;
        c.a[3] = 0.0;
        q[3] += 0.5 * DT;
        c.q[3] = q[3] - 0.5 * DT;
        assert!(!c.push(&q, 1));
        assert!(c.excess.velocity == 1 && c.excess.position == 0 && c.excess.acceleration == 0, "{:?}", c.excess);
        assert!(c.peaks.velocity > 1.0);
    }
}
