//! Joint-space time-parameterization with `rsruckig` (const-generic DoF, no heap on the update
//! path). Every command the loop sends to the plant comes out of here, so position, velocity,
//! acceleration and jerk are continuous and within the arm's limits by construction, at chunk
//! switches and during fallback alike.

use rsruckig::prelude::*;
use corridor_arm::{ArmLimits, ARM_DOF};

/// Ruckig error handler that propagates nothing: failures come back as [`RuckigResult`]
/// codes (mapped to [`MotionError`]) instead of `Err(String)`. Note that rsruckig formats its
/// message before calling the handler, so an error path does allocate; the loop only hands it
/// validated, in-limit targets, and the no-allocation test covers every path it takes.
#[derive(Debug, Default, Clone, Copy)]
pub struct CodesOnly;

impl RuckigErrorHandler for CodesOnly {
    fn handle_validation_error(_message: &str) -> Result<(), RuckigError> {
        Ok(())
    }
    fn handle_calculator_error(_message: &str) -> Result<(), RuckigError> {
        Ok(())
    }
}

/// Why a motion update failed (each Ruckig error code mapped, none transmuted).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MotionError {
    /// Invalid input (limits, states).
    #[error("ruckig: invalid input")]
    InvalidInput,
    /// Duration exceeds numerical limits.
    #[error("ruckig: trajectory duration out of range")]
    Duration,
    /// No profile within the position limits.
    #[error("ruckig: position limits cannot be respected")]
    PositionLimits,
    /// Zero limits conflict.
    #[error("ruckig: zero limits")]
    ZeroLimits,
    /// Step 1 / step 2 calculation failed.
    #[error("ruckig: calculation failed")]
    Calculation,
    /// Unclassified.
    #[error("ruckig: unclassified error")]
    Other,
}

fn map(r: RuckigResult) -> Result<bool, MotionError> {
    match r {
        RuckigResult::Working => Ok(false),
        RuckigResult::Finished => Ok(true),
        RuckigResult::ErrorInvalidInput => Err(MotionError::InvalidInput),
        RuckigResult::ErrorTrajectoryDuration => Err(MotionError::Duration),
        RuckigResult::ErrorPositionalLimits => Err(MotionError::PositionLimits),
        RuckigResult::ErrorZeroLimits => Err(MotionError::ZeroLimits),
        RuckigResult::ErrorExecutionTimeCalculation | RuckigResult::ErrorSynchronizationCalculation => Err(MotionError::Calculation),
        _ => Err(MotionError::Other),
    }
}

/// The commanded joint state after an update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointState {
    /// Position (rad).
    pub q: [f64; ARM_DOF],
    /// Velocity (rad/s).
    pub qd: [f64; ARM_DOF],
    /// Acceleration (rad/s²).
    pub qdd: [f64; ARM_DOF],
    /// Jerk (rad/s³).
    pub qddd: [f64; ARM_DOF],
}

/// The joint-space motion generator: tracks one target at a time (a waypoint with a target
/// velocity and an arrival time), or brakes to rest.
pub struct Motion {
    otg: Ruckig<ARM_DOF, CodesOnly>,
    input: InputParameter<ARM_DOF>,
    min_position: DataArrayOrVec<f64, ARM_DOF>,
    max_position: DataArrayOrVec<f64, ARM_DOF>,
    output: OutputParameter<ARM_DOF>,
    state: JointState,
    finished: bool,
    /// Fraction of the arm's velocity/acceleration/jerk limits used (safety margin).
    pub limit_scale: f64,
}

impl core::fmt::Debug for Motion {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Motion").field("state", &self.state).field("finished", &self.finished).finish()
    }
}

impl Motion {
    /// A generator with period `dt` (s) and the arm's limits scaled by `limit_scale` (0, 1].
    pub fn new(dt: f64, limits: &ArmLimits, limit_scale: f64, q0: &[f64; ARM_DOF]) -> Self {
        let mut input = InputParameter::new(None);
        for i in 0..ARM_DOF {
            input.max_velocity[i] = limits.qd_max[i] * limit_scale;
            input.max_acceleration[i] = limits.qdd_max[i] * limit_scale;
            input.max_jerk[i] = limits.qddd_max[i] * limit_scale;
        }
        let mut minp = input.current_position.clone();
        let mut maxp = input.current_position.clone();
        for i in 0..ARM_DOF {
            minp[i] = limits.q_min[i];
            maxp[i] = limits.q_max[i];
        }
        input.min_position = Some(minp.clone());
        input.max_position = Some(maxp.clone());
        let mut m = Self { otg: Ruckig::new(None, dt), input, min_position: minp, max_position: maxp, output: OutputParameter::new(None), state: JointState::default(), finished: true, limit_scale };
        m.reset(q0);
        m
    }

    /// Forget all motion: at rest at `q`.
    pub fn reset(&mut self, q: &[f64; ARM_DOF]) {
        for i in 0..ARM_DOF {
            self.input.current_position[i] = q[i];
            self.input.current_velocity[i] = 0.0;
            self.input.current_acceleration[i] = 0.0;
            self.input.target_position[i] = q[i];
            self.input.target_velocity[i] = 0.0;
            self.input.target_acceleration[i] = 0.0;
        }
        self.position_mode();
        self.input.minimum_duration = None;
        self.otg.reset();
        self.state = JointState { q: *q, ..JointState::default() };
        self.finished = true;
    }

