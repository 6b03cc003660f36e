//! A Franka (FR3/Panda, through corridor-franka) as the executor's robot. The robot's state
//! packets are the clock: [`PacedFranka`] is the arm whose `step` waits for the next state,
//! [`RobotClock`] reads the robot's time for [`Process::run_paced`](crate::Process::run_paced).
//! Episodes of a task run on a virtual scene ([`FrankaEpisode`]): the goal is where the task
//! library put it, success is judged from the FK of the measured joints, and the arm is moved
//! to the scene's start posture by a smooth motion of its own ([`move_to`]), since a real arm
//! (and franky-sim) cannot be teleported.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use corridor::Observation;
use corridor_arm::{ArmLimits, ArmState, CommandError, Kinematics, PandaDh, Pose, Robot, ARM_DOF};
use corridor_executor::clock::{monotonic_ns, Clock};
use corridor_executor::runner::{Stop, Supervisor};
use corridor_executor::{Executor, State};
use corridor_franka::FrankaArm;
use corridor_ipc::stats::LatencyHistogram;
use corridor_process::summary::{Percentiles, RobotLink};
use corridor_tasks::{Scene, Task, WorldView};

/// A [`FrankaArm`] whose reported end-effector pose is the FK of the measured joints (the
/// robot's `O_T_EE` is the pose of its *desired* joints, q_d, on franky-sim), and whose time
/// feeds a [`RobotClock`]. Records each cycle's state-in → command-out latency.
#[derive(Debug)]
pub struct PacedFranka {
    arm: FrankaArm,
    kin: PandaDh,
    out: ArmState,
    time_ns: Arc<AtomicU64>,
    latency: LatencyHistogram,
}

impl PacedFranka {
    /// Around a connected arm (its motion started).
    pub fn new(arm: FrankaArm) -> Self {
        let mut me = Self { arm, kin: PandaDh::default(), out: ArmState::default(), time_ns: Arc::new(AtomicU64::new(0)), latency: LatencyHistogram::new() };
        me.refresh();
        me
    }

    /// The clock of this arm's time, offset so that it reads the monotonic clock now (the
    /// executor's time stamps stay in the range of the rest of the process's).
    pub fn clock(&self) -> RobotClock {
        let offset = monotonic_ns().saturating_sub(self.time_ns.load(Ordering::Acquire));
        RobotClock { time_ns: self.time_ns.clone(), offset }
    }

    /// Start the arm's motion (connected idle, [`FrankaArm::connect_idle`]) and answer its
    /// first state with the robot's own desired posture q_d: the executor starts by holding the
    /// measured posture, which differs from the command in force by the joint controller's
    /// tracking error (a step a real robot refuses). Call when every cycle from now on will be
    /// answered, then [`Executor::restart_holding_command`]. An arm already in motion only
    /// gets q_d again.
    pub fn start_motion(&mut self) -> Result<(), MoveToError> {
        if !self.arm.in_motion() {
            self.arm.start_motion().map_err(MoveToError::Start)?;
        }
        let q_d = self.arm.robot_state().q_d;
        self.write_joint_targets(&q_d)?;
        self.step();
        self.refresh();
        Ok(())
    }

    /// The arm.
    pub fn arm(&self) -> &FrankaArm {
        &self.arm
    }

    /// The arm (recovery, setters).
    pub fn arm_mut(&mut self) -> &mut FrankaArm {
        &mut self.arm
    }

    /// The exchange so far, for the run summary.
    pub fn link(&self) -> RobotLink {
        let s = self.arm.stats();
        let e = self.arm.stream_excess();
        RobotLink {
            states: s.states,
            commands: s.commands,
            missed: s.missed,
            command_success_rate: s.success_rate(),
            state_to_command_ns: Percentiles::of(&self.latency),
            stream_excess: [e.position, e.velocity, e.acceleration, e.jerk],
        }
    }

    fn refresh(&mut self) {
        self.arm.read(&mut self.out);
        self.out.ee = self.kin.ee_pose(&self.out.q);
        self.time_ns.store(self.arm.robot_state().message_id.saturating_mul(1_000_000), Ordering::Release);
    }
}

