//! [`FrankaArm`]: a Franka behind [`corridor_arm::Robot`], the robot's state packets as the
//! clock.
use corridor_arm::{check_gripper, check_joint_targets, ArmLimits, ArmState, CommandError, Kinematics, PandaDh, Pose, Robot, ARM_DOF};

use crate::error::FrankaError;
use crate::gripper::GripperWorker;
use crate::robot::{Config, FrankaRobot, LoopStats};
use crate::stream::{StreamCheck, StreamExcess, StreamPeaks, StreamState};
use crate::wire::{CollisionBehavior, RobotMode, RobotState, DEFAULT_JOINT_IMPEDANCE};

/// libfranka's examples' home posture for the FR3 and the Panda.
pub const FRANKA_HOME: [f64; ARM_DOF] =
    [0.0, -core::f64::consts::FRAC_PI_4, 0.0, -3.0 * core::f64::consts::FRAC_PI_4, 0.0, core::f64::consts::FRAC_PI_2, core::f64::consts::FRAC_PI_4];

/// What [`FrankaArm::connect`] sends before the motion starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmConfig {
    /// Timeouts and port.
    pub robot: Config,
    /// Collision thresholds (`None`: leave the robot's).
    pub collision: Option<CollisionBehavior>,
    /// Joint stiffness [N m/rad] (`None`: leave the robot's).
    pub joint_impedance: Option<[f64; ARM_DOF]>,
    /// The arm's limits that commands are checked against.
    pub limits: ArmLimits,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            robot: Config::default(),
            collision: Some(CollisionBehavior::default()),
            joint_impedance: Some(DEFAULT_JOINT_IMPEDANCE),
            limits: ArmLimits::fr3(),
        }
    }
}

/// A Franka arm driven through [`Robot`].
///
/// The robot's packets are the clock: [`Robot::step`] answers the state the executor just
/// read with the targets written since (one 371-byte command, within the cycle), then waits
/// for the robot's next state. Cycles the robot ran without a command from us are counted
/// ([`FrankaArm::stats`]).
///
/// An error (a reflex or the user stop reported in the state, the link lost) is kept as
/// [`FrankaArm::fault`]: from then on [`Robot::write_joint_targets`] refuses with
/// [`CommandError::Refused`], nothing is sent, and `step` keeps reading states while the link
/// lives. Nothing recovers on its own: [`FrankaArm::recover`] is the operator's call.
///
/// Joint-position commands go to the robot as written: nothing here filters or rate-limits
/// them (libfranka's client-side low-pass filter and rate limiter are not reproduced), so the
/// executor must send a stream inside the robot's velocity, acceleration and jerk limits.
/// Each command is checked against them on the way out ([`FrankaArm::stream_excess`]).
///
/// The gripper's commands block for the whole finger motion, which has no place in a 1 ms
/// cycle: with a [`GripperWorker`] attached ([`FrankaArm::attach_gripper`]),
/// [`Robot::write_gripper`] hands the command to the worker's thread and [`Robot::read`]
/// reports the width it last measured, both lock-free; without one the command is only
/// recorded.
#[derive(Debug)]
pub struct FrankaArm {
    robot: FrankaRobot,
    cfg: ArmConfig,
    target: [f64; ARM_DOF],
    gripper_cmd: f64,
    out: ArmState,
    fault: Option<FrankaError>,
    link_lost: bool,
    check: StreamCheck,
    gripper: Option<GripperWorker>,
}

impl FrankaArm {
    /// Connects to the robot at `host`, sends the collision and impedance settings, and starts
    /// the joint-position motion holding the current position. A robot already in an error
    /// state is refused ([`FrankaError::Faulted`]): clear it first (the robot's Desk, or
    /// [`FrankaRobot::automatic_error_recovery`]). The motion runs from here on: every cycle
    /// needs an answer ([`Robot::step`]); see [`FrankaArm::connect_idle`] for a caller with
    /// set-up work left.
    pub fn connect(host: &str, cfg: ArmConfig) -> Result<Self, FrankaError> {
        let mut me = Self::connect_idle(host, cfg)?;
        me.start_motion()?;
        Ok(me)
    }

