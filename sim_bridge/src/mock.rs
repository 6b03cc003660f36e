//! A kinematic mock plant: no physics, analytic Panda kinematics ([`PandaDh`]), first-order
//! velocity-limited joint tracking, and a simple kinematic cube (grasped when the closed
//! gripper is around it, pushed when the TCP runs into it, dropped onto the table or the bin
//! floor when released). Fast, deterministic, and enough to exercise every caller of [`Plant`].
use nalgebra::{UnitQuaternion, Vector3};

use crate::error::CommandError;
use crate::kinematics::{Kinematics, PandaDh};
use crate::limits::{ArmLimits, ARM_DOF, PANDA_HOME};
use crate::plant::{check_gripper, check_joint_targets, check_scene, Plant, PlantState, Scene};
use crate::pose::Pose;
use crate::task::{Task, BIN_INNER_HALF, CUBE_HALF};

/// Finger travel [m] (per finger).
const FINGER_OPEN: f64 = 0.04;
/// Finger speed [m/s].
const FINGER_SPEED: f64 = 0.2;
/// Radius of the closed fingers seen as a pusher [m].
const PUSHER_RADIUS: f64 = 0.012;

/// The mock plant.
#[derive(Debug, Clone)]
pub struct KinematicPlant {
    dt: f64,
    /// Joint tracking time constant [s].
    pub tau: f64,
    limits: ArmLimits,
    kin: PandaDh,
    time: f64,
    q: [f64; ARM_DOF],
    qd: [f64; ARM_DOF],
    q_cmd: [f64; ARM_DOF],
    fingers: f64,
    gripper_cmd: f64,
    ee: Pose,
    object: Pose,
    grasp: Option<Pose>,
    scene: Scene,
}

impl Default for KinematicPlant {
    fn default() -> Self {
        Self::new(0.001)
    }
}

impl KinematicPlant {
    /// A mock Panda with timestep `dt` [s], at home.
    pub fn new(dt: f64) -> Self {
        let kin = PandaDh::default();
        let scene = Task::Reach.sample_scene(0, &PANDA_HOME);
        let mut p = Self {
            dt,
            tau: 0.01,
            limits: ArmLimits::panda(),
            kin,
            time: 0.0,
            q: PANDA_HOME,
            qd: [0.0; ARM_DOF],
            q_cmd: PANDA_HOME,
            fingers: FINGER_OPEN,
            gripper_cmd: -1.0,
            ee: Pose::identity(),
            object: scene.object,
            grasp: None,
            scene,
        };
        // The default scene is valid by construction.
        let _ = p.reset_to(&scene);
        p
    }

    fn update_object(&mut self) {
        let closing = self.gripper_cmd > 0.0;
        match self.grasp {
            Some(rel) => {
                if !closing {
                    self.grasp = None;
                    let p = self.object.pos;
                    let in_bin = self.scene.task == Task::PickPlace
                        && (p.x - self.scene.goal.x).abs() < BIN_INNER_HALF
                        && (p.y - self.scene.goal.y).abs() < BIN_INNER_HALF;
                    self.object.pos.z = if in_bin { 0.008 + CUBE_HALF } else { CUBE_HALF };
                    let yaw = crate::pose::yaw_of(&self.object.rot);
                    self.object.rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
                } else {
                    self.object = Pose { pos: self.ee.pos + self.ee.rot * rel.pos, rot: self.ee.rot * rel.rot };
                }
            }
            None => {
                let d = self.object.pos - self.ee.pos;
                if closing && d.norm() < 0.02 && self.fingers <= CUBE_HALF + 1e-3 {
                    let inv = self.ee.rot.inverse();
                    self.grasp = Some(Pose { pos: inv * d, rot: inv * self.object.rot });
                } else if self.ee.pos.z < self.object.pos.z + CUBE_HALF + 0.005 {
                    let h = d.xy();
                    let r = CUBE_HALF + PUSHER_RADIUS;
                    let n = h.norm();
                    // Only a closed gripper pushes; open fingers straddle the cube.
                    if n < r && n > 1e-9 && self.fingers < CUBE_HALF {
                        let push = h * ((r - n) / n);
                        self.object.pos.x += push.x;
                        self.object.pos.y += push.y;
                    }
                }
            }
        }
    }
}

impl Plant for KinematicPlant {
    fn timestep(&self) -> f64 {
        self.dt
    }

    fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    fn home(&self) -> [f64; ARM_DOF] {
        PANDA_HOME
    }

    fn read(&self, out: &mut PlantState) {
        out.time = self.time;
        out.q = self.q;
        out.qd = self.qd;
        out.q_cmd = self.q_cmd;
        out.fingers = [self.fingers; 2];
        out.gripper_cmd = self.gripper_cmd;
        out.ee = self.ee;
        out.object = self.object;
        out.task = self.scene.task;
        out.goal = self.scene.goal;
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
        let mut lo = 0.0;
        let near_cube = (self.object.pos - self.ee.pos).norm() < 0.02;
        if self.grasp.is_some() || near_cube {
            lo = CUBE_HALF;
        }
        let step = FINGER_SPEED * self.dt;
        self.fingers = (self.fingers + (target - self.fingers).clamp(-step, step)).max(lo).min(FINGER_OPEN);
        self.ee = self.kin.ee_pose(&self.q);
        self.update_object();
        self.time += self.dt;
    }

    fn reset_to(&mut self, scene: &Scene) -> Result<(), CommandError> {
        check_scene(scene, &self.limits)?;
        self.time = 0.0;
        self.q = scene.q0;
        self.qd = [0.0; ARM_DOF];
        self.q_cmd = scene.q0;
        self.fingers = FINGER_OPEN;
        self.gripper_cmd = -1.0;
        self.object = scene.object;
        self.grasp = None;
        self.scene = *scene;
        self.ee = self.kin.ee_pose(&self.q);
        Ok(())
    }

    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        Box::new(self.kin.clone())
    }
}