impl Robot for PacedFranka {
    fn timestep(&self) -> f64 {
        self.arm.timestep()
    }
    fn limits(&self) -> &ArmLimits {
        self.arm.limits()
    }
    fn home(&self) -> [f64; ARM_DOF] {
        self.arm.home()
    }
    fn read(&self, out: &mut ArmState) {
        *out = self.out;
    }
    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        self.arm.write_joint_targets(q)?;
        self.arm.read(&mut self.out);
        self.out.ee = self.kin.ee_pose(&self.out.q);
        Ok(())
    }
    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        self.arm.write_gripper(cmd)?;
        self.out.gripper_cmd = cmd;
        Ok(())
    }
    fn step(&mut self) {
        let faulted = self.arm.fault().is_some();
        self.arm.step();
        if !faulted {
            self.latency.record(self.arm.last_latency().as_nanos() as u64);
        }
        self.refresh();
    }
    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        self.arm.make_kinematics()
    }
}

/// The robot's time (its state ids, 1 ms each) on the executor's scale: never sleeps, since
/// the arm's `step` already waited for the robot's next cycle.
#[derive(Debug, Clone)]
pub struct RobotClock {
    time_ns: Arc<AtomicU64>,
    offset: u64,
}

impl Clock for RobotClock {
    fn now_ns(&self) -> u64 {
        self.time_ns.load(Ordering::Acquire).saturating_add(self.offset)
    }
    fn sleep_until(&mut self, _deadline_ns: u64) {}
}

/// Why [`move_to`] did not arrive, or [`PacedFranka::start_motion`] did not start.
#[derive(Debug, thiserror::Error)]
pub enum MoveToError {
    /// The robot refused to start the motion (or the link failed while starting it).
    #[error("starting the joint-position motion: {0}")]
    Start(#[source] corridor_franka::FrankaError),
    /// The link to the robot was lost.
    #[error("moving to the start posture: {0}")]
    Stopped(String),
    /// No quintic from the arm's motion to the goal stays inside the limits.
    #[error("moving to the start posture: no smooth path from the current motion within the arm's limits")]
    NoPath,
    /// The goal is outside the arm's limits.
    #[error("moving to the start posture: {0}")]
    Goal(#[from] CommandError),
}

/// A quintic per joint from the current command (its velocity and acceleration) to `goal` at
/// rest, at the robot's time; its duration is the shortest of 10 ms × 1.1^k whose positions
/// stay within the limits and whose velocity, acceleration and jerk stay within half of them.
#[derive(Debug, Clone, Copy)]
struct Quintic {
    c: [[f64; 6]; ARM_DOF],
    duration: f64,
}

impl Quintic {
    fn new(q0: &[f64; ARM_DOF], v0: &[f64; ARM_DOF], a0: &[f64; ARM_DOF], q1: &[f64; ARM_DOF], limits: &ArmLimits) -> Option<Self> {
        Self::within_fraction(q0, v0, a0, q1, limits, 0.5)
    }

    /// [`Quintic::new`] for a motion already under way: half the limits if it can, else up to
    /// 0.9 of them (a path resumed at speed may need more to turn than a fresh one is given).
    fn resumed(q0: &[f64; ARM_DOF], v0: &[f64; ARM_DOF], a0: &[f64; ARM_DOF], q1: &[f64; ARM_DOF], limits: &ArmLimits) -> Option<Self> {
        Self::new(q0, v0, a0, q1, limits).or_else(|| Self::within_fraction(q0, v0, a0, q1, limits, 0.9))
    }

    fn within_fraction(q0: &[f64; ARM_DOF], v0: &[f64; ARM_DOF], a0: &[f64; ARM_DOF], q1: &[f64; ARM_DOF], limits: &ArmLimits, fraction: f64) -> Option<Self> {
        // Shortest first: with a starting velocity a longer path overshoots further.
        let mut duration = 0.01;
        for _ in 0..150 {
            let me = Self::with_duration(q0, v0, a0, q1, duration);
            if me.within(limits, fraction, v0, a0) {
                return Some(me);
            }
            duration *= 1.1;
        }
        None
    }

    fn with_duration(q0: &[f64; ARM_DOF], v0: &[f64; ARM_DOF], a0: &[f64; ARM_DOF], q1: &[f64; ARM_DOF], t: f64) -> Self {
        let mut c = [[0.0; 6]; ARM_DOF];
        for i in 0..ARM_DOF {
            let (x0, dx0, ddx0, x1) = (q0[i], v0[i], a0[i], q1[i]);
            let h = x1 - x0;
            // Boundary conditions q(0), q'(0), q''(0) given; q(T) = x1, q'(T) = q''(T) = 0.
            c[i][0] = x0;
            c[i][1] = dx0;
            c[i][2] = 0.5 * ddx0;
            c[i][3] = (20.0 * h - (12.0 * dx0) * t - (3.0 * ddx0) * t * t) / (2.0 * t.powi(3));
            c[i][4] = (-30.0 * h + (16.0 * dx0) * t + (3.0 * ddx0) * t * t) / (2.0 * t.powi(4));
            c[i][5] = (12.0 * h - (6.0 * dx0) * t - ddx0 * t * t) / (2.0 * t.powi(5));
        }
        Self { c, duration: t }
    }

    /// Position, velocity, acceleration and jerk of joint `i` at `t` (held after the end).
    fn eval(&self, i: usize, t: f64) -> [f64; 4] {
        let t = t.clamp(0.0, self.duration);
        let c = &self.c[i];
        let p = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
        let v = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])));
        let a = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]));
        let j = 6.0 * c[3] + t * (24.0 * c[4] + t * 60.0 * c[5]);
        [p, v, a, j]
    }

    /// Positions inside the limits; velocity and acceleration within `fraction` of theirs, or
    /// of what the path starts with where that is more; jerk within `fraction` of its limit.
    fn within(&self, l: &ArmLimits, fraction: f64, v0: &[f64; ARM_DOF], a0: &[f64; ARM_DOF]) -> bool {
        let n = 400;
        (0..=n).all(|k| {
            let t = self.duration * k as f64 / n as f64;
            (0..ARM_DOF).all(|i| {
                let [p, v, a, j] = self.eval(i, t);
                (l.q_min[i]..=l.q_max[i]).contains(&p)
                    && v.abs() <= (fraction * l.qd_max[i]).max(v0[i].abs() + 1e-9)
                    && a.abs() <= (fraction * l.qdd_max[i]).max(a0[i].abs() + 1e-9)
                    && j.abs() <= fraction * l.qddd_max[i]
            })
        })
    }
}

