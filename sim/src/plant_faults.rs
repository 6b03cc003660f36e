//! Harder conditions and injected faults on any [`Plant`], for evaluation: [`Perturbed`] wraps a
//! plant and
//!
//! * at [`Plant::reset`] perturbs the scene the task samples ([`perturb_scene`]): Gaussian
//!   noise on the initial joint positions, the task object moved horizontally;
//! * delays the joint targets written to it by a fixed number of physics steps (actuator lag,
//!   a ring buffer sized at construction);
//! * injects one [`FaultKind`] per episode at an episode-relative time (counted in physics steps
//!   since the reset, i.e. the plant's simulated time).
//!
//! Everything random is drawn from the scene's seed (one stream per kind of perturbation, so
//! turning one on does not change the draws of another): lockstep runs stay deterministic.
//! With [`PerturbConfig::default`] the wrapper passes every call straight through, bit for bit.
//!
//! # Hot-path contract
//! As for [`Plant`]: [`Robot::write_joint_targets`] and [`Robot::step`] allocate nothing.
use core::f64::consts::PI;

use corridor_arm::{check_joint_targets, ArmLimits, ArmState, CommandError, Kinematics, Robot, ARM_DOF};
use corridor_tasks::geometry::{BIN_INNER_HALF, CUBE_HALF, PUSH_TOL};
use corridor_tasks::rng::Rng;
use corridor_tasks::{Scene, Task};
use nalgebra::Vector3;

use crate::error::SceneError;
use crate::plant::{check_scene, Plant, PlantState};

/// Default episode-relative time of a fault (s).
pub const DEFAULT_FAULT_AT_S: f64 = 1.0;
/// Default force of a [`FaultKind::Push`] (N): a firm shove. The arm's position servos are
/// stiff (kp 2000–4500 N m/rad), so smaller forces move the TCP by only millimetres.
pub const DEFAULT_PUSH_N: f64 = 80.0;
/// How long a [`FaultKind::Push`] lasts (s).
pub const PUSH_DURATION_S: f64 = 0.3;
/// Default stiffness of a [`FaultKind::Block`] (N/m): stiffer than the arm's servos seen at the
/// TCP, whose torque limits (87/12 N m) cap what the arm can push with, so the TCP stays within
/// millimetres of where it was at the fault.
pub const DEFAULT_BLOCK_N_PER_M: f64 = 20_000.0;
/// Largest force a [`FaultKind::Block`] applies (N): beyond what the arm's torque limits can
/// push against, and a bound on the spring if the arm is driven far from the anchor.
pub const BLOCK_FORCE_CAP_N: f64 = 1000.0;
/// Mass the block's damping is matched to (kg): damping `2·sqrt(K·m)`, about critical for the
/// hand and lightly damped for the whole arm behind it.
const BLOCK_DAMPING_MASS_KG: f64 = 1.0;
/// Default fraction of its commanded motion the arm makes under [`FaultKind::Slow`].
pub const DEFAULT_SLOW_FRACTION: f64 = 0.3;

/// Largest actuator lag accepted (ms): the ring buffer holds one target per physics step.
pub const MAX_LAG_MS: f64 = 1000.0;

// One random stream per perturbation (apart from the scene's, the expert's and each other's).
const NOISE_STREAM: u64 = 0x014E_015E;
const SHIFT_STREAM: u64 = 0x0005_41F7;
const FAULT_STREAM: u64 = 0x000F_A017;

/// The fault injected once per episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultKind {
    /// An external horizontal force (magnitude in N) on the EE for [`PUSH_DURATION_S`], in a
    /// seeded random direction.
    Push,
    /// An obstacle: from the fault on, a stiff spring-damper (stiffness in N/m, damping
    /// `2·sqrt(K·1 kg)`, force capped at [`BLOCK_FORCE_CAP_N`]) holds the EE at the position it
    /// had at the fault, for the rest of the episode.
    Block,
    /// From the fault on, the arm makes only a fraction (in (0, 1]) of each commanded joint
    /// motion: every physics step the joint targets delivered to the actuators move by that
    /// fraction of the step's change of the commanded targets, so the arm falls behind its
    /// command as it goes (a weak or throttled drive) and stays behind.
    Slow,
    /// Nothing on the plant: marks the time at which the policy side misbehaves, so that the
    /// metrics are taken from it.
    Policy,
}

impl FaultKind {
    /// All kinds.
    pub const ALL: [FaultKind; 4] = [FaultKind::Push, FaultKind::Block, FaultKind::Slow, FaultKind::Policy];

