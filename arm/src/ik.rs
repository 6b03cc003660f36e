//! Damped-least-squares inverse kinematics on nalgebra (stack-allocated 6×7 / 6×6 / 7×7
//! matrices only: a call allocates nothing).
//!
//! One iteration: task error `e = [p* − p; w·log(R* Rᵀ)]`, weighted Jacobian `J_w`, joints
//! pinned at a limit (and pushed outward) are removed from `J_w` (active set, at most two passes),
//! `dq = J_wᵀ (J_w J_wᵀ + λ² I)⁻¹ e` plus a rest-posture term projected into the (damped) null
//! space, scaled so that no joint moves more than `max_step`, then clamped into the limits.
//! Singularity-robust damping: `λ² = λ_max² (1 − (σ/σ₀)²)` when the smallest singular value
//! `σ` of `J_w` falls below `σ₀`, else a tiny floor (so away from singularities the step is the
//! exact pseudo-inverse step and the null-space term does not leak into the task).
//!
//! Unreachable targets are reported, not chased: a target farther from the shoulder than the
//! arm's reach returns [`IkStatus::Unreachable`] before iterating, and a solve whose error stops
//! improving (local minimum, joint limits) returns it after `stall_iters` iterations with the
//! best joint vector found.
use nalgebra::{SMatrix, SVector, Vector3};

use crate::kinematics::{Jacobian, Kinematics};
use crate::limits::{ArmLimits, ARM_DOF, PANDA_HOME};
use crate::pose::{rot_error, Pose};

/// IK parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkConfig {
    /// Iteration budget of one [`Ik::solve`] call.
    pub max_iters: usize,
    /// Position tolerance [m].
    pub pos_tol: f64,
    /// Orientation tolerance [rad].
    pub rot_tol: f64,
    /// Weight of orientation error against position error [m/rad].
    pub rot_weight: f64,
    /// Maximum damping λ.
    pub lambda_max: f64,
    /// Smallest singular value of the weighted Jacobian below which damping ramps in.
    pub sigma_threshold: f64,
    /// Largest joint change per iteration [rad].
    pub max_step: f64,
    /// Gain of the rest-posture null-space term per iteration.
    pub nullspace_gain: f64,
    /// The solution stays this far inside the joint limits [rad].
    pub limit_margin: f64,
    /// Iterations without a 1 % improvement after which the target is declared unreachable.
    pub stall_iters: usize,
    /// Centre of the reachable sphere (the shoulder) in the world frame [m].
    pub reach_center: [f64; 3],
    /// Radius of the reachable sphere [m] (an upper bound: a target outside is unreachable).
    pub reach_radius: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            max_iters: 100,
            pos_tol: 1e-4,
            rot_tol: 1e-3,
            rot_weight: 0.3,
            lambda_max: 0.05,
            sigma_threshold: 0.04,
            max_step: 0.2,
            nullspace_gain: 0.05,
            limit_margin: 1e-4,
            stall_iters: 15,
            // Panda: joint-2 axis height; 0.855 m published reach + 0.1034 m TCP, rounded up.
            reach_center: [0.0, 0.0, 0.333],
            reach_radius: 1.0,
        }
    }
}

/// Why a target is unreachable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnreachableReason {
    /// Outside the reachable sphere; no iteration was run.
    OutOfReach,
    /// The error stopped improving above tolerance (joint limits or a local minimum).
    Stalled,
}

/// Outcome of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IkStatus {
    /// Within `pos_tol` and `rot_tol`.
    Converged,
    /// Iteration budget exhausted while still improving (normal when tracking with a small
    /// per-tick budget).
    Progressing,
    /// The target cannot be reached; `q_out` holds the best joint vector found.
    Unreachable(UnreachableReason),
}

/// Result of [`Ik::solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[must_use]
pub struct IkReport {
    /// Outcome.
    pub status: IkStatus,
    /// Iterations run.
    pub iterations: usize,
    /// Position error at the returned solution [m].
    pub pos_err: f64,
    /// Orientation error at the returned solution [rad].
    pub rot_err: f64,
}

impl IkReport {
    /// Whether the solve converged.
    pub fn converged(&self) -> bool {
        self.status == IkStatus::Converged
    }
}