/// Between episodes, with the executor not ticking: move the arm from its current command
/// (and the executor's velocity and acceleration there) to `goal` with a smooth quintic at the
/// robot's time, then hold it for `settle_s`. Follow with
/// [`Executor::restart_holding_command`]. An arm that is (or becomes) faulted but connected is
/// left where it is: the episode latches the executor, and the rest is the operator's. `stop`
/// (SIGINT/SIGTERM) ends the motion early.
///
/// Cycles the robot runs without a command from here (the work since the executor's last tick,
/// a late wake-up) it extrapolates from our last command at constant acceleration; the path
/// then starts afresh from where that took the command stream (unless it was holding), so that
/// the next command continues the robot's own motion instead of a path it did not follow.
pub fn move_to(ex: &mut Executor<PacedFranka>, goal: &[f64; ARM_DOF], settle_s: f64, stop: impl Fn() -> bool) -> Result<(), MoveToError> {
    let cmd = *ex.command();
    let robot = ex.robot_mut();
    // Answer the robot's current cycle, not one that passed during the episode's report.
    if robot.arm.skip_stale(STALE_STATE) {
        robot.refresh();
    }
    if let Some(f) = robot.arm.fault() {
        if f.is_connection_lost() {
            return Err(MoveToError::Stopped(f.to_string()));
        }
        return Ok(());
    }
    let goal = corridor_arm::check_joint_targets(goal, robot.arm.limits())?;
    let limits = *robot.arm.limits();
    let dt = robot.arm.timestep();
    let mut st = ArmState::default();
    robot.arm.read(&mut st);
    // The executor's motion state is what it last wrote, unless a refused write left it behind.
    let same = (0..ARM_DOF).all(|i| (cmd.q[i] - st.q_cmd[i]).abs() < 1e-9);
    let (v0, a0) = if same { (cmd.qd, cmd.qdd) } else { ([0.0; ARM_DOF], [0.0; ARM_DOF]) };
    let mut path = Quintic::resumed(&st.q_cmd, &v0, &a0, &goal, &limits).ok_or(MoveToError::NoPath)?;
    // The command in force answered the previous state: the path starts there, so that its
    // first point is one cycle on (a repeated command would be a step in velocity).
    let mut t0 = st.time - dt;
    let mut q = [0.0; ARM_DOF];
    loop {
        robot.arm.read(&mut st);
        let gap = robot.arm.uncommanded_cycles();
        let c = robot.arm.command_continued(gap);
        // Holding (every backward difference zero), the robot's extrapolation is the hold itself.
        if gap > 0 && c.v.iter().chain(&c.a).any(|x| *x != 0.0) {
            // The continuous motion whose samples have those backward differences: constant
            // acceleration, the velocity half a cycle ahead of its backward difference.
            let v: [f64; ARM_DOF] = core::array::from_fn(|i| c.v[i] + 0.5 * c.a[i] * dt);
            path = Quintic::resumed(&c.q, &v, &c.a, &goal, &limits).ok_or(MoveToError::NoPath)?;
            t0 = st.time - dt;
        }
        let t = st.time - t0;
        if t >= path.duration + settle_s || stop() {
            return Ok(());
        }
        for (i, qi) in q.iter_mut().enumerate() {
            *qi = path.eval(i, t)[0];
        }
        robot.write_joint_targets(&q)?;
        robot.step();
        match robot.arm.fault() {
            Some(f) if f.is_connection_lost() => return Err(MoveToError::Stopped(f.to_string())),
            // A reflex: the episode's first tick hands it to the executor, which latches.
            Some(_) => return Ok(()),
            None => {}
        }
    }
}