    /// `push`, `block`, `slow`, `policy`.
    pub const fn name(self) -> &'static str {
        match self {
            FaultKind::Push => "push",
            FaultKind::Block => "block",
            FaultKind::Slow => "slow",
            FaultKind::Policy => "policy",
        }
    }

    /// The kind of a name.
    pub fn from_name(name: &str) -> Option<FaultKind> {
        FaultKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The magnitude used when none is given: N, N/m, fraction, unused.
    pub const fn default_magnitude(self) -> f64 {
        match self {
            FaultKind::Push => DEFAULT_PUSH_N,
            FaultKind::Block => DEFAULT_BLOCK_N_PER_M,
            FaultKind::Slow => DEFAULT_SLOW_FRACTION,
            FaultKind::Policy => 0.0,
        }
    }

    /// Whether the plant must take an external force ([`Plant::set_ee_force`]).
    pub const fn needs_force(self) -> bool {
        matches!(self, FaultKind::Push | FaultKind::Block)
    }
}

impl core::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// One fault per episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    /// What.
    pub kind: FaultKind,
    /// When, episode-relative (s).
    pub at_s: f64,
    /// How much (unit by kind, see [`FaultKind`]).
    pub magnitude: f64,
}

impl FaultSpec {
    /// A fault of `kind` at `at_s` with the kind's default magnitude.
    pub fn new(kind: FaultKind, at_s: f64) -> Self {
        Self { kind, at_s, magnitude: kind.default_magnitude() }
    }
}

/// What to perturb. The default perturbs nothing.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PerturbConfig {
    /// Std of the Gaussian noise added to each initial joint position (rad).
    pub init_noise_rad: f64,
    /// Horizontal shift of the task object (cube; the target for reach) (m).
    pub object_shift_m: f64,
    /// Delay between a joint target being written and reaching the actuators (s).
    pub actuator_lag_s: f64,
    /// The fault injected in each episode.
    pub fault: Option<FaultSpec>,
}

/// A perturbation setting outside its domain.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PerturbError {
    /// A value outside its domain.
    #[error("{what} = {value}: {domain}")]
    Invalid {
        /// The setting (as the flag names it).
        what: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        domain: &'static str,
    },
    /// The plant cannot carry the fault out.
    #[error("the {0} fault needs a plant that takes external forces (the MuJoCo plant)")]
    Unsupported(FaultKind),
}

impl PerturbConfig {
    /// Whether the settings are in their domains.
    pub fn check(&self) -> Result<(), PerturbError> {
        let bad = |what, value, domain| Err(PerturbError::Invalid { what, value, domain });
        if !(self.init_noise_rad.is_finite() && (0.0..=0.5).contains(&self.init_noise_rad)) {
            return bad("init-noise", self.init_noise_rad, "must be in [0, 0.5] rad");
        }
        if !(self.object_shift_m.is_finite() && (0.0..=0.3).contains(&self.object_shift_m)) {
            return bad("object-shift", self.object_shift_m, "must be in [0, 0.3] m");
        }
        if !(self.actuator_lag_s.is_finite() && (0.0..=MAX_LAG_MS * 1e-3).contains(&self.actuator_lag_s)) {
            return bad("actuator-lag-ms", self.actuator_lag_s * 1e3, "must be in [0, 1000] ms");
        }
        if let Some(f) = self.fault {
            if !(f.at_s.is_finite() && f.at_s >= 0.0) {
                return bad("fault-at-s", f.at_s, "must be finite and >= 0 s");
            }
            let m = f.magnitude;
            match f.kind {
                FaultKind::Push if !(m.is_finite() && (0.0..=1000.0).contains(&m)) => return bad("fault-magnitude", m, "push: a force in [0, 1000] N"),
                FaultKind::Block if !(m.is_finite() && m > 0.0 && m <= 1e6) => return bad("fault-magnitude", m, "block: a stiffness in (0, 1e6] N/m"),
                FaultKind::Slow if !(m.is_finite() && m > 0.0 && m <= 1.0) => return bad("fault-magnitude", m, "slow: a fraction in (0, 1]"),
                _ => {}
            }
        }
        Ok(())
    }

    /// Nothing to perturb (the wrapper is a pass-through).
    pub fn is_nominal(&self) -> bool {
        *self == Self::default()
    }
}

