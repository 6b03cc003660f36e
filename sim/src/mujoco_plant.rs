//! The MuJoCo plant: the bundled Panda-like scene or any MJCF arm given by path + [`ArmConfig`].
use std::path::Path;
use std::sync::Arc;

use mujoco_rs::prelude::*;
use nalgebra::Vector3;

use corridor_arm::{check_gripper, check_joint_targets, ArmLimits, ArmState, CommandError, Kinematics, Pose, Robot, ARM_DOF, PANDA_HOME};
use corridor::msg::{SceneState, SCENE_MOCAP_MAX, SCENE_QPOS_MAX};
use corridor_tasks::{Scene, Task};

use crate::error::{ArmConfigError, SceneError, SimError};
use crate::kinematics::MjKinematics;
use crate::plant::{check_scene, Plant, PlantState};

/// The bundled MJCF (Panda-like arm, table, cube, bin, goal marker), embedded in the binary.
pub const BUNDLED_MJCF: &str = include_str!("../assets/panda_scene.xml");

/// Where a parked mocap body (bin or goal marker not used by the task) goes: off the table.
const PARKED: [f64; 3] = [0.4, 1.5, 0.0];

/// Names and parameters that tie a model to the [`Plant`] interface. Deserializable from TOML
/// (every field optional, defaults = the bundled model).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// The 7 arm joints (hinge or slide), base to tip.
    pub joints: Vec<String>,
    /// The 7 position actuators driving those joints, same order.
    pub actuators: Vec<String>,
    /// End-effector site.
    pub ee_site: String,
    /// Finger joints read into [`PlantState::fingers`] (0–2 names).
    pub finger_joints: Vec<String>,
    /// Gripper actuator (optional).
    pub gripper_actuator: Option<String>,
    /// Gripper actuator control for "open" (command −1).
    pub gripper_open_ctrl: f64,
    /// Gripper actuator control for "closed" (command +1).
    pub gripper_closed_ctrl: f64,
    /// Free joint of the task object (optional; push and pick_place need it).
    pub object_joint: Option<String>,
    /// Mocap body marking the goal (optional).
    pub goal_body: Option<String>,
    /// Mocap body of the bin (optional; pick_place needs it).
    pub bin_body: Option<String>,
    /// Home posture.
    pub home: [f64; ARM_DOF],
    /// Limits; position limits of limited joints are replaced by the model's `range`.
    pub limits: ArmLimits,
    /// Velocity feed-forward for position servos with damping (`kv`): the velocity implied by
    /// successive joint targets, `q̇_d = Δq_cmd/dt`, is added as `ctrl = q_d + (kv/kp)·q̇_d`, so
    /// the actuator force is `kp(q_d − q) + kv(q̇_d − q̇)` — a joint impedance controller like the
    /// real Panda's — instead of `kp(q_d − q) − kv·q̇`, which lags a moving target by
    /// `(kv/kp)·q̇` (0.1 s on the bundled gains).
    pub velocity_feedforward: bool,
}

impl Default for ArmConfig {
    fn default() -> Self {
        let s = |v: &str| v.to_string();
        Self {
            joints: (1..=7).map(|i| format!("joint{i}")).collect(),
            actuators: (1..=7).map(|i| format!("act{i}")).collect(),
            ee_site: s("ee_site"),
            finger_joints: vec![s("finger_joint1"), s("finger_joint2")],
            gripper_actuator: Some(s("gripper")),
            gripper_open_ctrl: 0.04,
            gripper_closed_ctrl: 0.0,
            object_joint: Some(s("cube_joint")),
            goal_body: Some(s("goal")),
            bin_body: Some(s("bin")),
            home: PANDA_HOME,
            limits: ArmLimits::panda(),
            velocity_feedforward: true,
        }
    }
}

impl ArmConfig {
    /// Parses a TOML configuration.
    pub fn from_toml_str(text: &str) -> Result<Self, SimError> {
        toml::from_str(text).map_err(|e| SimError::Config(ArmConfigError::Toml(e)))
    }
}