/// A state older than this when a path starts is a cycle already gone (the robot's cycle is 1 ms).
const STALE_STATE: std::time::Duration = std::time::Duration::from_micros(500);

/// Where the objects are, from outside the robot: a simulator's side channel (franky-sim with
/// `scripts/franky_objects.py`; a real setup would have a camera or motion capture here). 8
/// little-endian f64 over UDP: to it `[1, x, y, z, yaw, bin x, bin y, 0]` places the cube at rest
/// and moves the bin; from it `[2, x, y, z, qw, qx, qy, qz]`, the cube's pose in the robot's base
/// frame, every simulation step. Non-blocking; reading it allocates nothing.
#[derive(Debug)]
pub struct ObjectLink {
    sock: std::net::UdpSocket,
    pose: Option<Pose>,
}

/// Why the [`ObjectLink`] failed.
#[derive(Debug, thiserror::Error)]
pub enum ObjectLinkError {
    /// The socket.
    #[error("the objects' side channel at {addr}: {source}")]
    Io {
        /// The simulator's address.
        addr: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// No pose at the placed position came back.
    #[error("the objects' side channel at {addr} did not report the cube where it was placed (is scripts/franky_objects.py running there?)")]
    NotPlaced {
        /// The simulator's address.
        addr: String,
    },
}

const OBJECT_MSG: usize = 64;

impl ObjectLink {
    /// Opens the side channel to `addr` (`HOST:PORT`).
    pub fn connect(addr: &str) -> Result<Self, ObjectLinkError> {
        let io = |source| ObjectLinkError::Io { addr: addr.to_string(), source };
        let sock = std::net::UdpSocket::bind(("0.0.0.0", 0)).map_err(io)?;
        sock.connect(addr).map_err(io)?;
        sock.set_nonblocking(true).map_err(io)?;
        Ok(Self { sock, pose: None })
    }

    /// Asks the simulator to place the cube at `object` (at rest; its yaw from the rotation)
    /// and the bin at `bin`; [`ObjectLink::placed`] confirms it. Does not wait: the robot's
    /// cycles go on meanwhile (send it before the move to the start posture).
    pub fn place(&mut self, object: &Pose, bin: &[f64; 3]) -> Result<(), ObjectLinkError> {
        let (_, _, yaw) = object.rot.euler_angles();
        let p = object.pos;
        let msg = [1.0, p.x, p.y, p.z, yaw, bin[0], bin[1], 0.0];
        let mut b = [0u8; OBJECT_MSG];
        for (i, x) in msg.iter().enumerate() {
            b[8 * i..8 * i + 8].copy_from_slice(&x.to_le_bytes());
        }
        self.pose = None;
        self.sock.send(&b).map_err(|source| ObjectLinkError::Io { addr: self.addr(), source })?;
        Ok(())
    }

    /// The simulator reports the cube within 2 mm of `at` (after [`ObjectLink::place`]).
    pub fn placed(&mut self, at: &Pose) -> Result<(), ObjectLinkError> {
        match self.poll() {
            Some(q) if (q.pos - at.pos).norm() < 2e-3 => Ok(()),
            _ => Err(ObjectLinkError::NotPlaced { addr: self.addr() }),
        }
    }

    fn addr(&self) -> String {
        self.sock.peer_addr().map_or_else(|_| "?".to_string(), |a| a.to_string())
    }

