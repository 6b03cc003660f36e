//! A kinematic mock plant: the arm crate's physics-free [`KinematicArm`] plus a simple
//! kinematic cube (grasped when the closed gripper is around it, pushed when the TCP runs into
//! it, dropped onto the table or the bin floor when released). Fast, deterministic, and enough
//! to exercise every caller of [`Plant`].
use corridor_arm::{ArmLimits, ArmState, CommandError, KinematicArm, Kinematics, Pose, Robot, ARM_DOF, PANDA_HOME};
use nalgebra::{UnitQuaternion, Vector3};

use corridor_tasks::geometry::{BIN_FLOOR_Z, BIN_INNER_HALF, CUBE_HALF, PUSHER_RADIUS};
use corridor_tasks::{Scene, Task};

use crate::error::SceneError;
use crate::plant::{check_scene, Plant, PlantState};

/// The mock plant.
#[derive(Debug, Clone)]
pub struct KinematicPlant {
    /// The arm (its `tau` is the joint tracking time constant).
    pub arm: KinematicArm,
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
        let scene = Task::Reach.sample_scene(0, &PANDA_HOME);
        let mut p = Self { arm: KinematicArm::new(dt), object: scene.object, grasp: None, scene };
        // The default scene is valid by construction.
        let _ = p.reset_to(&scene);
        p
    }

    fn update_object(&mut self) {
        let mut s = ArmState::default();
        self.arm.read(&mut s);
        let ee = s.ee;
        let closing = s.gripper_cmd > 0.0;
        let fingers = self.arm.finger_opening();
        match self.grasp {
            Some(rel) => {
                if !closing {
                    self.grasp = None;
                    let p = self.object.pos;
                    let in_bin = self.scene.task == Task::PickPlace
                        && (p.x - self.scene.goal.x).abs() < BIN_INNER_HALF
                        && (p.y - self.scene.goal.y).abs() < BIN_INNER_HALF;
                    self.object.pos.z = if in_bin { BIN_FLOOR_Z + CUBE_HALF } else { CUBE_HALF };
                    let yaw = corridor_arm::pose::yaw_of(&self.object.rot);
                    self.object.rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
                } else {
                    self.object = Pose { pos: ee.pos + ee.rot * rel.pos, rot: ee.rot * rel.rot };
                }
            }
            None => {
                let d = self.object.pos - ee.pos;
                if closing && d.norm() < 0.02 && fingers <= CUBE_HALF + 1e-3 {
                    let inv = ee.rot.inverse();
                    self.grasp = Some(Pose { pos: inv * d, rot: inv * self.object.rot });
                } else if ee.pos.z < self.object.pos.z + CUBE_HALF + 0.005 {
                    let h = d.xy();
                    let r = CUBE_HALF + PUSHER_RADIUS;
                    let n = h.norm();
                    // Only a closed gripper pushes; open fingers straddle the cube.
                    if n < r && n > 1e-9 && fingers < CUBE_HALF {
                        let push = h * ((r - n) / n);
                        self.object.pos.x += push.x;
                        self.object.pos.y += push.y;
                    }
                }
            }
        }
    }
}

impl Robot for KinematicPlant {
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
        self.arm.read(out);
    }

    fn write_joint_targets(&mut self, q: &[f64]) -> Result<(), CommandError> {
        self.arm.write_joint_targets(q)
    }

    fn write_gripper(&mut self, cmd: f64) -> Result<(), CommandError> {
        self.arm.write_gripper(cmd)
    }

    fn step(&mut self) {
        // The cube stops the fingers while it is held or between them.
        let near_cube = (self.object.pos - self.arm.ee().pos).norm() < 0.02;
        self.arm.set_finger_stop(if self.grasp.is_some() || near_cube { CUBE_HALF } else { 0.0 });
        self.arm.step();
        self.update_object();
    }

    fn make_kinematics(&self) -> Box<dyn Kinematics + Send> {
        self.arm.make_kinematics()
    }
}

impl Plant for KinematicPlant {
    fn read_world(&self, out: &mut PlantState) {
        self.arm.read(&mut out.arm);
        out.fingers = [self.arm.finger_opening(); 2];
        out.object = self.object;
        out.task = self.scene.task;
        out.goal = self.scene.goal;
    }

    fn reset_to(&mut self, scene: &Scene) -> Result<(), SceneError> {
        check_scene(scene, self.arm.limits())?;
        self.arm.reset(&scene.q0)?;
        self.object = scene.object;
        self.grasp = None;
        self.scene = *scene;
        Ok(())
    }
}