/// Resolved model indices.
#[derive(Debug, Clone, Copy)]
struct Index {
    qpos: [usize; ARM_DOF],
    dof: [usize; ARM_DOF],
    act: [usize; ARM_DOF],
    site: usize,
    fingers: [Option<usize>; 2],
    gripper_act: Option<usize>,
    object_qpos: Option<usize>,
    object_dof: Option<usize>,
    goal_mocap: Option<usize>,
    bin_mocap: Option<usize>,
    /// Body carrying the EE site (where [`Plant::set_ee_force`] pushes).
    ee_body: usize,
    /// Body of the task object's free joint.
    object_body: Option<usize>,
}

/// What a body is to the contact-force metric ([`Plant::take_max_contact_force`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BodyRole {
    /// Not the arm's.
    Other,
    /// An arm link or the hand.
    Arm,
    /// A finger (a finger joint's body).
    Finger,
}

/// A MuJoCo-simulated arm. Steps with `mj_step2` + `mj_step1`, so after every
/// [`Plant::step`] the kinematic quantities [`Plant::read`] reports belong to the new state.
#[derive(Debug)]
pub struct MujocoPlant {
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    cfg: ArmConfig,
    idx: Index,
    limits: ArmLimits,
    q_cmd: [f64; ARM_DOF],
    /// kv/kp per arm actuator when feed-forward is on, else 0.
    ff_tau: [f64; ARM_DOF],
    gripper_cmd: f64,
    scene: Scene,
    /// External force on the EE [N, world], applied at the EE site each step (zero: none).
    ee_force: Vector3<f64>,
    /// Per body: arm, finger or other (sized at construction: the contact scan allocates nothing).
    roles: Vec<BodyRole>,
    /// Whether [`MujocoPlant::step`] records the contact-force maximum.
    track_contacts: bool,
    /// Largest arm contact normal force since the last take [N].
    contact_max: f64,
}

fn check_name(name: &str) -> Result<(), SimError> {
    if name.contains('\0') {
        return Err(ArmConfigError::NulInName(name.to_owned()).into());
    }
    Ok(())
}

fn lookup(model: &MjModel, kind: MjtObjBase, kind_name: &'static str, name: &str) -> Result<usize, SimError> {
    check_name(name)?;
    model.name_to_id(kind, name).ok_or_else(|| SimError::MissingElement { kind: kind_name, name: name.to_string() })
}

impl MujocoPlant {
    /// The bundled Panda-like scene with the default [`ArmConfig`].
    pub fn bundled() -> Result<Self, SimError> {
        let model = MjModel::from_xml_string(BUNDLED_MJCF)
            .map_err(|e| SimError::ModelLoad { origin: "bundled".into(), message: e.to_string() })?;
        Self::from_model(model, ArmConfig::default())
    }

    /// The bundled scene with a custom configuration.
    pub fn bundled_with(cfg: ArmConfig) -> Result<Self, SimError> {
        Self::from_xml_str(BUNDLED_MJCF, cfg)
    }

    /// Loads an MJCF file. Fails with [`SimError::ModelNotFound`] when `path` does not exist,
    /// [`SimError::ModelLoad`] when MuJoCo rejects it, [`SimError::MissingElement`] when a name in
    /// `cfg` is not in the model.
    pub fn from_path(path: impl AsRef<Path>, cfg: ArmConfig) -> Result<Self, SimError> {
        let path = path.as_ref();
        if !path.is_file() {
            return Err(SimError::ModelNotFound(path.to_path_buf()));
        }
        let model = MjModel::from_xml(path)
            .map_err(|e| SimError::ModelLoad { origin: path.display().to_string(), message: e.to_string() })?;
        Self::from_model(model, cfg)
    }

    /// Loads an MJCF document from a string.
    pub fn from_xml_str(xml: &str, cfg: ArmConfig) -> Result<Self, SimError> {
        let model = MjModel::from_xml_string(xml)
            .map_err(|e| SimError::ModelLoad { origin: "string".into(), message: e.to_string() })?;
        Self::from_model(model, cfg)
    }