    /// Reads what arrived; the newest pose, if any has.
    pub fn poll(&mut self) -> Option<Pose> {
        let mut b = [0u8; OBJECT_MSG];
        while let Ok(n) = self.sock.recv(&mut b) {
            if n != OBJECT_MSG {
                continue;
            }
            let f = |i: usize| f64::from_le_bytes(b[8 * i..8 * i + 8].try_into().unwrap_or([0; 8]));
            let (p, q) = ([f(1), f(2), f(3)], [f(4), f(5), f(6), f(7)]);
            // Only a pose that is one (finite, a unit quaternion up to rounding) replaces the last.
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if f(0) == 2.0 && p.iter().chain(&q).all(|x| x.is_finite()) && (norm - 1.0).abs() < 1e-3 {
                self.pose = Some(Pose::from_pos_quat(&p, &q));
            }
        }
        self.pose
    }
}

/// An episode of `task` on the task library's scene: the observation carries the scene's goal
/// and object (the measured cube with [`FrankaEpisode::with_objects`]); success is the task's
/// predicate on the measured end effector (the FK of the measured joints); the task's time
/// limit ends it. A robot error enters the executor's
/// fallback and latches ([`Executor::robot_error`]); after the operator's reset (SIGUSR1
/// clears the latch) the robot's error is recovered and the executor restarts holding the
/// new command. A lost link ends the episode ([`FrankaEpisode::link_lost`]).
#[derive(Debug)]
pub struct FrankaEpisode {
    task: Task,
    scene: Scene,
    /// Start on the executor's clock (ns).
    pub start_ns: u64,
    limit_ns: u64,
    /// The success predicate held.
    pub success: bool,
    robot_error_seen: bool,
    link_lost: Option<String>,
    objects: Option<ObjectLink>,
}

impl FrankaEpisode {
    /// An episode of `scene` starting at `start_ns`.
    pub fn new(scene: Scene, start_ns: u64) -> Self {
        let task = scene.task;
        Self { task, scene, start_ns, limit_ns: (task.time_limit() * 1e9) as u64, success: false, robot_error_seen: false, link_lost: None, objects: None }
    }

    /// The same, with the objects where `objects` says they are (its cube placed at the scene's
    /// before this call): the observation and the success test then use the measured cube.
    pub fn with_objects(mut self, objects: ObjectLink) -> Self {
        self.objects = Some(objects);
        self
    }

    /// The objects' link back, after the episode.
    pub fn take_objects(&mut self) -> Option<ObjectLink> {
        self.objects.take()
    }

    fn object(&mut self) -> Pose {
        self.objects.as_mut().and_then(ObjectLink::poll).unwrap_or(self.scene.object)
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The robot's link was lost during the episode: the error, one line.
    pub fn link_lost(&self) -> Option<&str> {
        self.link_lost.as_deref()
    }
}

impl Supervisor<PacedFranka> for FrankaEpisode {
    fn observe(&mut self, _robot: &PacedFranka, obs: &mut Observation) {
        obs.task_id = u32::from(self.task.id());
        obs.goal = [self.scene.goal.x, self.scene.goal.y, self.scene.goal.z];
        let o = self.object().pos;
        obs.object = [o.x, o.y, o.z];
    }