    /// [`FrankaArm::connect`] without starting the motion: the robot streams its state and
    /// [`Robot::step`] only reads it until [`FrankaArm::start_motion`]. A running motion needs
    /// a command every cycle (a Franka stops it after a few dozen missed ones), so a process
    /// that still has set-up to do (services, threads, scenes) connects idle and starts the
    /// motion last.
    pub fn connect_idle(host: &str, cfg: ArmConfig) -> Result<Self, FrankaError> {
        let robot = FrankaRobot::connect(host, cfg.robot)?;
        let mut me = Self {
            robot,
            cfg,
            target: [0.0; ARM_DOF],
            gripper_cmd: -1.0,
            out: ArmState::default(),
            fault: None,
            link_lost: false,
            check: StreamCheck::new(cfg.limits),
            gripper: None,
        };
        me.ensure_not_faulted()?;
        if let Some(c) = &cfg.collision {
            me.robot.set_collision_behavior(c)?;
        }
        if let Some(k) = &cfg.joint_impedance {
            me.robot.set_joint_impedance(k)?;
        }
        // Until a motion starts, the command in force is the robot's own.
        me.target = me.robot.state().q_d;
        me.update();
        Ok(me)
    }

    /// Starts the joint-position motion holding the robot's desired position (its start-pose
    /// check). From here on every cycle needs an answer ([`Robot::step`]).
    pub fn start_motion(&mut self) -> Result<(), FrankaError> {
        if self.fault.is_some() {
            return Err(FrankaError::Usage("the Franka stopped with an error (FrankaArm::fault); recover explicitly"));
        }
        self.start()
    }

    /// The joint-position motion is running (started and not ended or aborted).
    pub fn in_motion(&self) -> bool {
        self.robot.in_motion()
    }

    fn ensure_not_faulted(&self) -> Result<(), FrankaError> {
        let s = self.robot.state();
        if matches!(s.robot_mode, RobotMode::Reflex | RobotMode::UserStopped | RobotMode::Other) || !s.errors.is_empty() {
            return Err(FrankaError::Faulted { robot_mode: s.robot_mode, errors: s.errors });
        }
        Ok(())
    }

    fn start(&mut self) -> Result<(), FrankaError> {
        let s = self.robot.start_joint_position_motion()?;
        // The first command must be the robot's desired position (its start-pose check).
        self.target = s.q_d;
        self.check.start(&s.q_d, s.message_id);
        self.update();
        Ok(())
    }

    fn update(&mut self) {
        let width = self.gripper.as_ref().map_or(self.out.gripper_width, GripperWorker::width);
        self.out = to_arm_state(self.robot.state(), &self.target, self.gripper_cmd, width);
    }

    /// Drives the gripper from now on through [`Robot::write_gripper`] (the worker's current
    /// command becomes the arm's).
    pub fn attach_gripper(&mut self, worker: GripperWorker) {
        worker.command(self.gripper_cmd);
        self.out.gripper_width = worker.width();
        self.gripper = Some(worker);
    }

    /// The attached gripper worker, if any.
    pub fn gripper(&self) -> Option<&GripperWorker> {
        self.gripper.as_ref()
    }

    /// One cycle: answer the current state with the target, then wait for the next state.
    /// Allocates nothing unless it fails.
    pub fn try_step(&mut self) -> Result<(), FrankaError> {
        if self.fault.is_some() {
            if self.link_lost {
                return Err(FrankaError::Usage("the link to the robot is lost: reconnect"));
            }
            // Faulted but connected: the robot is still the clock.
            let r = self.robot.read_state().map(|_| ());
            self.update();
            return r;
        }
        if !self.robot.in_motion() {
            // Connected idle: nothing to answer.
            let r = self.robot.read_state().map(|_| ());
            self.update();
            return r;
        }
        self.check.push(&self.target, self.robot.state().message_id);
        let r = self.robot.send_joint_command(&self.target, false).and_then(|()| self.robot.read_state().map(|_| ()));
        self.update();
        r
    }