    /// Wraps a compiled model.
    pub fn from_model(model: MjModel, cfg: ArmConfig) -> Result<Self, SimError> {
        if cfg.joints.len() != ARM_DOF || cfg.actuators.len() != ARM_DOF {
            return Err(ArmConfigError::JointCount { dof: ARM_DOF, joints: cfg.joints.len(), actuators: cfg.actuators.len() }.into());
        }
        if cfg.finger_joints.len() > 2 {
            return Err(ArmConfigError::TooManyFingers.into());
        }
        let mut limits = cfg.limits;
        let mut idx = Index {
            qpos: [0; ARM_DOF],
            dof: [0; ARM_DOF],
            act: [0; ARM_DOF],
            site: 0,
            fingers: [None; 2],
            gripper_act: None,
            object_qpos: None,
            object_dof: None,
            goal_mocap: None,
            bin_mocap: None,
            ee_body: 0,
            object_body: None,
        };
        let mut ff_tau = [0.0; ARM_DOF];
        for i in 0..ARM_DOF {
            let j = lookup(&model, MjtObjBase::mjOBJ_JOINT, "joint", &cfg.joints[i])?;
            let jt = model.jnt_type()[j];
            if jt != MjtJoint::mjJNT_HINGE && jt != MjtJoint::mjJNT_SLIDE {
                return Err(ArmConfigError::JointType(cfg.joints[i].clone()).into());
            }
            idx.qpos[i] = model.jnt_qposadr()[j] as usize;
            idx.dof[i] = model.jnt_dofadr()[j] as usize;
            if model.jnt_limited()[j] {
                let r = model.jnt_range()[j];
                limits.q_min[i] = r[0];
                limits.q_max[i] = r[1];
            }
            let a = lookup(&model, MjtObjBase::mjOBJ_ACTUATOR, "actuator", &cfg.actuators[i])?;
            if model.actuator_trnid()[a][0] as usize != j {
                return Err(ArmConfigError::ActuatorJoint { actuator: cfg.actuators[i].clone(), joint: cfg.joints[i].clone() }.into());
            }
            idx.act[i] = a;
            let kp = model.actuator_gainprm()[a][0];
            let kv = -model.actuator_biasprm()[a][2];
            if cfg.velocity_feedforward && kp > 0.0 && kv > 0.0 {
                ff_tau[i] = kv / kp;
            }
        }
        idx.site = lookup(&model, MjtObjBase::mjOBJ_SITE, "site", &cfg.ee_site)?;
        idx.ee_body = model.site_bodyid()[idx.site] as usize;
        // The arm: every body on or below the first arm joint's body (links, hand, fingers).
        let nbody = model.body_parentid().len();
        let mut roles = vec![BodyRole::Other; nbody];
        let base = model.jnt_bodyid()[lookup(&model, MjtObjBase::mjOBJ_JOINT, "joint", &cfg.joints[0])?] as usize;
        for b in 0..nbody {
            let mut a = b;
            // Parents come before children in MuJoCo's body order, so the walk ends at the world (0).
            while a != 0 && a != base {
                a = model.body_parentid()[a] as usize;
            }
            if a == base && base != 0 {
                roles[b] = BodyRole::Arm;
            }
        }
        for (k, name) in cfg.finger_joints.iter().enumerate() {
            let j = lookup(&model, MjtObjBase::mjOBJ_JOINT, "joint", name)?;
            idx.fingers[k] = Some(model.jnt_qposadr()[j] as usize);
            roles[model.jnt_bodyid()[j] as usize] = BodyRole::Finger;
        }
        if let Some(name) = &cfg.gripper_actuator {
            idx.gripper_act = Some(lookup(&model, MjtObjBase::mjOBJ_ACTUATOR, "actuator", name)?);
        }
        if let Some(name) = &cfg.object_joint {
            let j = lookup(&model, MjtObjBase::mjOBJ_JOINT, "joint", name)?;
            if model.jnt_type()[j] != MjtJoint::mjJNT_FREE {
                return Err(ArmConfigError::ObjectJoint(name.clone()).into());
            }
            idx.object_qpos = Some(model.jnt_qposadr()[j] as usize);
            idx.object_dof = Some(model.jnt_dofadr()[j] as usize);
            idx.object_body = Some(model.jnt_bodyid()[j] as usize);
        }
        let mocap = |name: &Option<String>| -> Result<Option<usize>, SimError> {
            let Some(name) = name else { return Ok(None) };
            let b = lookup(&model, MjtObjBase::mjOBJ_BODY, "body", name)?;
            let m = model.body_mocapid()[b];
            if m < 0 {
                return Err(ArmConfigError::NotMocap(name.clone()).into());
            }
            Ok(Some(m as usize))
        };
        idx.goal_mocap = mocap(&cfg.goal_body)?;
        idx.bin_mocap = mocap(&cfg.bin_body)?;
        if !limits.contains(&cfg.home, 0.0) {
            return Err(ArmConfigError::HomeOutsideLimits.into());
        }
        let model = Arc::new(model);
        let data = MjData::new(Arc::clone(&model));
        let home = cfg.home;
        let scene = Scene {
            task: Task::Reach,
            seed: 0,
            q0: home,
            object: Pose { pos: Vector3::new(0.5, 0.0, corridor_tasks::geometry::CUBE_HALF), rot: nalgebra::UnitQuaternion::identity() },
            goal: Vector3::new(0.5, 0.0, 0.3),
        };
        let mut plant = Self { model, data, cfg, idx, limits, q_cmd: home, ff_tau, gripper_cmd: -1.0, scene, ee_force: Vector3::zeros(), roles, track_contacts: false, contact_max: 0.0 };
        plant.reset_to(&scene)?;
        Ok(plant)
    }