    fn after_tick(&mut self, ex: &mut Executor<PacedFranka>, now_ns: u64) -> Stop {
        if let Some(f) = ex.robot().arm().fault() {
            if f.is_connection_lost() {
                self.link_lost = Some(f.to_string());
                return Stop::Stop;
            }
            if !self.robot_error_seen {
                self.robot_error_seen = true;
                tracing::error!(error = %f, "the robot stopped with an error: latched until the operator's reset (SIGUSR1)");
                ex.robot_error(now_ns);
            } else if !matches!(ex.state(), State::Latched | State::Stopping) {
                // The operator reset the latch: now the robot's own recovery.
                match ex.robot_mut().arm_mut().recover() {
                    Ok(()) => {
                        tracing::info!("the robot's error recovered");
                        self.robot_error_seen = false;
                        ex.restart_holding_command(now_ns);
                    }
                    Err(e) => {
                        tracing::error!(error = %e, "the robot's error recovery failed: latched again");
                        ex.robot_error(now_ns);
                    }
                }
            }
        }
        let mut st = ArmState::default();
        ex.robot().read(&mut st);
        let object = self.object();
        let w = WorldView { ee: st.ee, gripper_cmd: st.gripper_cmd, gripper_width: st.gripper_width, object, goal: self.scene.goal };
        if self.task.is_success(&w) {
            self.success = true;
            return Stop::Stop;
        }
        if now_ns.saturating_sub(self.start_ns) >= self.limit_ns {
            return Stop::Stop;
        }
        Stop::Continue
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_object_link_places_the_cube_and_reads_its_pose() {
        let sim = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        sim.set_read_timeout(Some(std::time::Duration::from_secs(2))).unwrap();
        let mut link = ObjectLink::connect(&sim.local_addr().unwrap().to_string()).unwrap();
        let cube = Pose::from_pos_quat(&[0.5, 0.1, 0.025], &[(0.15f64).cos(), 0.0, 0.0, (0.15f64).sin()]);
        link.place(&cube, &[0.45, -0.15, 0.0]).unwrap();
        let mut b = [0u8; 128];
        let (n, from) = sim.recv_from(&mut b).unwrap();
        assert_eq!(n, OBJECT_MSG);
        let f = |i: usize| f64::from_le_bytes(b[8 * i..8 * i + 8].try_into().unwrap());
        assert_eq!((f(0), f(1), f(2), f(3), f(5), f(6)), (1.0, 0.5, 0.1, 0.025, 0.45, -0.15));
        assert!((f(4) - 0.3).abs() < 1e-12, "yaw {}", f(4));
        // Nothing heard yet: not placed.
        assert!(matches!(link.placed(&cube), Err(ObjectLinkError::NotPlaced { .. })));
        let send = |p: [f64; 7]| {
            let mut m = [0u8; OBJECT_MSG];
            for (i, x) in [2.0].iter().chain(&p).enumerate() {
                m[8 * i..8 * i + 8].copy_from_slice(&x.to_le_bytes());
            }
            sim.send_to(&m, from).unwrap();
        };
        let wait = |link: &mut ObjectLink, x: f64| {
            for _ in 0..1000 {
                if link.poll().is_some_and(|p| p.pos.x == x) {
                    return;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            panic!("no pose with x = {x}");
        };
        send([0.5005, 0.1, 0.0248, 1.0, 0.0, 0.0, 0.0]);
        wait(&mut link, 0.5005);
        link.placed(&cube).unwrap();
        // The newest pose wins; one 5 mm away is not the placement.
        send([0.505, 0.1, 0.025, 1.0, 0.0, 0.0, 0.0]);
        wait(&mut link, 0.505);
        assert!(link.placed(&cube).is_err());
        // What is not a pose is ignored: the last one stands.
        send([f64::NAN, 0.1, 0.025, 1.0, 0.0, 0.0, 0.0]);
        send([0.6, 0.1, 0.025, 0.0, 0.0, 0.0, 0.0]);
        std::thread::sleep(std::time::Duration::from_millis(50));
        assert_eq!(link.poll().map(|p| p.pos.x), Some(0.505));
        send([0.507, 0.1, 0.025, 1.0, 0.0, 0.0, 0.0]);
        wait(&mut link, 0.507);
    }

    #[test]
    fn the_quintic_meets_its_boundary_conditions_within_the_limits() {
        let l = ArmLimits::fr3();
        let q0 = [0.0, -0.3, 0.0, -2.4, 0.0, 2.1, 0.78];
        let v0 = [0.05, -0.02, 0.0, 0.03, 0.0, 0.0, -0.01];
        let a0 = [0.1, 0.0, -0.1, 0.0, 0.0, 0.2, 0.0];
        let q1 = [0.2, 0.1, -0.3, -1.9, 0.1, 1.8, 0.5];
        let p = Quintic::new(&q0, &v0, &a0, &q1, &l).expect("a path");
        assert!(p.within(&l, 0.5, &v0, &a0), "{}", p.duration);
        for i in 0..ARM_DOF {
            let [x, v, a, _] = p.eval(i, 0.0);
            assert!((x - q0[i]).abs() < 1e-12 && (v - v0[i]).abs() < 1e-12 && (a - a0[i]).abs() < 1e-12);
            let [x, v, a, _] = p.eval(i, p.duration);
            assert!((x - q1[i]).abs() < 1e-9 && v.abs() < 1e-9 && a.abs() < 1e-9, "joint {i}: {x} {v} {a}");
        }
        // Starting fast (the executor stopped mid-motion) is still a path within the limits.
        let fast = [0.0, 0.3, -0.1, -0.1, 0.2, 0.45, -0.3];
        let hard = [0.0, 0.0, 0.0, 0.0, 9.0, 0.0, 0.0];
        let p = Quintic::new(&q0, &fast, &hard, &q1, &l).expect("a path from a fast start");
        assert!(p.within(&l, 1.0, &[0.0; ARM_DOF], &[0.0; ARM_DOF]), "{}", p.duration);
    }
}