    /// Track `q` with velocity `qd` at arrival, arriving no earlier than `min_duration` s from
    /// now (Ruckig extends it when the limits need more). Target velocities are clipped to the
    /// velocity limits and to what the arm can still brake from before the joint limit it
    /// moves toward.
    pub fn track(&mut self, q: &[f64; ARM_DOF], qd: &[f64; ARM_DOF], min_duration: f64) {
        self.position_mode();
        for i in 0..ARM_DOF {
            let vmax = self.input.max_velocity[i] * 0.95;
            self.input.target_position[i] = q[i];
            // Within the braking room left before the joint limit it moves toward: a target
            // velocity the arm cannot brake from before the limit makes a position-limited
            // Ruckig problem infeasible (a motion error, which latched the executor near the
            // limits). Half the acceleration limit, since the jerk limit lengthens the brake.
            let room = if qd[i] > 0.0 { self.max_position[i] - q[i] } else { q[i] - self.min_position[i] };
            let v_room = (self.input.max_acceleration[i] * room.max(0.0)).sqrt();
            let v = vmax.min(v_room);
            self.input.target_velocity[i] = qd[i].clamp(-v, v);
            self.input.target_acceleration[i] = 0.0;
        }
        self.input.minimum_duration = if min_duration > 0.0 { Some(min_duration) } else { None };
    }

    fn position_mode(&mut self) {
        self.input.control_interface = ControlInterface::Position;
        self.input.synchronization = Synchronization::Time;
        // Copies into the existing stack arrays: no allocation.
        if let Some(p) = self.input.min_position.as_mut() {
            p.clone_from(&self.min_position);
        } else {
            self.input.min_position = Some(self.min_position.clone());
        }
        if let Some(p) = self.input.max_position.as_mut() {
            p.clone_from(&self.max_position);
        } else {
            self.input.max_position = Some(self.max_position.clone());
        }
    }

    /// Brake to rest as fast as the acceleration and jerk limits allow, each joint on its own
    /// time-optimal profile. Not time-synchronized and without position limits: rsruckig
    /// 3.0.1's synchronized velocity-interface profiles can exceed the jerk limit on the
    /// joints that do not set the duration (found by `tests/ruckig_oracle.rs` against the
    /// official Ruckig), and its position-limited variant still synchronizes; the unsynchronized
    /// brake matches the official Ruckig. A brake from within the limits travels a few
    /// hundredths of a radian.
    pub fn brake(&mut self) {
        self.input.control_interface = ControlInterface::Velocity;
        self.input.synchronization = Synchronization::None;
        self.input.min_position = None;
        self.input.max_position = None;
        for i in 0..ARM_DOF {
            self.input.target_velocity[i] = 0.0;
            self.input.target_acceleration[i] = 0.0;
        }
        self.input.minimum_duration = None;
    }

    /// Advance one period; returns the new commanded state.
    pub fn update(&mut self) -> Result<&JointState, MotionError> {
        let r = self.otg.update(&self.input, &mut self.output).map_err(|_| MotionError::Other)?;
        self.finished = map(r)?;
        for i in 0..ARM_DOF {
            self.state.q[i] = self.output.new_position[i];
            self.state.qd[i] = self.output.new_velocity[i];
            self.state.qdd[i] = self.output.new_acceleration[i];
            self.state.qddd[i] = self.output.new_jerk[i];
        }
        self.output.pass_to_input(&mut self.input);
        Ok(&self.state)
    }

    /// Last commanded state.
    pub fn state(&self) -> &JointState {
        &self.state
    }

    /// The current target was reached (or the brake finished).
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// All joint speeds below `eps` rad/s and accelerations below `eps` rad/s².
    pub fn at_rest(&self, eps: f64) -> bool {
        self.state.qd.iter().all(|v| v.abs() < eps) && self.state.qdd.iter().all(|a| a.abs() < eps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fast_waypoint_next_to_a_joint_limit_is_tracked_without_a_motion_error() {
        let limits = ArmLimits::panda();
        let mut q0 = limits.mid();
        q0[0] = limits.q_max[0] - 0.1;
        let mut m = Motion::new(0.001, &limits, 0.9, &q0);
        let mut q = q0;
        q[0] = limits.q_max[0] - 0.005;
        let qd = [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        // Unclipped, this target cannot be met: braking from 2 rad/s needs v²/2a ≈ 0.15 rad,
        // 5 mrad are left.
        assert!(qd[0] * qd[0] / (2.0 * limits.qdd_max[0]) > 10.0 * (limits.q_max[0] - q[0]));
        // As the executor tracks a chunk: a waypoint each step (50 ms), the last one at rest.
        m.track(&q, &qd, 0.05);
        for tick in 0..50 {
            let s = m.update().unwrap_or_else(|e| panic!("tick {tick}: {e:?}"));
            assert!(s.q[0] <= limits.q_max[0] + 1e-9, "tick {tick}: beyond the limit");
        }
        let mut last = q;
        last[0] = limits.q_max[0] - 0.002;
        m.track(&last, &[0.0; ARM_DOF], 0.05);
        for tick in 50..1000 {
            let s = m.update().unwrap_or_else(|e| panic!("tick {tick}: {e:?}"));
            assert!(s.q[0] <= limits.q_max[0] + 1e-9, "tick {tick}: beyond the limit");
        }
        assert!((m.state().q[0] - last[0]).abs() < 1e-6, "reached the last waypoint");
    }
}