    /// The compiled model.
    pub fn model(&self) -> &MjModel {
        &self.model
    }

    /// The simulation data (read-only).
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// The configuration in use.
    pub fn config(&self) -> &ArmConfig {
        &self.cfg
    }

    /// The scene of the last reset.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// MuJoCo-backed kinematics (concrete type).
    pub fn mj_kinematics(&self) -> MjKinematics {
        MjKinematics::new(Arc::clone(&self.model), self.idx.qpos, self.idx.dof, self.idx.site)
    }

    /// Finger joint positions [m] (0 for a finger the model does not have).
    fn fingers(&self, qpos: &[f64]) -> [f64; 2] {
        [0, 1].map(|k| self.idx.fingers[k].map_or(0.0, |a| qpos[a]))
    }

    /// Writes [`Self::ee_force`] into `xfrc_applied` of the EE body as a wrench equivalent to
    /// the force acting at the EE site (MuJoCo applies it at the body's centre of mass, so the
    /// lever arm from there to the site adds a torque). Needs the kinematics of the current state.
    fn apply_ee_force(&mut self) {
        let f = self.ee_force;
        let b = self.idx.ee_body;
        let site = Vector3::from(self.data.site_xpos()[self.idx.site]);
        let com = Vector3::from(self.data.xipos()[b]);
        let tau = (site - com).cross(&f);
        self.data.xfrc_applied_mut()[b] = [f.x, f.y, f.z, tau.x, tau.y, tau.z];
    }

    /// The largest normal force of the current contacts that involve the arm (see
    /// [`Plant::take_max_contact_force`]). Valid after the constraint solver ran (`mj_step2`)
    /// and before the next `mj_step1`.
    fn arm_contact_force(&self) -> f64 {
        // A grasp: the gripper commanded closed with something between the fingers (closed on
        // nothing they are a pusher, and their contacts count).
        let width: f64 = self.fingers(self.data.qpos()).iter().sum();
        let grasping = self.gripper_cmd > 0.0 && width > corridor_tasks::geometry::CUBE_HALF;
        let gb = self.model.geom_bodyid();
        let mut max: f64 = 0.0;
        for (i, c) in self.data.contact().iter().enumerate() {
            if c.exclude != 0 || c.efc_address < 0 {
                continue;
            }
            let (b1, b2) = (gb[c.geom[0] as usize] as usize, gb[c.geom[1] as usize] as usize);
            let (r1, r2) = (self.roles[b1], self.roles[b2]);
            if r1 == BodyRole::Other && r2 == BodyRole::Other {
                continue;
            }
            let finger_cube = |r: BodyRole, other: usize| r == BodyRole::Finger && Some(other) == self.idx.object_body;
            if grasping && (finger_cube(r1, b2) || finger_cube(r2, b1)) {
                continue;
            }
            // Contact frame: the first component is the normal force.
            max = max.max(self.data.contact_force(i)[0].abs());
        }
        max
    }