    /// Commands of the current motion that a real robot's joint-position checks would have
    /// refused (position, velocity, acceleration, jerk; see [`StreamCheck`]). Counted, not
    /// blocked: franky-sim does not check, and a real robot stops with a reflex.
    pub fn stream_excess(&self) -> StreamExcess {
        self.check.excess
    }

    /// The command stream's peak velocity, acceleration and jerk in the current motion, as
    /// fractions of the limits.
    pub fn stream_peaks(&self) -> StreamPeaks {
        self.check.peaks
    }

    /// When the newest state arrived more than `max_age` ago (work between cycles took longer
    /// than one), read the robot's current one instead of answering a cycle that is gone (its
    /// command would come too late); the cycles in between were the robot's to extrapolate
    /// ([`FrankaArm::uncommanded_cycles`]). Returns whether it read. A failure is kept as the
    /// arm's fault, as in [`Robot::step`].
    pub fn skip_stale(&mut self, max_age: std::time::Duration) -> bool {
        if self.fault.is_some() || !self.robot.in_motion() || self.robot.state_age() <= max_age {
            return false;
        }
        let r = self.robot.read_state().map(|_| ());
        self.update();
        if let Err(e) = r {
            self.keep_fault(e);
        }
        true
    }

    fn keep_fault(&mut self, e: FrankaError) {
        if self.fault.is_none() {
            self.link_lost = e.is_connection_lost();
            tracing::error!(error = %e, "Franka arm stopped");
            self.fault = Some(e);
        }
    }

    /// Cycles the robot ran without a command since the last one we sent, up to the newest
    /// state (which the next command answers): it extrapolated those ([`StreamCheck`]).
    pub fn uncommanded_cycles(&self) -> u64 {
        self.robot.state().message_id.saturating_sub(self.check.last_id()).saturating_sub(1)
    }

    /// The command stream as the robot continues it after `cycles` cycles without a command
    /// (its constant-acceleration extrapolation of our last command): where a path that
    /// resumes must start. Allocates nothing.
    pub fn command_continued(&self, cycles: u64) -> StreamState {
        self.check.continued(cycles)
    }

    /// The error that stopped the arm, if any.
    pub fn fault(&self) -> Option<&FrankaError> {
        self.fault.as_ref()
    }

    /// Counters of the exchange (states, missed cycles, commands).
    pub fn stats(&self) -> LoopStats {
        self.robot.stats()
    }

    /// How long after the newest state's arrival the last command left (this side's share of
    /// the cycle).
    pub fn last_latency(&self) -> std::time::Duration {
        self.robot.last_latency()
    }

    /// The newest raw robot state.
    pub fn robot_state(&self) -> &RobotState {
        self.robot.state()
    }

    /// The underlying connection (setters, raw motion calls).
    pub fn robot_mut(&mut self) -> &mut FrankaRobot {
        &mut self.robot
    }

    /// Clears a reflex and starts a new motion at the current position: AutomaticErrorRecovery
    /// (the cause must be gone, a user stop released), then Move. The operator's call; never
    /// made by this crate on its own.
    pub fn recover(&mut self) -> Result<(), FrankaError> {
        if self.link_lost {
            return Err(FrankaError::Usage("the link to the robot is lost: reconnect"));
        }
        if self.robot.in_motion() {
            self.robot.stop_motion()?;
        }
        self.robot.automatic_error_recovery()?;
        self.robot.read_state()?;
        self.ensure_not_faulted()?;
        self.start()?;
        self.fault = None;
        Ok(())
    }