/// Part of the table top where a shifted object stays reachable for the arm (its base at the
/// origin) and on the table: x, |y| bounds and the largest horizontal distance from the base (m).
const SHIFT_X: (f64, f64) = (0.30, 0.68);
const SHIFT_Y_MAX: f64 = 0.30;
const SHIFT_R_MAX: f64 = 0.72;
/// Push: the shifted cube stays this far from the goal (horizontal, m) so the task is not done
/// before it starts.
const SHIFT_GOAL_CLEAR: f64 = PUSH_TOL + 0.03;
/// Pick-place: the shifted cube's footprint stays outside the bin's (centre to centre per
/// axis, m): the bin's outer half width, the cube's half diagonal and 1 cm.
const SHIFT_BIN_CLEAR: f64 = BIN_INNER_HALF + 0.008 + CUBE_HALF * core::f64::consts::SQRT_2 + 0.01;
/// Directions tried before a shift is given up.
const SHIFT_TRIES: usize = 64;

fn reachable(p: &Vector3<f64>) -> bool {
    (SHIFT_X.0..=SHIFT_X.1).contains(&p.x) && p.y.abs() <= SHIFT_Y_MAX && p.xy().norm() <= SHIFT_R_MAX
}

/// Moves the task object of `scene` by `shift_m` horizontally in a direction drawn from the
/// scene's seed: the cube for push and pick-place, the target for reach (its height kept).
/// Directions are drawn until the object is on the reachable part of the table top, clear of
/// the push goal or the bin ([`SceneError::ObjectShift`] after 64 draws).
pub fn shift_object(scene: &Scene, shift_m: f64) -> Result<Scene, SceneError> {
    if shift_m == 0.0 {
        return Ok(*scene);
    }
    let mut rng = Rng::new(scene.seed, SHIFT_STREAM ^ u64::from(scene.task.id()));
    let mut out = *scene;
    for _ in 0..SHIFT_TRIES {
        let th = rng.uniform(-PI, PI);
        let d = Vector3::new(shift_m * th.cos(), shift_m * th.sin(), 0.0);
        let ok = match scene.task {
            Task::Reach => {
                let g = scene.goal + d;
                out.goal = g;
                reachable(&g)
            }
            Task::Push => {
                let c = scene.object.pos + d;
                out.object.pos = c;
                reachable(&c) && (c.xy() - scene.goal.xy()).norm() >= SHIFT_GOAL_CLEAR
            }
            Task::PickPlace => {
                let c = scene.object.pos + d;
                out.object.pos = c;
                let off = c - scene.goal;
                reachable(&c) && (off.x.abs() >= SHIFT_BIN_CLEAR || off.y.abs() >= SHIFT_BIN_CLEAR)
            }
        };
        if ok {
            return Ok(out);
        }
    }
    Err(SceneError::ObjectShift(shift_m))
}

/// Adds Gaussian noise of std `std_rad` to each initial joint position of `scene`, clamped
/// 0.01 rad inside `limits`, drawn from the scene's seed.
pub fn noisy_q0(scene: &Scene, std_rad: f64, limits: &ArmLimits) -> Scene {
    if std_rad == 0.0 {
        return *scene;
    }
    let mut rng = Rng::new(scene.seed, NOISE_STREAM ^ u64::from(scene.task.id()));
    let mut out = *scene;
    for (i, q) in out.q0.iter_mut().enumerate() {
        *q = (*q + std_rad * rng.normal()).clamp(limits.q_min[i] + 0.01, limits.q_max[i] - 0.01);
    }
    out
}

/// The scene `scene` under `cfg`'s harder conditions (initial-posture noise, object shift),
/// checked.
pub fn perturb_scene(scene: &Scene, cfg: &PerturbConfig, limits: &ArmLimits) -> Result<Scene, SceneError> {
    let s = shift_object(&noisy_q0(scene, cfg.init_noise_rad, limits), cfg.object_shift_m)?;
    check_scene(&s, limits)?;
    Ok(s)
}