/// Invalid IK input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum IkError {
    /// The target pose has a NaN/inf component.
    #[error("IK target is not finite")]
    NonFiniteTarget,
    /// The seed has a NaN/inf component.
    #[error("IK seed q[{0}] is not finite")]
    NonFiniteSeed(usize),
}

/// DLS IK solver with its working buffers (all fixed-size, created once).
///
/// # Example
/// ```rust
/// use corridor_arm::{Ik, IkStatus, Kinematics, PandaDh, UnreachableReason, ARM_DOF, PANDA_HOME};
///
/// let mut kin = PandaDh::default();
/// let mut ik = Ik::panda(); // buffers sized once; `solve` allocates nothing
/// // 5 cm below home, same orientation.
/// let mut target = kin.ee_pose(&PANDA_HOME);
/// target.pos.z -= 0.05;
/// let mut q = [0.0; ARM_DOF];
/// let report = ik.solve(&mut kin, &target, &PANDA_HOME, &mut q)?;
/// assert!(report.converged(), "{report:?}");
/// assert!((kin.ee_pose(&q).pos - target.pos).norm() < 1e-4);
/// assert!(ik.limits().contains(&q, 0.0));
///
/// // A target out of reach is reported before any iteration.
/// target.pos.x += 2.0;
/// let report = ik.solve(&mut kin, &target, &PANDA_HOME, &mut q)?;
/// assert_eq!(report.status, IkStatus::Unreachable(UnreachableReason::OutOfReach));
/// assert_eq!(report.iterations, 0);
/// # Ok::<(), corridor_arm::IkError>(())
/// ```
#[derive(Debug, Clone)]
pub struct Ik {
    /// Parameters.
    pub config: IkConfig,
    limits: ArmLimits,
    rest: [f64; ARM_DOF],
    jac: Jacobian,
}

type V6 = SVector<f64, 6>;
type V7 = SVector<f64, ARM_DOF>;
type M6 = SMatrix<f64, 6, 6>;

impl Ik {
    /// Solver for an arm with `limits`, pulled toward `rest` in the null space.
    pub fn new(config: IkConfig, limits: ArmLimits, rest: [f64; ARM_DOF]) -> Self {
        Self { config, limits, rest, jac: Jacobian::zeros() }
    }

    /// Solver for the bundled Panda with default parameters.
    pub fn panda() -> Self {
        Self::new(IkConfig::default(), ArmLimits::panda(), PANDA_HOME)
    }

    /// The limits the solution respects.
    pub fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    /// Solves for `target` starting from `seed` with the configured iteration budget; the
    /// solution (or the best joint vector found) is written to `q_out`. Allocates nothing.
    pub fn solve<K: Kinematics + ?Sized>(
        &mut self,
        kin: &mut K,
        target: &Pose,
        seed: &[f64; ARM_DOF],
        q_out: &mut [f64; ARM_DOF],
    ) -> Result<IkReport, IkError> {
        let budget = self.config.max_iters;
        self.solve_with_budget(kin, target, seed, q_out, budget)
    }

