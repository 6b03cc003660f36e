//! [`KinematicArm`]: a physics-free Panda (analytic kinematics, first-order velocity-limited
//! joint tracking, a rate-limited gripper). Fast and deterministic: what the executor's own
//! tests drive, and the arm part of corridor-sim's kinematic plant.
use crate::error::CommandError;
use crate::kinematics::{Kinematics, PandaDh};
use crate::limits::{ArmLimits, ARM_DOF, PANDA_HOME};
use crate::pose::Pose;
use crate::robot::{check_gripper, check_joint_targets, ArmState, Robot};

/// Finger travel [m] (per finger; the Panda hand's 4 cm).
pub const FINGER_OPEN: f64 = 0.04;
/// Finger speed [m/s].
const FINGER_SPEED: f64 = 0.2;

/// The mock arm.
///
/// # Example
/// Closing the gripper on a 4 cm object:
/// ```rust
/// use corridor_arm::{ArmState, KinematicArm, Robot};
///
/// let mut arm = KinematicArm::new(0.001);
/// arm.set_finger_stop(0.02); // half the object's width: the fingers stop there
/// arm.write_gripper(1.0)?; // close
/// for _ in 0..300 {
///     arm.step();
/// }
/// assert!((arm.finger_opening() - 0.02).abs() < 1e-12);
/// let mut s = ArmState::default();
/// arm.read(&mut s);
/// assert!((s.gripper_width - 0.04).abs() < 1e-12 && s.gripper_cmd == 1.0);
/// # Ok::<(), corridor_arm::CommandError>(())
/// ```
#[derive(Debug, Clone)]
pub struct KinematicArm {
    dt: f64,
    /// Joint tracking time constant [s].
    pub tau: f64,
    limits: ArmLimits,
    kin: PandaDh,
    time: f64,
    q: [f64; ARM_DOF],
    qd: [f64; ARM_DOF],
    q_cmd: [f64; ARM_DOF],
    /// Per-finger opening [m].
    fingers: f64,
    /// Smallest per-finger opening this step (something between the fingers) [m].
    finger_stop: f64,
    gripper_cmd: f64,
    ee: Pose,
}

impl Default for KinematicArm {
    fn default() -> Self {
        Self::new(0.001)
    }
}

impl KinematicArm {
    /// A mock Panda with timestep `dt` [s], at home, gripper open.
    pub fn new(dt: f64) -> Self {
        let kin = PandaDh::default();
        let ee = kin.clone().ee_pose(&PANDA_HOME);
        Self {
            dt,
            tau: 0.01,
            limits: ArmLimits::panda(),
            kin,
            time: 0.0,
            q: PANDA_HOME,
            qd: [0.0; ARM_DOF],
            q_cmd: PANDA_HOME,
            fingers: FINGER_OPEN,
            finger_stop: 0.0,
            gripper_cmd: -1.0,
            ee,
        }
    }

    /// Puts the arm at rest at `q` (targets = `q`, time 0, gripper open). Invalid postures are
    /// rejected and leave the state untouched.
    pub fn reset(&mut self, q: &[f64; ARM_DOF]) -> Result<(), CommandError> {
        let q = check_joint_targets(q, &self.limits)?;
        self.time = 0.0;
        self.q = q;
        self.qd = [0.0; ARM_DOF];
        self.q_cmd = q;
        self.fingers = FINGER_OPEN;
        self.finger_stop = 0.0;
        self.gripper_cmd = -1.0;
        self.ee = self.kin.ee_pose(&self.q);
        Ok(())
    }

    /// Per-finger opening [m].
    pub fn finger_opening(&self) -> f64 {
        self.fingers
    }

    /// Something of half-width `half` [m] sits between the fingers (they cannot close past
    /// it) until the next call; 0 for nothing.
    pub fn set_finger_stop(&mut self, half: f64) {
        self.finger_stop = half.max(0.0);
    }

    /// The EE pose after the last step.
    pub fn ee(&self) -> &Pose {
        &self.ee
    }
}

impl Robot for KinematicArm {
    fn timestep(&self) -> f64 {
        self.dt
    }

    fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    fn home(&self) -> [f64; ARM_DOF] {
        PANDA_HOME
    }

    fn read(&self, out: &mut ArmState) {
        out.time = self.time;
        out.q = self.q;
        out.qd = self.qd;
        out.q_cmd = self.q_cmd;
        out.gripper_cmd = self.gripper_cmd;
        out.gripper_width = 2.0 * self.fingers;
        out.ee = self.ee;
    }

    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        self.q_cmd = check_joint_targets(q, &self.limits)?;
        Ok(())
    }

    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        self.gripper_cmd = check_gripper(cmd)?;
        Ok(())
    }

    fn step(&mut self) {
        for i in 0..ARM_DOF {
            let v = ((self.q_cmd[i] - self.q[i]) / self.tau).clamp(-self.limits.qd_max[i], self.limits.qd_max[i]);
            self.q[i] += v * self.dt;
            self.qd[i] = v;
        }
        let target = FINGER_OPEN * (1.0 - 0.5 * (self.gripper_cmd + 1.0));
        let step = FINGER_SPEED * self.dt;
        self.fingers = (self.fingers + (target - self.fingers).clamp(-step, step)).max(self.finger_stop).min(FINGER_OPEN);
        self.ee = self.kin.ee_pose(&self.q);
        self.time += self.dt;
    }

    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        Box::new(self.kin.clone())
    }
}