/// A [`Plant`] under harder conditions and one injected fault per episode (module docs).
#[derive(Debug)]
pub struct Perturbed<P: Plant> {
    inner: P,
    cfg: PerturbConfig,
    dt: f64,
    /// Joint targets go through [`Robot::step`] (lag or slow) instead of straight to `inner`.
    deferred: bool,
    /// The last joint targets written to this plant (the executor's command).
    cmd: [f64; ARM_DOF],
    /// `cmd` as it was at the previous physics step (slow: the step's commanded change).
    cmd_prev: [f64; ARM_DOF],
    /// The targets after the slow fault, before the lag.
    eff: [f64; ARM_DOF],
    /// Lag: the last `ring.len()` targets, oldest at `head`.
    ring: Vec<[f64; ARM_DOF]>,
    head: usize,
    /// Physics steps since the reset.
    steps: u64,
    /// Step at which the fault starts, and (push) the first step after it.
    fault_step: u64,
    fault_end: u64,
    /// Push direction (unit, horizontal), drawn at each reset.
    push_dir: Vector3<f64>,
    /// Block: where the EE is held, and its position one step ago.
    anchor: Vector3<f64>,
    prev_ee: Vector3<f64>,
    arm: ArmState,
    /// Largest external force the fault applied since the reset (N).
    fault_force_max: f64,
}

impl<P: Plant> Perturbed<P> {
    /// Wraps `inner`; fails on settings outside their domains or a force fault on a plant that
    /// takes no forces. The lag's buffer is allocated here, once.
    pub fn new(mut inner: P, cfg: PerturbConfig) -> Result<Self, PerturbError> {
        cfg.check()?;
        if let Some(f) = cfg.fault {
            if f.kind.needs_force() && !inner.set_ee_force(&Vector3::zeros()) {
                return Err(PerturbError::Unsupported(f.kind));
            }
        }
        let dt = inner.timestep();
        let lag = (cfg.actuator_lag_s / dt).round() as usize;
        let slow = cfg.fault.is_some_and(|f| f.kind == FaultKind::Slow);
        let mut arm = ArmState::default();
        inner.read(&mut arm);
        let q = arm.q_cmd;
        let (fault_step, fault_end) = match cfg.fault {
            Some(f) => {
                let s = (f.at_s / dt).round() as u64;
                (s, s + if f.kind == FaultKind::Push { (PUSH_DURATION_S / dt).round() as u64 } else { u64::MAX - s })
            }
            None => (u64::MAX, u64::MAX),
        };
        Ok(Self {
            inner,
            cfg,
            dt,
            deferred: lag > 0 || slow,
            cmd: q,
            cmd_prev: q,
            eff: q,
            ring: vec![q; lag],
            head: 0,
            steps: 0,
            fault_step,
            fault_end,
            push_dir: Vector3::x(),
            anchor: arm.ee.pos,
            prev_ee: arm.ee.pos,
            arm,
            fault_force_max: 0.0,
        })
    }

    /// The wrapped plant.
    pub fn inner(&self) -> &P {
        &self.inner
    }

    /// The wrapped plant, mutable.
    pub fn inner_mut(&mut self) -> &mut P {
        &mut self.inner
    }

    /// The settings.
    pub fn config(&self) -> &PerturbConfig {
        &self.cfg
    }

    /// Actuator lag in physics steps.
    pub fn lag_steps(&self) -> usize {
        self.ring.len()
    }

    /// Physics steps since the last reset.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The push direction of this episode (unit, horizontal).
    pub fn push_direction(&self) -> Vector3<f64> {
        self.push_dir
    }

    /// Largest external force the fault applied since the reset (N).
    pub fn fault_force_max(&self) -> f64 {
        self.fault_force_max
    }

    fn set_force(&mut self, f: &Vector3<f64>) {
        self.fault_force_max = self.fault_force_max.max(f.norm());
        let applied = self.inner.set_ee_force(f);
        debug_assert!(applied, "checked at construction");
    }

    /// The fault's part of a physics step, before the step.
    fn fault_step(&mut self) {
        let Some(f) = self.cfg.fault else { return };
        let k = self.steps;
        if k < self.fault_step {
            return;
        }
        match f.kind {
            FaultKind::Push => {
                if k == self.fault_step {
                    let force = self.push_dir * f.magnitude;
                    self.set_force(&force);
                } else if k == self.fault_end {
                    self.set_force(&Vector3::zeros());
                }
            }
            FaultKind::Block => {
                self.inner.read(&mut self.arm);
                let x = self.arm.ee.pos;
                if k == self.fault_step {
                    self.anchor = x;
                    self.prev_ee = x;
                }
                let k_spring = f.magnitude;
                let damping = 2.0 * (k_spring * BLOCK_DAMPING_MASS_KG).sqrt();
                let v = (x - self.prev_ee) / self.dt;
                let mut force = k_spring * (self.anchor - x) - damping * v;
                let n = force.norm();
                if n > BLOCK_FORCE_CAP_N {
                    force *= BLOCK_FORCE_CAP_N / n;
                }
                self.set_force(&force);
                self.prev_ee = x;
            }
            FaultKind::Slow | FaultKind::Policy => {}
        }
    }