    fn gripper_ctrl(&self, cmd: f64) -> f64 {
        let s = 0.5 * (cmd + 1.0);
        self.cfg.gripper_open_ctrl + s * (self.cfg.gripper_closed_ctrl - self.cfg.gripper_open_ctrl)
    }
}

impl MujocoPlant {
    /// Poses the scene without simulating: after [`Plant::reset_to`] (which places the task's
    /// mocap bodies), sets the arm joints, the finger joints and the object's pose, and updates
    /// the kinematics. What rendering a recorded frame needs (the camera's `render-dataset`:
    /// a dataset row has these, [`crate::dataset`]). Allocates nothing.
    pub fn pose(&mut self, q: &[f64; ARM_DOF], fingers: [f64; 2], object: &Pose) {
        {
            let qpos = self.data.qpos_mut();
            for i in 0..ARM_DOF {
                qpos[self.idx.qpos[i]] = q[i];
            }
            for (a, f) in self.idx.fingers.iter().zip(fingers) {
                if let Some(a) = a {
                    qpos[*a] = f;
                }
            }
            if let Some(a) = self.idx.object_qpos {
                let p = object.pos;
                qpos[a..a + 3].copy_from_slice(&[p.x, p.y, p.z]);
                qpos[a + 3..a + 7].copy_from_slice(&object.quat_wxyz());
            }
        }
        self.data.forward();
    }
}

impl Robot for MujocoPlant {
    fn timestep(&self) -> f64 {
        self.model.opt().timestep
    }

    fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    fn home(&self) -> [f64; ARM_DOF] {
        self.cfg.home
    }

    fn read(&self, out: &mut ArmState) {
        let d = &self.data;
        let qpos = d.qpos();
        let qvel = d.qvel();
        out.time = d.time();
        for i in 0..ARM_DOF {
            out.q[i] = qpos[self.idx.qpos[i]];
            out.qd[i] = qvel[self.idx.dof[i]];
        }
        out.q_cmd = self.q_cmd;
        out.gripper_cmd = self.gripper_cmd;
        out.gripper_width = self.fingers(qpos).iter().sum();
        out.ee = Pose::from_pos_mat(&d.site_xpos()[self.idx.site], &d.site_xmat()[self.idx.site]);
    }

    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        let q = check_joint_targets(q, &self.limits)?;
        let dt = self.model.opt().timestep;
        let ctrl = self.data.ctrl_mut();
        for i in 0..ARM_DOF {
            let qd_max = self.limits.qd_max[i];
            let qd_ff = ((q[i] - self.q_cmd[i]) / dt).clamp(-qd_max, qd_max);
            ctrl[self.idx.act[i]] = q[i] + self.ff_tau[i] * qd_ff;
        }
        self.q_cmd = q;
        Ok(())
    }

    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        let cmd = check_gripper(cmd)?;
        if let Some(a) = self.idx.gripper_act {
            let c = self.gripper_ctrl(cmd);
            self.data.ctrl_mut()[a] = c;
        }
        self.gripper_cmd = cmd;
        Ok(())
    }

    fn step(&mut self) {
        // Invariant: mj_step1 (or mj_forward) has run for the current state, so step2 integrates
        // with the controls written since, and step1 then computes the new state's kinematics.
        if self.ee_force != Vector3::zeros() {
            self.apply_ee_force();
        }
        self.data.step2();
        // Contact forces exist between the solver (step2) and the next collision pass (step1).
        if self.track_contacts {
            self.contact_max = self.contact_max.max(self.arm_contact_force());
        }
        self.data.step1();
        // The feed-forward belongs to the target written for this step; without a new target
        // the next step holds position.
        let ctrl = self.data.ctrl_mut();
        for i in 0..ARM_DOF {
            ctrl[self.idx.act[i]] = self.q_cmd[i];
        }
    }

    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        Box::new(self.mj_kinematics())
    }
}

