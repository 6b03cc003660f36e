//! [`Robot`]: the slim interface the executor drives — read the state, command the joints and
//! the gripper, advance one period. Nothing about scenes, objects or episodes: those belong to a
//! simulation (corridor-sim) or to the application around a real arm.
use crate::error::CommandError;
use crate::kinematics::Kinematics;
use crate::limits::{ArmLimits, ARM_DOF};
use crate::pose::Pose;

/// What the executor reads from the arm each tick (a plain `Copy` struct: reading allocates
/// nothing).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// Time [s] of this reading on the robot's own clock (simulation time for a simulator).
    pub time: f64,
    /// Measured joint positions [rad].
    pub q: [f64; ARM_DOF],
    /// Measured joint velocities [rad/s].
    pub qd: [f64; ARM_DOF],
    /// Last accepted joint-position command [rad].
    pub q_cmd: [f64; ARM_DOF],
    /// Last accepted gripper command in [-1, 1] (−1 open, +1 closed).
    pub gripper_cmd: f64,
    /// Measured gripper opening [m] (0 for an arm without a gripper).
    pub gripper_width: f64,
    /// Measured end-effector (TCP) pose in the world frame.
    pub ee: Pose,
}

impl Default for ArmState {
    fn default() -> Self {
        Self { time: 0.0, q: [0.0; ARM_DOF], qd: [0.0; ARM_DOF], q_cmd: [0.0; ARM_DOF], gripper_cmd: -1.0, gripper_width: 0.0, ee: Pose::identity() }
    }
}

/// A 7-joint arm that takes joint-position targets at a fixed period.
///
/// # Hot-path contract
/// Constructors and [`Robot::make_kinematics`] may allocate. [`Robot::read`],
/// [`Robot::write_joint_targets`], [`Robot::write_gripper`] and [`Robot::step`] allocate
/// nothing and take no lock a slower thread holds: the executor calls them from its control
/// tick. A real-arm implementation that talks to a driver thread does so through a lock-free
/// hand-off (see `executor_app/examples/01_own_arm.rs`).
///
/// # Errors leave the state untouched
/// A rejected command (wrong length, NaN/inf, outside the joint limits) returns a
/// [`CommandError`] and changes nothing: the previous command stays in force. Use
/// [`check_joint_targets`] and [`check_gripper`] to validate the same way every arm does.
///
/// # Example
/// Code written against the trait runs on any arm; here on [`KinematicArm`](crate::KinematicArm),
/// the physics-free mock:
/// ```rust
/// use corridor_arm::{ArmState, CommandError, KinematicArm, Robot};
///
/// /// Command `q` and let the arm track it for `seconds`.
/// fn move_to<R: Robot>(arm: &mut R, q: &[f64], seconds: f64) -> Result<ArmState, CommandError> {
///     arm.write_joint_targets(q)?;
///     for _ in 0..(seconds / arm.timestep()).round() as usize {
///         arm.step();
///     }
///     let mut s = ArmState::default();
///     arm.read(&mut s);
///     Ok(s)
/// }
///
/// let mut arm = KinematicArm::new(0.001); // 1 kHz, at home, gripper open
/// let mut q = arm.home();
/// q[0] += 0.01;
/// let s = move_to(&mut arm, &q, 0.1)?;
/// assert!((s.q[0] - q[0]).abs() < 1e-6 && (s.time - 0.1).abs() < 1e-9);
///
/// // A rejected command changes nothing: the previous target stays in force.
/// let mut bad = q;
/// bad[2] = f64::NAN;
/// assert_eq!(arm.write_joint_targets(&bad), Err(CommandError::NonFinite { what: "q", index: 2 }));
/// assert!(arm.write_gripper(1.5).is_err());
/// let mut s = ArmState::default();
/// arm.read(&mut s);
/// assert_eq!((s.q_cmd, s.gripper_cmd), (q, -1.0));
/// # Ok::<(), CommandError>(())
/// ```
pub trait Robot {
    /// Command period [s]: one [`Robot::step`] advances the arm by this much. The executor's
    /// control period must be a whole multiple of it.
    fn timestep(&self) -> f64;
    /// Joint limits of the arm (position, velocity, acceleration, jerk).
    fn limits(&self) -> &ArmLimits;
    /// Home posture.
    fn home(&self) -> [f64; ARM_DOF];
    /// Writes the current state into `out`.
    fn read(&self, out: &mut ArmState);
    /// Sets the joint-position targets (exactly [`ARM_DOF`] finite values within the limits).
    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError>;
    /// Sets the gripper command: a finite value in [-1, 1], −1 open, +1 closed (LIBERO
    /// convention); intermediate values command intermediate openings.
    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError>;
    /// Advances one [`Robot::timestep`]: a simulator integrates; a real arm's driver sends the
    /// command written since the last call (and may wait for its next cycle).
    fn step(&mut self);
    /// Independent kinematics of this arm (for the IK and the commanded pose); may allocate.
    fn make_kinematics(&self) -> Box<dyn Kinematics + Send>;
}

/// Validates a joint-target slice against `limits`: the check every [`Robot`] applies.
pub fn check_joint_targets(q: &[f64], limits: &ArmLimits) -> Result<[f64; ARM_DOF], CommandError> {
    if q.len() != ARM_DOF {
        return Err(CommandError::WrongLength { expected: ARM_DOF, got: q.len() });
    }
    let mut out = [0.0; ARM_DOF];
    for (i, (&v, o)) in q.iter().zip(out.iter_mut()).enumerate() {
        if !v.is_finite() {
            return Err(CommandError::NonFinite { what: "q", index: i });
        }
        // A hair of tolerance for round-off at the limits.
        if v < limits.q_min[i] - 1e-9 || v > limits.q_max[i] + 1e-9 {
            return Err(CommandError::OutOfRange { what: "q", index: i, value: v, min: limits.q_min[i], max: limits.q_max[i] });
        }
        *o = v;
    }
    Ok(out)
}

/// Validates a gripper command (finite, in [-1, 1]).
pub fn check_gripper(cmd: f64) -> Result<f64, CommandError> {
    if !cmd.is_finite() {
        return Err(CommandError::NonFinite { what: "gripper", index: 0 });
    }
    if !(-1.0..=1.0).contains(&cmd) {
        return Err(CommandError::OutOfRange { what: "gripper", index: 0, value: cmd, min: -1.0, max: 1.0 });
    }
    Ok(cmd)
}