    /// The targets for this physics step (slow, then lag), written to the inner plant.
    fn deliver(&mut self) {
        let slow = self.cfg.fault.is_some_and(|f| f.kind == FaultKind::Slow && self.steps >= self.fault_step);
        if slow {
            let x = self.cfg.fault.map_or(1.0, |f| f.magnitude);
            let lim = *self.inner.limits();
            for i in 0..ARM_DOF {
                self.eff[i] = (self.eff[i] + x * (self.cmd[i] - self.cmd_prev[i])).clamp(lim.q_min[i], lim.q_max[i]);
            }
        } else {
            self.eff = self.cmd;
        }
        self.cmd_prev = self.cmd;
        let out = if self.ring.is_empty() {
            self.eff
        } else {
            let o = self.ring[self.head];
            self.ring[self.head] = self.eff;
            self.head = (self.head + 1) % self.ring.len();
            o
        };
        // Every target was validated when written, and the slow blend stays between valid ones.
        let written = self.inner.write_joint_targets(&out);
        debug_assert!(written.is_ok(), "{written:?}");
    }
}

impl<P: Plant> Robot for Perturbed<P> {
    fn timestep(&self) -> f64 {
        self.inner.timestep()
    }

    fn limits(&self) -> &ArmLimits {
        self.inner.limits()
    }

    fn home(&self) -> [f64; ARM_DOF] {
        self.inner.home()
    }

    fn read(&self, out: &mut ArmState) {
        self.inner.read(out);
        if self.deferred {
            // The command in force is the executor's, whatever reached the actuators.
            out.q_cmd = self.cmd;
        }
    }

    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        if self.deferred {
            self.cmd = check_joint_targets(q, self.inner.limits())?;
            Ok(())
        } else {
            self.inner.write_joint_targets(q)?;
            // Accepted, so exactly ARM_DOF values.
            self.cmd.copy_from_slice(q);
            Ok(())
        }
    }

    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        self.inner.write_gripper(cmd)
    }

    fn step(&mut self) {
        if self.deferred {
            self.deliver();
        }
        self.fault_step();
        self.inner.step();
        self.steps += 1;
    }

    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        self.inner.make_kinematics()
    }
}

impl<P: Plant> Plant for Perturbed<P> {
    fn read_world(&self, out: &mut PlantState) {
        self.inner.read_world(out);
        if self.deferred {
            out.arm.q_cmd = self.cmd;
        }
    }

    /// Starts exactly `scene` (no perturbation of the scene: [`Plant::reset`] draws and
    /// perturbs), with the lag's buffer full of `scene.q0` and the fault re-armed.
    fn reset_to(&mut self, scene: &Scene) -> Result<(), SceneError> {
        self.inner.reset_to(scene)?;
        self.cmd = scene.q0;
        self.cmd_prev = scene.q0;
        self.eff = scene.q0;
        self.ring.iter_mut().for_each(|r| *r = scene.q0);
        self.head = 0;
        self.steps = 0;
        self.fault_force_max = 0.0;
        let mut rng = Rng::new(scene.seed, FAULT_STREAM ^ u64::from(scene.task.id()));
        let th = rng.uniform(-PI, PI);
        self.push_dir = Vector3::new(th.cos(), th.sin(), 0.0);
        self.inner.read(&mut self.arm);
        self.anchor = self.arm.ee.pos;
        self.prev_ee = self.arm.ee.pos;
        Ok(())
    }

    /// Draws `task`'s scene from `seed`, perturbs it ([`perturb_scene`]) and starts it.
    fn reset(&mut self, task: Task, seed: u64) -> Result<Scene, SceneError> {
        let sampled = task.sample_scene(seed, &self.home());
        let scene = if self.cfg.init_noise_rad == 0.0 && self.cfg.object_shift_m == 0.0 { sampled } else { perturb_scene(&sampled, &self.cfg, self.inner.limits())? };
        self.reset_to(&scene)?;
        Ok(scene)
    }

    fn set_ee_force(&mut self, f: &Vector3<f64>) -> bool {
        self.inner.set_ee_force(f)
    }

    fn track_contact_forces(&mut self, on: bool) -> bool {
        self.inner.track_contact_forces(on)
    }

    fn take_max_contact_force(&mut self) -> f64 {
        self.inner.take_max_contact_force()
    }

    fn scene_state(&self, out: &mut corridor::msg::SceneState) -> bool {
        self.inner.scene_state(out)
    }
}