    /// [`Ik::solve`] with an explicit iteration budget (e.g. 1–3 per control tick).
    pub fn solve_with_budget<K: Kinematics + ?Sized>(
        &mut self,
        kin: &mut K,
        target: &Pose,
        seed: &[f64; ARM_DOF],
        q_out: &mut [f64; ARM_DOF],
        max_iters: usize,
    ) -> Result<IkReport, IkError> {
        if !target.is_finite() {
            return Err(IkError::NonFiniteTarget);
        }
        if let Some(i) = seed.iter().position(|v| !v.is_finite()) {
            return Err(IkError::NonFiniteSeed(i));
        }
        let c = self.config;
        let mut q = *seed;
        self.limits.clamp(&mut q, c.limit_margin);

        let center = Vector3::new(c.reach_center[0], c.reach_center[1], c.reach_center[2]);
        if (target.pos - center).norm() > c.reach_radius {
            let pose = kin.ee_pose(&q);
            *q_out = q;
            return Ok(IkReport {
                status: IkStatus::Unreachable(UnreachableReason::OutOfReach),
                iterations: 0,
                pos_err: (target.pos - pose.pos).norm(),
                rot_err: rot_error(&target.rot, &pose.rot).norm(),
            });
        }

        let mut best = (f64::INFINITY, 0.0, 0.0); // (cost, pos_err, rot_err)
        let mut best_q = q;
        let mut since_improvement = 0usize;
        let mut iterations = 0usize;
        loop {
            let pose = kin.ee_pose_and_jacobian(&q, &mut self.jac);
            let e_p = target.pos - pose.pos;
            let e_r = rot_error(&target.rot, &pose.rot);
            let (pe, re) = (e_p.norm(), e_r.norm());
            let cost = (pe * pe + (c.rot_weight * re).powi(2)).sqrt();
            if cost < best.0 {
                if cost < best.0 * 0.99 {
                    since_improvement = 0;
                } else {
                    since_improvement += 1;
                }
                best = (cost, pe, re);
                best_q = q;
            } else {
                since_improvement += 1;
            }
            if pe <= c.pos_tol && re <= c.rot_tol {
                *q_out = q;
                return Ok(IkReport { status: IkStatus::Converged, iterations, pos_err: pe, rot_err: re });
            }
            if since_improvement >= c.stall_iters {
                *q_out = best_q;
                return Ok(IkReport {
                    status: IkStatus::Unreachable(UnreachableReason::Stalled),
                    iterations,
                    pos_err: best.1,
                    rot_err: best.2,
                });
            }
            if iterations >= max_iters {
                *q_out = best_q;
                return Ok(IkReport {
                    status: IkStatus::Progressing,
                    iterations,
                    pos_err: best.1,
                    rot_err: best.2,
                });
            }
            let e = V6::new(e_p.x, e_p.y, e_p.z, c.rot_weight * e_r.x, c.rot_weight * e_r.y, c.rot_weight * e_r.z);
            let dq = self.step(&q, &e);
            for i in 0..ARM_DOF {
                q[i] += dq[i];
            }
            self.limits.clamp(&mut q, c.limit_margin);
            iterations += 1;
        }
    }

    /// One DLS step with the active set of limit-pinned joints removed.
    fn step(&self, q: &[f64; ARM_DOF], e: &V6) -> V7 {
        let c = &self.config;
        let mut jw = self.jac;
        for r in 3..6 {
            for col in 0..ARM_DOF {
                jw[(r, col)] *= c.rot_weight;
            }
        }
        let mut pinned = [false; ARM_DOF];
        let mut dq = V7::zeros();
        for _pass in 0..3 {
            let mut jm = jw;
            for (col, &p) in pinned.iter().enumerate() {
                if p {
                    jm.column_mut(col).fill(0.0);
                }
            }
            let jjt: M6 = jm * jm.transpose();
            // Smallest singular value of the weighted Jacobian.
            let sigma_min = jjt.symmetric_eigenvalues().min().max(0.0).sqrt();
            let mut lambda2 = 1e-9;
            if sigma_min < c.sigma_threshold {
                let r = sigma_min / c.sigma_threshold;
                lambda2 += c.lambda_max * c.lambda_max * (1.0 - r * r);
            }
            let mut a = jjt;
            for i in 0..6 {
                a[(i, i)] += lambda2;
            }
            let Some(chol) = a.cholesky() else {
                return V7::zeros();
            };
            dq = jm.transpose() * chol.solve(e);
            // Rest posture in the damped null space.
            let mut z = V7::zeros();
            for i in 0..ARM_DOF {
                if !pinned[i] {
                    z[i] = c.nullspace_gain * (self.rest[i] - q[i]);
                }
            }
            // Projected with an (almost) undamped pseudo-inverse so that it does not leak into
            // the task when the singularity damping is active.
            let mut a0 = jjt;
            for i in 0..6 {
                a0[(i, i)] += 1e-9;
            }
            if let Some(chol0) = a0.cholesky() {
                dq += z - jm.transpose() * chol0.solve(&(jm * z));
            }
            for i in 0..ARM_DOF {
                if pinned[i] {
                    dq[i] = 0.0;
                }
            }
            let mut changed = false;
            for i in 0..ARM_DOF {
                let at_min = q[i] <= self.limits.q_min[i] + c.limit_margin + 1e-9 && dq[i] < 0.0;
                let at_max = q[i] >= self.limits.q_max[i] - c.limit_margin - 1e-9 && dq[i] > 0.0;
                if !pinned[i] && (at_min || at_max) {
                    pinned[i] = true;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        let m = dq.amax();
        if m > c.max_step {
            dq *= c.max_step / m;
        }
        dq
    }
}
