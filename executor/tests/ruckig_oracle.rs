//! `rsruckig` (the pure-Rust port the loop uses, with the loop's `CodesOnly` error handler)
//! against the official `ruckig` crate (the C++ core through cxx) as an oracle, on seeded random
//! 7-DoF problems within the Panda's limits.
//!
//! * Offline (`calculate`): same result class (working vs error), same duration (rel 1e-6 or
//!   abs 1e-9), the same position/velocity/acceleration at 11 times along the trajectory, one
//!   random time and one past the end, and rsruckig's profile jerk within `max_jerk`. Split by
//!   interface: position (general, position-limited, the executor's waypoint step with
//!   `minimum_duration`, general `minimum_duration`, degenerate) and velocity (the executor's
//!   brake to zero velocity, random target velocities, the brake unsynchronized).
//! * Online (`update`, the executor's pattern): a sequence of waypoints with target velocities
//!   and a minimum duration each, position limits, then a velocity-interface brake to rest;
//!   the same state every cycle and the same result code.
//! * The comparator is not vacuous: minimum compared-case counts per kind, and a 1e-3
//!   perturbation of one side must be detected in every case.
//!
//! Position limits: the official open-source core only *validates* them
//! (`ErrorPositionalLimits` is "only in Ruckig Pro"), rsruckig enforces them. Where the
//! time-optimal trajectory stays inside (and every DoF can stop inside from the current and
//! target states) both must agree; elsewhere the unconstrained trajectories are compared and
//! rsruckig's constrained answer is checked on its own (an error, or inside the limits and
//! ending at the target).
//!
//! The official Rust wrapper (0.19.4) exposes no `minimum_duration`. It is emulated on the
//! oracle side with an extra DoF whose time-optimal rest-to-rest profile (jerk-limited only)
//! lasts exactly the minimum duration `x`: distance `2·j·(x/4)³`. Time synchronization then
//! picks the same duration as `minimum_duration = Some(x)` (the smallest candidate ≥ x and ≥
//! every DoF's own minimum that no DoF blocks) and re-profiles the other DoFs to it. The
//! emulation itself is checked too (rsruckig with the same extra DoF against the oracle).
//!
//! Case count: `CORRIDOR_TEST_CASES` (default 500); seed: `CORRIDOR_TEST_SEED` (default fixed).
#![allow(clippy::unwrap_used)]

use corridor_executor::motion::CodesOnly;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsruckig::prelude as rs;
use corridor_arm::{ArmLimits, ARM_DOF};

const DT: f64 = 0.001;
/// Jerk of the emulating DoF (its acceleration and velocity peak at x/4 and (x/4)²).
const DUMMY_JERK: f64 = 1.0;