    /// Ends the motion holding the current target (`motion_generation_finished`), leaving the
    /// robot idle. Call it with the trajectory at rest.
    pub fn finish(&mut self) -> Result<(), FrankaError> {
        if self.fault.is_some() || !self.robot.in_motion() {
            return Ok(());
        }
        self.robot.finish_motion(&self.target)
    }
}

impl Drop for FrankaArm {
    fn drop(&mut self) {
        if self.fault.is_none() && self.robot.in_motion() {
            if let Err(e) = self.robot.finish_motion(&self.target) {
                tracing::warn!(error = %e, "ending the Franka motion on drop");
            }
        }
    }
}

/// The [`ArmState`] of a robot state: time from the robot's millisecond counter, the EE pose
/// from `O_T_EE` (the robot's own kinematics).
fn to_arm_state(s: &RobotState, target: &[f64; ARM_DOF], gripper_cmd: f64, gripper_width: f64) -> ArmState {
    let t = &s.o_t_ee;
    // Column-major 4×4 to a row-major 3×3.
    let rot = [t[0], t[4], t[8], t[1], t[5], t[9], t[2], t[6], t[10]];
    ArmState {
        time: s.message_id as f64 * 1e-3,
        q: s.q,
        qd: s.dq,
        q_cmd: *target,
        gripper_cmd,
        gripper_width,
        ee: Pose::from_pos_mat(&[t[12], t[13], t[14]], &rot),
    }
}

impl Robot for FrankaArm {
    fn timestep(&self) -> f64 {
        0.001
    }
    fn limits(&self) -> &ArmLimits {
        &self.cfg.limits
    }
    fn home(&self) -> [f64; ARM_DOF] {
        FRANKA_HOME
    }
    fn read(&self, out: &mut ArmState) {
        *out = self.out;
    }
    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        if self.fault.is_some() {
            return Err(CommandError::Refused("the Franka stopped with an error (FrankaArm::fault); recover explicitly"));
        }
        self.target = check_joint_targets(q, &self.cfg.limits)?;
        self.out.q_cmd = self.target;
        Ok(())
    }
    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        self.gripper_cmd = check_gripper(cmd)?;
        self.out.gripper_cmd = self.gripper_cmd;
        if let Some(g) = &self.gripper {
            g.command(self.gripper_cmd);
        }
        Ok(())
    }
    fn step(&mut self) {
        if let Err(e) = self.try_step() {
            self.keep_fault(e);
        }
    }
    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        // The FR3 and the Panda share their DH parameters up to the flange; the TCP here is
        // the Franka Hand's (0.1034 m), as the robot's default `F_T_EE`.
        Box::new(PandaDh::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use corridor_arm::pose::rot_error;

    #[test]
    fn the_home_posture_is_inside_the_fr3_limits() {
        assert!(ArmLimits::fr3().contains(&FRANKA_HOME, 0.0));
        assert!(ArmLimits::panda().contains(&FRANKA_HOME, 0.0));
    }

    #[test]
    fn the_ee_pose_is_o_t_ee_read_column_major() {
        let mut kin = PandaDh::default();
        let q = [0.3, -0.5, 0.2, -2.0, 0.4, 1.8, 0.1];
        let p = kin.ee_pose(&q);
        let r = p.rot.to_rotation_matrix();
        let mut s = RobotState::default();
        for c in 0..3 {
            for row in 0..3 {
                s.o_t_ee[4 * c + row] = r[(row, c)];
            }
            s.o_t_ee[12 + c] = p.pos[c];
        }
        s.message_id = 1500;
        let a = to_arm_state(&s, &q, -1.0, 0.03);
        assert!((a.ee.pos - p.pos).norm() < 1e-12);
        assert!(rot_error(&a.ee.rot, &p.rot).norm() < 1e-9);
        assert_eq!(a.time, 1.5);
        assert_eq!((a.q_cmd, a.gripper_width), (q, 0.03));
    }
}