impl Plant for MujocoPlant {
    fn read_world(&self, out: &mut PlantState) {
        self.read(&mut out.arm);
        let qpos = self.data.qpos();
        out.fingers = self.fingers(qpos);
        out.object = match self.idx.object_qpos {
            Some(a) => Pose::from_pos_quat(&qpos[a..a + 3], &qpos[a + 3..a + 7]),
            None => Pose::identity(),
        };
        out.task = self.scene.task;
        out.goal = self.scene.goal;
    }

    fn set_ee_force(&mut self, f: &Vector3<f64>) -> bool {
        if !f.iter().all(|v| v.is_finite()) {
            return false;
        }
        self.ee_force = *f;
        if *f == Vector3::zeros() {
            self.data.xfrc_applied_mut()[self.idx.ee_body] = [0.0; 6];
        } else {
            self.apply_ee_force();
        }
        true
    }

    fn track_contact_forces(&mut self, on: bool) -> bool {
        self.track_contacts = on;
        self.contact_max = 0.0;
        true
    }

    fn take_max_contact_force(&mut self) -> f64 {
        core::mem::take(&mut self.contact_max)
    }

    fn scene_state(&self, out: &mut SceneState) -> bool {
        let (qpos, mp, mq) = (self.data.qpos(), self.data.mocap_pos(), self.data.mocap_quat());
        if qpos.len() > SCENE_QPOS_MAX || mp.len() > SCENE_MOCAP_MAX {
            return false;
        }
        out.nq = qpos.len() as u32;
        out.qpos[..qpos.len()].copy_from_slice(qpos);
        out.nmocap = mp.len() as u32;
        out.mocap_pos[..mp.len()].copy_from_slice(mp);
        out.mocap_quat[..mq.len()].copy_from_slice(mq);
        true
    }

    fn reset_to(&mut self, scene: &Scene) -> Result<(), SceneError> {
        check_scene(scene, &self.limits)?;
        if scene.task != Task::Reach && self.idx.object_qpos.is_none() {
            return Err(SceneError::MissingSceneElement("object joint"));
        }
        if scene.task == Task::PickPlace && self.idx.bin_mocap.is_none() {
            return Err(SceneError::MissingSceneElement("bin body"));
        }
        self.data.reset();
        self.ee_force = Vector3::zeros();
        self.contact_max = 0.0;
        {
            let qpos = self.data.qpos_mut();
            for i in 0..ARM_DOF {
                qpos[self.idx.qpos[i]] = scene.q0[i];
            }
            for a in self.idx.fingers.iter().flatten() {
                qpos[*a] = self.cfg.gripper_open_ctrl;
            }
            if let Some(a) = self.idx.object_qpos {
                let p = scene.object.pos;
                let r = scene.object.quat_wxyz();
                qpos[a..a + 3].copy_from_slice(&[p.x, p.y, p.z]);
                qpos[a + 3..a + 7].copy_from_slice(&r);
            }
        }
        let g = [scene.goal.x, scene.goal.y, scene.goal.z];
        let (goal_pos, bin_pos) = match scene.task {
            Task::PickPlace => ([g[0], g[1], 0.02], g),
            _ => (g, PARKED),
        };
        if let Some(m) = self.idx.goal_mocap {
            self.data.mocap_pos_mut()[m] = goal_pos;
        }
        if let Some(m) = self.idx.bin_mocap {
            self.data.mocap_pos_mut()[m] = bin_pos;
        }
        self.q_cmd = scene.q0;
        self.gripper_cmd = -1.0;
        let open = self.gripper_ctrl(-1.0);
        let ctrl = self.data.ctrl_mut();
        for i in 0..ARM_DOF {
            ctrl[self.idx.act[i]] = scene.q0[i];
        }
        if let Some(a) = self.idx.gripper_act {
            ctrl[a] = open;
        }
        self.data.forward();
        self.scene = *scene;
        Ok(())
    }
}