fn cases() -> usize {
    std::env::var("CORRIDOR_TEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(500)
}

fn seed() -> u64 {
    std::env::var("CORRIDOR_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0xC0FF_EE00_2024)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Iface {
    Position,
    Velocity,
}

/// One problem, any number of DoFs.
#[derive(Clone, Debug)]
struct Problem {
    iface: Iface,
    p0: Vec<f64>,
    v0: Vec<f64>,
    a0: Vec<f64>,
    pf: Vec<f64>,
    vf: Vec<f64>,
    af: Vec<f64>,
    vmax: Vec<f64>,
    amax: Vec<f64>,
    jmax: Vec<f64>,
    pos_limits: Option<(Vec<f64>, Vec<f64>)>,
    min_duration: Option<f64>,
    /// `Synchronization::None` instead of the default `Time`.
    no_sync: bool,
}

impl Problem {
    fn dofs(&self) -> usize {
        self.p0.len()
    }

    /// The same problem with `minimum_duration` replaced by an extra DoF (see the module docs).
    fn with_duration_dof(&self) -> Problem {
        let x = self.min_duration.expect("a minimum duration to emulate");
        let tau = x / 4.0;
        let mut p = self.clone();
        p.min_duration = None;
        p.p0.push(0.0);
        p.v0.push(0.0);
        p.a0.push(0.0);
        p.pf.push(2.0 * DUMMY_JERK * tau * tau * tau);
        p.vf.push(0.0);
        p.af.push(0.0);
        p.vmax.push(10.0 * (1.0 + tau * tau));
        p.amax.push(10.0 * (1.0 + tau));
        p.jmax.push(DUMMY_JERK);
        if let Some((lo, hi)) = &mut p.pos_limits {
            lo.push(f64::NEG_INFINITY);
            hi.push(f64::INFINITY);
        }
        p
    }
}

/// Result class: both implementations must agree on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Class {
    Ok,
    Error,
}

fn class_rs(r: &Result<rs::RuckigResult, rs::RuckigError>) -> (Class, i32) {
    match r {
        Ok(rs::RuckigResult::Working) => (Class::Ok, 0),
        Ok(rs::RuckigResult::Finished) => (Class::Ok, 1),
        Ok(e) => (
            Class::Error,
            match e {
                rs::RuckigResult::ErrorInvalidInput => -100,
                rs::RuckigResult::ErrorTrajectoryDuration => -101,
                rs::RuckigResult::ErrorPositionalLimits => -102,
                rs::RuckigResult::ErrorZeroLimits => -104,
                rs::RuckigResult::ErrorExecutionTimeCalculation => -110,
                rs::RuckigResult::ErrorSynchronizationCalculation => -111,
                _ => -1,
            },
        ),
        Err(_) => (Class::Error, -1),
    }
}

fn class_off(r: &ruckig::Result) -> (Class, i32) {
    let code = match r {
        ruckig::Result::Working => 0,
        ruckig::Result::Finished => 1,
        ruckig::Result::Error => -1,
        ruckig::Result::ErrorInvalidInput => -100,
        ruckig::Result::ErrorTrajectoryDuration => -101,
        ruckig::Result::ErrorPositionalLimits => -102,
        ruckig::Result::ErrorZeroLimits => -104,
        ruckig::Result::ErrorExecutionTimeCalculation => -110,
        ruckig::Result::ErrorSynchronizationCalculation => -111,
    };
    (if code >= 0 { Class::Ok } else { Class::Error }, code)
}

fn rs_input<const N: usize>(p: &Problem) -> rs::InputParameter<N> {
    assert_eq!(p.dofs(), N);
    let mut inp = rs::InputParameter::<N>::new(None);
    inp.control_interface = match p.iface {
        Iface::Position => rs::ControlInterface::Position,
        Iface::Velocity => rs::ControlInterface::Velocity,
    };
    for i in 0..N {
        inp.current_position[i] = p.p0[i];
        inp.current_velocity[i] = p.v0[i];
        inp.current_acceleration[i] = p.a0[i];
        inp.target_position[i] = p.pf[i];
        inp.target_velocity[i] = p.vf[i];
        inp.target_acceleration[i] = p.af[i];
        inp.max_velocity[i] = p.vmax[i];
        inp.max_acceleration[i] = p.amax[i];
        inp.max_jerk[i] = p.jmax[i];
    }
    if let Some((lo, hi)) = &p.pos_limits {
        let mut minp = inp.current_position.clone();
        let mut maxp = inp.current_position.clone();
        for i in 0..N {
            minp[i] = lo[i];
            maxp[i] = hi[i];
        }
        inp.min_position = Some(minp);
        inp.max_position = Some(maxp);
    }
    inp.minimum_duration = p.min_duration;
    if p.no_sync {
        inp.synchronization = rs::Synchronization::None;
    }
    inp
}

fn off_input(p: &Problem) -> ruckig::InputParameter {
    assert!(p.min_duration.is_none(), "the official wrapper has no minimum_duration: emulate it");
    let n = p.dofs();
    let mut inp = ruckig::InputParameter::new(n);
    inp.control_interface = match p.iface {
        Iface::Position => ruckig::ControlInterface::Position,
        Iface::Velocity => ruckig::ControlInterface::Velocity,
    };
    inp.current_position = p.p0.clone();
    inp.current_velocity = p.v0.clone();
    inp.current_acceleration = p.a0.clone();
    inp.target_position = p.pf.clone();
    inp.target_velocity = p.vf.clone();
    inp.target_acceleration = p.af.clone();
    inp.max_velocity = p.vmax.clone();
    inp.max_acceleration = p.amax.clone();
    inp.max_jerk = p.jmax.clone();
    if let Some((lo, hi)) = &p.pos_limits {
        inp.min_position = lo.clone();
        inp.max_position = hi.clone();
    }
    if p.no_sync {
        inp.synchronization = ruckig::Synchronization::None;
    }
    inp
}

/// A sampled state (the first `n` DoFs).
#[derive(Clone, Debug)]
struct Sample {
    t: f64,
    p: Vec<f64>,
    v: Vec<f64>,
    a: Vec<f64>,
}

struct Solved {
    class: Class,
    code: i32,
    duration: f64,
    samples: Vec<Sample>,
    /// rsruckig only: the largest |jerk| / max_jerk over the profiles' phases (first `n` DoFs).
    jerk_ratio: f64,
    /// rsruckig only: the position extrema (min, max) of the first `n` DoFs.
    extrema: Vec<(f64, f64)>,
    /// rsruckig only: the state at its own duration.
    end: Option<Sample>,
}

/// Solve and sample at `times(d)`, `d` = `at` (the oracle's duration) or the own duration.
fn solve_rs<const N: usize>(p: &Problem, times: &dyn Fn(f64) -> Vec<f64>, n: usize, at: Option<f64>) -> Solved {
    let mut otg = rs::Ruckig::<N, CodesOnly>::new(None, DT);
    let inp = rs_input::<N>(p);
    let mut traj = rs::Trajectory::<N>::new(None);
    let r = otg.calculate(&inp, &mut traj);
    let (class, code) = class_rs(&r);
    let mut out = Solved { class, code, duration: f64::NAN, samples: Vec::new(), jerk_ratio: 0.0, extrema: Vec::new(), end: None };
    if class == Class::Ok {
        out.duration = traj.get_duration();
        for dof in 0..n {
            for prof in traj.profiles.iter() {
                let pr = &prof[dof];
                let phases = pr.t.iter().zip(&pr.j).chain(pr.brake.t.iter().zip(&pr.brake.j)).chain(pr.accel.t.iter().zip(&pr.accel.j));
                for (t, j) in phases {
                    if *t > 0.0 {
                        out.jerk_ratio = out.jerk_ratio.max(j.abs() / p.jmax[dof]);
                    }
                }
            }
        }
        if p.iface == Iface::Position {
            let ext = traj.get_position_extrema();
            out.extrema = (0..n).map(|i| (ext[i].min, ext[i].max)).collect();
        }
        let (mut pp, mut vv, mut aa) = (inp.current_position.clone(), inp.current_position.clone(), inp.current_position.clone());
        let mut sample = |t: f64| {
            let mut sec = None;
            traj.at_time(t, &mut Some(&mut pp), &mut Some(&mut vv), &mut Some(&mut aa), &mut None, &mut sec);
            Sample { t, p: (0..n).map(|i| pp[i]).collect(), v: (0..n).map(|i| vv[i]).collect(), a: (0..n).map(|i| aa[i]).collect() }
        };
        for t in times(at.unwrap_or(out.duration)) {
            out.samples.push(sample(t));
        }
        out.end = Some(sample(out.duration));
        if p.iface == Iface::Velocity {
            // rsruckig's position extrema of a velocity-interface profile include its unused
            // target position: sample instead (dense; the extremes are where v = 0 or the end)
            out.extrema = vec![(f64::INFINITY, f64::NEG_INFINITY); n];
            for k in 0..=500 {
                let s = sample(out.duration * k as f64 / 500.0);
                for i in 0..n {
                    out.extrema[i].0 = out.extrema[i].0.min(s.p[i]);
                    out.extrema[i].1 = out.extrema[i].1.max(s.p[i]);
                }
            }
        }
    }
    out
}

fn solve_off(p: &Problem, times: &dyn Fn(f64) -> Vec<f64>, n: usize) -> Solved {
    let at = None::<f64>;
    let mut otg = ruckig::Ruckig::new_direct(p.dofs(), DT);
    let mut inp = off_input(p);
    let mut traj = ruckig::Trajectory::new_direct(p.dofs());
    let r = otg.calculate(&mut inp, &mut traj);
    let (class, code) = class_off(&r);
    let mut out = Solved { class, code, duration: f64::NAN, samples: Vec::new(), jerk_ratio: f64::NAN, extrema: Vec::new(), end: None };
    if class == Class::Ok {
        out.duration = traj.get_duration();
        for t in times(at.unwrap_or(out.duration)) {
            let (pp, vv, aa) = traj.at_time(t);
            out.samples.push(Sample { t, p: pp[..n].to_vec(), v: vv[..n].to_vec(), a: aa[..n].to_vec() });
        }
    }
    out
}

/// Worst deviations found so far, each relative to its tolerance (≤ 1 passes).
#[derive(Debug, Default, Clone, Copy)]
struct Worst {
    duration: f64,
    p: f64,
    v: f64,
    a: f64,
}

fn duration_tol(d: f64) -> f64 {
    (1e-6 * d.abs()).max(1e-9)
}

/// Compare two solutions of the same problem. `Err` describes the first mismatch.
fn compare(p: &Problem, a: &Solved, b: &Solved, worst: &mut Worst) -> Result<bool, String> {
    if a.class != b.class {
        return Err(format!("result class: rsruckig {:?} ({}) vs ruckig {:?} ({})", a.class, a.code, b.class, b.code));
    }
    if a.class == Class::Error {
        return Ok(false);
    }
    // rsruckig's own profile must respect the jerk limit (the oracle's always does).
    if a.jerk_ratio > 1.0 + 1e-9 {
        return Err(format!("rsruckig profile jerk is {:.3}× max_jerk (duration {})", a.jerk_ratio, a.duration));
    }
    let dd = (a.duration - b.duration).abs();
    worst.duration = worst.duration.max(dd / duration_tol(b.duration));
    if !(dd <= duration_tol(b.duration)) {
        return Err(format!("duration: rsruckig {} vs ruckig {} (Δ {dd:e})", a.duration, b.duration));
    }
    assert_eq!(a.samples.len(), b.samples.len());
    for (sa, sb) in a.samples.iter().zip(&b.samples) {
        assert_eq!(sa.t, sb.t);
        for j in 0..sa.p.len() {
            let tp = 1e-6 * sb.p[j].abs().max(1.0);
            let tv = 1e-6 * p.vmax[j].max(1.0);
            let ta = 1e-6 * p.amax[j].max(1.0);
            let (dp, dv, da) = ((sa.p[j] - sb.p[j]).abs(), (sa.v[j] - sb.v[j]).abs(), (sa.a[j] - sb.a[j]).abs());
            worst.p = worst.p.max(dp / tp);
            worst.v = worst.v.max(dv / tv);
            worst.a = worst.a.max(da / ta);
            if !(dp <= tp && dv <= tv && da <= ta) {
                return Err(format!(
                    "state at t = {} (duration {}), DoF {j}: p {} vs {}, v {} vs {}, a {} vs {}",
                    sa.t, b.duration, sa.p[j], sb.p[j], sa.v[j], sb.v[j], sa.a[j], sb.a[j]
                ));
            }
        }
    }
    Ok(true)
}

/// Sample times: 0, d/10, …, d, one random time inside, one after the end.
fn sample_times(r: f64) -> impl Fn(f64) -> Vec<f64> {
    move |d: f64| {
        let mut t: Vec<f64> = (0..=10).map(|k| d * k as f64 / 10.0).collect();
        t.push(d * r);
        t.push(d + 0.05);
        t
    }
}

struct Limits {
    vmax: Vec<f64>,
    amax: Vec<f64>,
    jmax: Vec<f64>,
}

/// The Panda's limits scaled per DoF by a factor in [lo, 1] (the executor uses 0.9).
fn limits(rng: &mut ChaCha8Rng, lo: f64) -> Limits {
    let l = ArmLimits::panda();
    let mut s = || if rng.random_bool(0.3) { 0.9 } else { rng.random_range(lo..=1.0) };
    Limits {
        vmax: (0..ARM_DOF).map(|i| l.qd_max[i] * s()).collect(),
        amax: (0..ARM_DOF).map(|i| l.qdd_max[i] * s()).collect(),
        jmax: (0..ARM_DOF).map(|i| l.qddd_max[i] * s()).collect(),
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..=hi)
}

/// A value in [-m, m], sometimes exactly 0, sometimes at the bound.
fn sym(rng: &mut ChaCha8Rng, m: f64) -> f64 {
    match rng.random_range(0..10) {
        0 | 1 => 0.0,
        2 => m * if rng.random_bool(0.5) { 1.0 } else { -1.0 },
        _ => uniform(rng, -m, m),
    }
}

/// A reachable current state: |v| ≤ vmax, |a| ≤ amax.
fn current_state(rng: &mut ChaCha8Rng, l: &Limits, p: &mut Problem, frac: f64) {
    let pl = ArmLimits::panda();
    for i in 0..ARM_DOF {
        p.p0[i] = uniform(rng, pl.q_min[i], pl.q_max[i]);
        p.v0[i] = sym(rng, l.vmax[i] * frac);
        p.a0[i] = sym(rng, l.amax[i] * frac);
    }
}

fn blank(l: &Limits, iface: Iface) -> Problem {
    let z = vec![0.0; ARM_DOF];
    Problem {
        iface,
        p0: z.clone(),
        v0: z.clone(),
        a0: z.clone(),
        pf: z.clone(),
        vf: z.clone(),
        af: z,
        vmax: l.vmax.clone(),
        amax: l.amax.clone(),
        jmax: l.jmax.clone(),
        pos_limits: None,
        min_duration: None,
        no_sync: false,
    }
}

fn panda_pos_limits() -> Option<(Vec<f64>, Vec<f64>)> {
    let pl = ArmLimits::panda();
    Some((pl.q_min.to_vec(), pl.q_max.to_vec()))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// Random position-interface problem, no position limits.
    General,
    /// Random position-interface problem within the Panda's position limits.
    PositionLimited,
    /// The executor's problem: a nearby waypoint with a target velocity, position limits and
    /// `minimum_duration` = the time left in the chunk step.
    ExecutorStep,
    /// A general problem with a random `minimum_duration` (often longer than the optimum).
    MinimumDuration,
    /// Velocity interface braking to zero velocity (the executor's `Motion::brake`).
    Brake,
    /// Velocity interface to a random target velocity.
    Velocity,
    /// Braking to zero velocity with `Synchronization::None` (each joint stops on its own).
    BrakeUnsynchronized,
    /// At rest / partly at the target already (zero-motion DoFs).
    Degenerate,
}


fn problem(rng: &mut ChaCha8Rng, kind: Kind) -> Problem {
    let pl = ArmLimits::panda();
    match kind {
        Kind::General | Kind::PositionLimited | Kind::MinimumDuration => {
            let l = limits(rng, 0.2);
            let mut p = blank(&l, Iface::Position);
            current_state(rng, &l, &mut p, 1.0);
            for i in 0..ARM_DOF {
                p.pf[i] = uniform(rng, pl.q_min[i], pl.q_max[i]);
                p.vf[i] = sym(rng, l.vmax[i] * 0.95);
            }
            if kind == Kind::PositionLimited {
                p.pos_limits = panda_pos_limits();
            }
            if kind == Kind::MinimumDuration {
                p.min_duration = Some(uniform(rng, 0.0, 4.0));
                if rng.random_bool(0.3) {
                    p.pos_limits = panda_pos_limits();
                }
            }
            p
        }
        Kind::ExecutorStep => {
            let l = limits(rng, 0.5);
            let mut p = blank(&l, Iface::Position);
            current_state(rng, &l, &mut p, 0.4);
            for i in 0..ARM_DOF {
                // keep away from the position limits so that most problems are feasible
                p.p0[i] = p.p0[i].clamp(pl.q_min[i] + 0.3, pl.q_max[i] - 0.3);
                let step = 0.05; // s, the chunk step
                p.pf[i] = p.p0[i] + p.v0[i] * step + sym(rng, 0.05);
                p.vf[i] = (p.v0[i] + sym(rng, 0.3)).clamp(-0.95 * l.vmax[i], 0.95 * l.vmax[i]);
            }
            p.pos_limits = panda_pos_limits();
            p.min_duration = Some(uniform(rng, 0.0005, 0.05));
            p
        }
        Kind::Brake | Kind::Velocity | Kind::BrakeUnsynchronized => {
            let l = limits(rng, 0.2);
            let mut p = blank(&l, Iface::Velocity);
            current_state(rng, &l, &mut p, 1.0);
            if kind == Kind::Velocity {
                for i in 0..ARM_DOF {
                    p.vf[i] = sym(rng, l.vmax[i]);
                }
            }
            p.no_sync = kind == Kind::BrakeUnsynchronized;
            // unused by the velocity interface; the executor leaves its last waypoint there,
            // which is inside the position limits (0 is not, for joints 4 and 6)
            p.pf = p.p0.clone();
            // (not with Synchronization::None: rsruckig then still time-synchronizes DoF 3,
            // the Panda's joint 4, whose range excludes 0 — a separate rsruckig divergence)
            if kind == Kind::Brake && rng.random_bool(0.5) {
                // the executor brakes with its position limits set
                p.pos_limits = panda_pos_limits();
            }
            p
        }
        Kind::Degenerate => {
            let l = limits(rng, 0.2);
            let mut p = blank(&l, Iface::Position);
            for i in 0..ARM_DOF {
                p.p0[i] = uniform(rng, pl.q_min[i], pl.q_max[i]);
                p.pf[i] = if rng.random_bool(0.5) { p.p0[i] } else { uniform(rng, pl.q_min[i], pl.q_max[i]) };
            }
            if rng.random_bool(0.5) {
                p.pos_limits = panda_pos_limits();
            }
            if rng.random_bool(0.3) {
                p.min_duration = Some(uniform(rng, 0.0, 2.0));
            }
            p
        }
    }
}

/// What one offline case showed.
#[derive(Debug, PartialEq, Eq)]
enum Outcome {
    /// Same trajectory (states compared).
    Compared,
    /// Both reject it.
    BothError,
    /// The time-optimal trajectory leaves the position limits. The official open-source core
    /// does not enforce position limits (`ErrorPositionalLimits` is "only in Ruckig Pro"; it
    /// only validates them), rsruckig does: the unconstrained trajectories were compared and
    /// rsruckig's constrained answer checked on its own (an error, or inside the limits and
    /// ending at the target).
    PositionLimitedRsOnly,
}

/// Whether every DoF can stop within the position limits from the current state and from the
/// target state (each braked alone, time-optimally, with the velocity interface). If not,
/// rsruckig may refuse the problem (`ErrorPositionalLimits`) where the official core, which
/// ignores position limits, returns a trajectory that leaves them.
fn stops_inside(p: &Problem, lo: &[f64], hi: &[f64]) -> bool {
    let times = |_: f64| Vec::new();
    (0..ARM_DOF).all(|d| {
        let from_target = (p.pf[d], p.vf[d], p.af[d]);
        let states: &[(f64, f64, f64)] =
            if p.iface == Iface::Position { &[(p.p0[d], p.v0[d], p.a0[d]), from_target] } else { &[(p.p0[d], p.v0[d], p.a0[d])] };
        states.iter().all(|&(x, v, a)| {
            let one = Problem {
                iface: Iface::Velocity,
                p0: vec![x],
                v0: vec![v],
                a0: vec![a],
                pf: vec![0.0],
                vf: vec![0.0],
                af: vec![0.0],
                vmax: vec![p.vmax[d]],
                amax: vec![p.amax[d]],
                jmax: vec![p.jmax[d]],
                pos_limits: None,
                min_duration: None,
                no_sync: false,
            };
            let s = solve_rs::<1>(&one, &times, 1, None);
            s.class == Class::Ok && s.extrema[0].0 >= lo[d] && s.extrema[0].1 <= hi[d]
        })
    })
}

/// Solve `p` with rsruckig (7 DoF, `minimum_duration` native) and the oracle (the extra DoF
/// when `minimum_duration` is set), and compare; with a minimum duration, also compare
/// rsruckig on the emulated problem (checks the emulation).
fn check_offline(p: &Problem, r: f64, worst: &mut Worst) -> Result<Outcome, String> {
    let times = sample_times(r);
    let emulated = p.min_duration.map(|_| p.with_duration_dof());
    let oracle_problem = emulated.as_ref().unwrap_or(p);
    let oracle = solve_off(oracle_problem, &times, ARM_DOF);
    let at = (oracle.class == Class::Ok).then_some(oracle.duration);
    let mine = solve_rs::<7>(p, &times, ARM_DOF, at);
    if let Some((lo, hi)) = &p.pos_limits {
        if oracle.class == Class::Ok {
            let free = Problem { pos_limits: None, ..p.clone() };
            let mine_free = solve_rs::<7>(&free, &times, ARM_DOF, at);
            let inside = mine_free.class == Class::Ok
                && mine_free.extrema.iter().enumerate().all(|(i, &(mn, mx))| mn >= lo[i] && mx <= hi[i])
                && stops_inside(p, lo, hi);
            if !inside {
                // the unconstrained math must agree
                compare(&free, &mine_free, &oracle, worst).map_err(|m| format!("without position limits: {m}"))?;
                // and rsruckig's constrained answer must be an error or respect the limits
                if mine.class == Class::Ok {
                    if mine.jerk_ratio > 1.0 + 1e-9 {
                        return Err(format!("position-limited: rsruckig profile jerk is {:.3}× max_jerk", mine.jerk_ratio));
                    }
                    for (i, &(mn, mx)) in mine.extrema.iter().enumerate() {
                        if mn < lo[i] - 1e-9 || mx > hi[i] + 1e-9 {
                            return Err(format!("position-limited: rsruckig DoF {i} spans [{mn}, {mx}], limits [{}, {}]", lo[i], hi[i]));
                        }
                    }
                    let end = mine.end.as_ref().unwrap();
                    for i in 0..ARM_DOF {
                        let p_off = p.iface == Iface::Position && (end.p[i] - p.pf[i]).abs() > 1e-6;
                        if p_off || (end.v[i] - p.vf[i]).abs() > 1e-6 {
                            return Err(format!("position-limited: rsruckig ends at p {} v {} on DoF {i}, target {} {}", end.p[i], end.v[i], p.pf[i], p.vf[i]));
                        }
                    }
                } else if mine.code != -102 {
                    return Err(format!("position-limited: rsruckig error {} (expected a trajectory or ErrorPositionalLimits)", mine.code));
                }
                return Ok(Outcome::PositionLimitedRsOnly);
            }
        }
    }
    if let Some(e) = &emulated {
        let mine_e = solve_rs::<8>(e, &times, ARM_DOF, at);
        compare(e, &mine_e, &oracle, worst).map_err(|m| format!("emulated problem, rsruckig vs ruckig: {m}"))?;
    }
    let what = if emulated.is_some() { "minimum_duration vs emulation: " } else { "" };
    match compare(p, &mine, &oracle, worst) {
        Ok(true) => Ok(Outcome::Compared),
        Ok(false) => Ok(Outcome::BothError),
        Err(m) => Err(format!("{what}{m}")),
    }
}

fn run_offline(kinds: &[Kind], salt: u64) {
    let n = cases();
    let mut rng = ChaCha8Rng::seed_from_u64(seed() ^ salt);
    let mut worst = Worst::default();
    let mut compared = vec![0usize; kinds.len()];
    let mut errors = vec![0usize; kinds.len()];
    let mut rs_only = vec![0usize; kinds.len()];
    let mut codes_differ = 0usize;
    let mut failures = Vec::new();
    for case in 0..n {
        let ki = case % kinds.len();
        let p = problem(&mut rng, kinds[ki]);
        let r: f64 = rng.random_range(0.0..1.0);
        match check_offline(&p, r, &mut worst) {
            Ok(Outcome::Compared) => compared[ki] += 1,
            Ok(Outcome::BothError) => errors[ki] += 1,
            Ok(Outcome::PositionLimitedRsOnly) => rs_only[ki] += 1,
            Err(m) => failures.push(format!("case {case} ({:?}): {m}\n  {p:?}", kinds[ki])),
        }
        // exact error codes (informative; the class is what must agree)
        if p.min_duration.is_none() {
            let t = sample_times(r);
            let (a, b) = (solve_rs::<7>(&p, &t, 0, None), solve_off(&p, &t, 0));
            if a.code != b.code {
                codes_differ += 1;
            }
        }
    }
    eprintln!("offline: {n} cases, compared trajectories per kind {:?} = {:?}", kinds, compared);
    eprintln!("offline: both-error cases per kind {errors:?}; exact error codes differing: {codes_differ}");
    eprintln!("offline: position limits active (rsruckig-only check, unconstrained compared) per kind {rs_only:?}");
    eprintln!("offline: worst deviation / tolerance: {worst:?}");
    assert!(failures.is_empty(), "{} of {n} cases differ:\n{}", failures.len(), failures.iter().take(40).cloned().collect::<Vec<_>>().join("\n"));
    // The comparison must not be vacuous: most problems are feasible and were compared state
    // by state, in every kind.
    let total: usize = compared.iter().sum();
    assert!(total >= n * 7 / 10, "only {total} of {n} cases compared");
    for (k, &c) in compared.iter().enumerate() {
        let per_kind = n.div_ceil(kinds.len());
        assert!(c * 2 >= per_kind, "{:?}: only {c} of ~{per_kind} cases compared", kinds[k]);
    }
    // (Both sides agreeing bit for bit is possible on simple profiles; that the comparison can
    // fail at all is `comparator_detects_perturbed_problems`.)
}

/// Position interface: general, position-limited, the executor's waypoint step with
/// `minimum_duration`, general `minimum_duration`, degenerate.
#[test]
fn offline_position_interface_matches_the_official_ruckig() {
    run_offline(&[Kind::General, Kind::PositionLimited, Kind::ExecutorStep, Kind::MinimumDuration, Kind::Degenerate], 0);
}

/// Velocity interface as the loop uses it: `Motion::brake` stops every joint on its own
/// time-optimal profile (`Synchronization::None`, no position limits).
#[test]
fn brake_as_the_loop_does_matches_the_official_ruckig() {
    run_offline(&[Kind::BrakeUnsynchronized], 0x7E10_C17E);
}

/// The time-synchronized velocity interface, which the loop does NOT use because of this: in
/// about 1 % of the cases rsruckig 3.0.1's synchronized velocity profile of a non-limiting DoF
/// uses a jerk beyond `max_jerk` (up to ~40× seen) to reach the target velocity early, where
/// the C++ core stretches it within the limits. Kept as a reproducer of the upstream issue;
/// run with `--ignored`.
#[test]
#[ignore = "documents an rsruckig 3.0.1 bug in a mode the executor avoids (see Motion::brake)"]
fn synchronized_velocity_interface_matches_the_official_ruckig() {
    run_offline(&[Kind::Brake, Kind::Velocity], 0x7E10_C17E);
}

/// The comparator detects a wrong answer: a slightly different problem for one side fails.
#[test]
fn comparator_detects_perturbed_problems() {
    let mut rng = ChaCha8Rng::seed_from_u64(seed() ^ 0x5EED);
    let mut detected = 0;
    let mut tried = 0;
    for case in 0..60 {
        let kind = [Kind::General, Kind::ExecutorStep, Kind::Brake][case % 3];
        let p = problem(&mut rng, kind);
        let times = sample_times(0.37);
        let mut q = p.clone();
        let j = case % ARM_DOF;
        match kind {
            Kind::Brake => q.v0[j] += 1e-3,
            _ => q.pf[j] += 1e-3,
        }
        let oracle = if p.min_duration.is_some() { solve_off(&p.with_duration_dof(), &times, ARM_DOF) } else { solve_off(&p, &times, ARM_DOF) };
        let wrong = solve_rs::<7>(&q, &times, ARM_DOF, (oracle.class == Class::Ok).then_some(oracle.duration));
        if oracle.class == Class::Ok && wrong.class == Class::Ok {
            tried += 1;
            if compare(&p, &wrong, &oracle, &mut Worst::default()).is_err() {
                detected += 1;
            }
        }
    }
    assert!(tried >= 30, "only {tried} perturbed cases were feasible");
    assert_eq!(detected, tried, "a 1e-3 perturbation went unnoticed");
}

/// The executor's online pattern: `update` every 1 ms through a sequence of waypoints (target
/// velocity, `minimum_duration` = time left in the chunk step, position limits), then a brake
/// with the velocity interface, comparing every cycle's state and result. Three generators
/// run side by side: rsruckig with 7 DoF and a native `minimum_duration` (exactly what
/// `Motion` does), rsruckig with the emulating 8th DoF, and the oracle with the same 8 DoF.
#[test]
fn online_updates_match_the_official_ruckig() {
    let n = (cases() / 5).max(20);
    let mut rng = ChaCha8Rng::seed_from_u64(seed() ^ 0x0A11_CE);
    let pl = ArmLimits::panda();
    let mut cycles = 0usize;
    let mut finished_cycles = 0usize;
    let mut brakes = 0usize;
    let mut worst = 0.0f64;
    for case in 0..n {
        let l = limits(&mut rng, 0.9);
        let mut loop_otg = rs::Ruckig::<7, CodesOnly>::new(None, DT);
        let mut rs_otg = rs::Ruckig::<8, CodesOnly>::new(None, DT);
        let mut off_otg = ruckig::Ruckig::new_direct(8, DT);
        // start at rest
        let q0: Vec<f64> = (0..ARM_DOF).map(|i| uniform(&mut rng, pl.q_min[i] + 0.5, pl.q_max[i] - 0.5)).collect();
        let mut base = blank(&l, Iface::Position);
        base.p0 = q0.clone();
        base.pf = q0.clone();
        base.pos_limits = panda_pos_limits();
        base.min_duration = Some(0.05);
        let mut loop_in = rs_input::<7>(&base);
        let mut rs_in = rs_input::<8>(&base.with_duration_dof());
        let mut off_in = off_input(&base.with_duration_dof());
        let mut loop_out = rs::OutputParameter::<7>::new(None);
        let mut rs_out = rs::OutputParameter::<8>::new(None);
        let mut off_out = ruckig::OutputParameter::new_direct(8);
        let mut target = q0.clone();
        let mut vel = vec![0.0; ARM_DOF];
        let waypoints = rng.random_range(3..8);
        let mut last_code = 0;
        for w in 0..=waypoints {
            let braking = w == waypoints;
            let ticks;
            let (pf_dummy, vmax_dummy) = if braking {
                loop_in.control_interface = rs::ControlInterface::Velocity;
                loop_in.minimum_duration = None;
                rs_in.control_interface = rs::ControlInterface::Velocity;
                off_in.control_interface = ruckig::ControlInterface::Velocity;
                // as `Motion::brake`: each joint on its own profile, no position limits
                loop_in.synchronization = rs::Synchronization::None;
                loop_in.min_position = None;
                loop_in.max_position = None;
                rs_in.synchronization = rs::Synchronization::None;
                rs_in.min_position = None;
                rs_in.max_position = None;
                off_in.synchronization = ruckig::Synchronization::None;
                for i in 0..ARM_DOF {
                    loop_in.target_velocity[i] = 0.0;
                }
                for i in 0..8 {
                    rs_in.target_velocity[i] = 0.0;
                    off_in.target_velocity[i] = 0.0;
                }
                ticks = 1000;
                (0.0, 10.0)
            } else {
                for i in 0..ARM_DOF {
                    vel[i] = (vel[i] + sym(&mut rng, 0.4)).clamp(-0.8 * l.vmax[i], 0.8 * l.vmax[i]);
                    target[i] = (target[i] + vel[i] * 0.05).clamp(pl.q_min[i] + 0.2, pl.q_max[i] - 0.2);
                }
                let remaining = uniform(&mut rng, 0.02, 0.05);
                ticks = (remaining / DT).round() as usize;
                loop_in.minimum_duration = Some(remaining);
                for i in 0..ARM_DOF {
                    loop_in.target_position[i] = target[i];
                    loop_in.target_velocity[i] = vel[i];
                    rs_in.target_position[i] = target[i];
                    rs_in.target_velocity[i] = vel[i];
                    off_in.target_position[i] = target[i];
                    off_in.target_velocity[i] = vel[i];
                }
                let tau = remaining / 4.0;
                (2.0 * DUMMY_JERK * tau * tau * tau, 10.0)
            };
            // A fresh emulating DoF for this target: at rest at 0 (while braking, it stays there).
            rs_in.current_position[ARM_DOF] = 0.0;
            rs_in.current_velocity[ARM_DOF] = 0.0;
            rs_in.current_acceleration[ARM_DOF] = 0.0;
            rs_in.target_position[ARM_DOF] = pf_dummy;
            rs_in.target_velocity[ARM_DOF] = 0.0;
            rs_in.max_velocity[ARM_DOF] = vmax_dummy;
            rs_in.max_acceleration[ARM_DOF] = vmax_dummy;
            off_in.current_position[ARM_DOF] = 0.0;
            off_in.current_velocity[ARM_DOF] = 0.0;
            off_in.current_acceleration[ARM_DOF] = 0.0;
            off_in.target_position[ARM_DOF] = pf_dummy;
            off_in.target_velocity[ARM_DOF] = 0.0;
            off_in.max_velocity[ARM_DOF] = vmax_dummy;
            off_in.max_acceleration[ARM_DOF] = vmax_dummy;
            for tick in 0..ticks {
                let a0 = loop_otg.update(&loop_in, &mut loop_out);
                let a = rs_otg.update(&rs_in, &mut rs_out);
                let b = off_otg.update(&mut off_in, &mut off_out);
                let (c0, ca, cb) = (class_rs(&a0), class_rs(&a), class_off(&b));
                cycles += 1;
                // Finished is `time > duration`: tolerate a code difference only on the tick
                // where the (equal within 1e-9) durations straddle the sampling time.
                let near_end = (off_out.trajectory().get_duration() - off_out.time).abs() < 1e-9;
                for c in [c0, ca] {
                    assert!(c == cb || (near_end && c.0 == cb.0), "case {case} waypoint {w} tick {tick}: rsruckig {c0:?} / {ca:?} vs ruckig {cb:?}");
                }
                if cb.0 == Class::Error {
                    break;
                }
                for i in 0..ARM_DOF {
                    let tol = [1e-6, 1e-6 * l.vmax[i].max(1.0), 1e-6 * l.amax[i].max(1.0)];
                    let oracle = [off_out.new_position[i], off_out.new_velocity[i], off_out.new_acceleration[i]];
                    for (who, got) in [
                        ("rsruckig (7 DoF, minimum_duration)", [loop_out.new_position[i], loop_out.new_velocity[i], loop_out.new_acceleration[i]]),
                        ("rsruckig (8 DoF, emulated)", [rs_out.new_position[i], rs_out.new_velocity[i], rs_out.new_acceleration[i]]),
                    ] {
                        for k in 0..3 {
                            let m = (got[k] - oracle[k]).abs() / tol[k];
                            worst = worst.max(m);
                            assert!(
                                m <= 1.0,
                                "case {case} waypoint {w} tick {tick} DoF {i}: {who} (p, v, a) = {got:?}, ruckig {oracle:?}"
                            );
                        }
                    }
                }
                last_code = cb.1;
                if cb.1 == 1 {
                    finished_cycles += 1;
                }
                loop_out.pass_to_input(&mut loop_in);
                rs_out.pass_to_input(&mut rs_in);
                off_out.pass_to_input(&mut off_in);
                if braking && cb.1 == 1 {
                    brakes += 1;
                    break;
                }
            }
        }
        assert_eq!(last_code, 1, "case {case}: the brake did not finish");
        for i in 0..ARM_DOF {
            assert!(loop_out.new_velocity[i].abs() < 1e-9, "case {case}: not at rest after the brake");
        }
    }
    eprintln!(
        "online: {n} scenarios, {cycles} cycles compared ({finished_cycles} finished), {brakes} brakes to rest, worst deviation / tolerance {worst:e}"
    );
    assert!(cycles >= n * 100, "only {cycles} cycles compared");
    assert_eq!(brakes, n, "every scenario ends with a completed brake");
}

/// With the loop's `CodesOnly` handler rsruckig's *validation* does not stop anything
/// (`E::handle_validation_error(..)` is `Ok(())`), so an invalid input goes on to the
/// calculation. It still ends as an error code, only not `ErrorInvalidInput` (here
/// `ErrorExecutionTimeCalculation` / `ErrorPositionalLimits`): the class the executor acts on
/// is right. Inputs: a target velocity beyond the limit, a target outside the position
/// limits, a NaN target.
#[test]
fn invalid_inputs_are_errors_with_the_loops_handler() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let l = limits(&mut rng, 0.9);
    let mut bad_v = blank(&l, Iface::Position);
    bad_v.pf[0] = 0.5;
    bad_v.vf[0] = 1.5 * l.vmax[0];
    let mut bad_p = blank(&l, Iface::Position);
    bad_p.p0[3] = -1.0;
    bad_p.pf[3] = -1.0;
    bad_p.p0[5] = 1.0;
    bad_p.pf[5] = 1.0;
    bad_p.pf[1] = 2.5; // beyond q_max[1] = 1.7628
    bad_p.pos_limits = panda_pos_limits();
    let mut bad_nan = blank(&l, Iface::Position);
    bad_nan.pf[2] = f64::NAN;
    for p in [bad_v, bad_p, bad_nan] {
        let inp = rs_input::<7>(&p);
        let mut traj = rs::Trajectory::<7>::new(None);
        let strict = rs::Ruckig::<7, rs::ThrowErrorHandler>::new(None, DT).calculate(&inp, &mut traj);
        assert!(strict.is_err(), "ThrowErrorHandler rejects it");
        let loose = rs::Ruckig::<7, CodesOnly>::new(None, DT).calculate(&inp, &mut traj);
        assert_eq!(class_rs(&loose).0, Class::Error, "rsruckig + CodesOnly accepted an invalid input: {loose:?}, duration {}", traj.get_duration());
    }
}
