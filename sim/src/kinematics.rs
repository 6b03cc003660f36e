//! MuJoCo's kinematics behind the arm crate's [`Kinematics`] trait: [`MjKinematics`] runs
//! `mj_kinematics` on a private scratch `mjData` (so the simulation is never disturbed) and
//! fills the Jacobian with `mj_jacSite` into buffers allocated once. The analytic Panda model
//! ([`corridor_arm::PandaDh`]) is the independent check of the MJCF.
use std::sync::Arc;

use mujoco_rs::mujoco_c;
use mujoco_rs::prelude::*;
use corridor_arm::{Jacobian, Kinematics, Pose, ARM_DOF};

/// MuJoCo kinematics on a scratch `mjData` sharing the plant's model.
#[derive(Debug)]
pub struct MjKinematics {
    data: MjData<Arc<MjModel>>,
    qpos_adr: [usize; ARM_DOF],
    dof_adr: [usize; ARM_DOF],
    site_id: usize,
    jacp: Vec<f64>,
    jacr: Vec<f64>,
}

impl MjKinematics {
    /// Kinematics for `site_id` of `model`, with the arm joints at `qpos_adr`/`dof_adr`.
    /// Allocates the scratch data and the 3×nv Jacobian buffers.
    pub(crate) fn new(
        model: Arc<MjModel>,
        qpos_adr: [usize; ARM_DOF],
        dof_adr: [usize; ARM_DOF],
        site_id: usize,
    ) -> Self {
        let nv = model.ffi().nv as usize;
        let data = MjData::new(model);
        Self { data, qpos_adr, dof_adr, site_id, jacp: vec![0.0; 3 * nv], jacr: vec![0.0; 3 * nv] }
    }

    fn set_q(&mut self, q: &[f64; ARM_DOF]) {
        let qpos = self.data.qpos_mut();
        for i in 0..ARM_DOF {
            qpos[self.qpos_adr[i]] = q[i];
        }
    }

    fn site_pose(&self) -> Pose {
        let p = self.data.site_xpos()[self.site_id];
        let m = self.data.site_xmat()[self.site_id];
        Pose::from_pos_mat(&p, &m)
    }
}

impl Kinematics for MjKinematics {
    fn ee_pose(&mut self, q: &[f64; ARM_DOF]) -> Pose {
        self.set_q(q);
        self.data.kinematics();
        self.site_pose()
    }

    fn ee_pose_and_jacobian(&mut self, q: &[f64; ARM_DOF], jac: &mut Jacobian) -> Pose {
        self.set_q(q);
        self.data.kinematics();
        // mj_jac* use cdof and subtree_com, which mj_comPos computes.
        self.data.com_pos();
        let nv = self.jacp.len() / 3;
        // SAFETY: model and data pointers come from live wrappers that share the model this data
        // was made for; jacp/jacr hold 3*nv doubles each (allocated in `new` from this model's
        // nv); site_id was checked against nsite when the plant resolved the site's name.
        unsafe {
            mujoco_c::mj_jacSite(
                self.data.model().ffi(),
                self.data.ffi(),
                self.jacp.as_mut_ptr(),
                self.jacr.as_mut_ptr(),
                self.site_id as i32,
            );
        }
        for (c, &d) in self.dof_adr.iter().enumerate() {
            for r in 0..3 {
                jac[(r, c)] = self.jacp[r * nv + d];
                jac[(r + 3, c)] = self.jacr[r * nv + d];
            }
        }
        self.site_pose()
    }
}

