//! The MJCF arm against the arm crate: MuJoCo's chain equals the analytic `PandaDh`, its
//! site Jacobian matches finite differences, and the IK converges on it. (The analytic model's
//! own Jacobian and the IK's unreachable/limit behaviour are tested in `arm/tests/`.)
use nalgebra::{UnitQuaternion, Vector3};
use corridor_sim::pose::rot_error;
use corridor_sim::rng::Rng;
use corridor_sim::{ArmLimits, Ik, IkStatus, Jacobian, Kinematics, MujocoPlant, PandaDh, Pose, ARM_DOF};

fn random_q(rng: &mut Rng) -> [f64; ARM_DOF] {
    let l = ArmLimits::panda();
    core::array::from_fn(|i| rng.uniform(l.q_min[i] + 0.05, l.q_max[i] - 0.05))
}

#[test]
fn mjcf_chain_matches_panda_dh() {
    let plant = MujocoPlant::bundled().expect("bundled");
    let mut mj = plant.mj_kinematics();
    let mut dh = PandaDh::default();
    let mut rng = Rng::new(1, 0);
    for _ in 0..200 {
        let q = random_q(&mut rng);
        let a = mj.ee_pose(&q);
        let b = dh.ee_pose(&q);
        assert!((a.pos - b.pos).norm() < 1e-6, "pos {} vs {}", a.pos, b.pos);
        assert!(rot_error(&a.rot, &b.rot).norm() < 1e-6);
    }
}

fn check_jacobian_fd<K: Kinematics>(kin: &mut K, name: &str) {
    let mut rng = Rng::new(2, 0);
    let mut jac = Jacobian::zeros();
    let h = 1e-6;
    for _ in 0..50 {
        let q = random_q(&mut rng);
        let p0 = kin.ee_pose_and_jacobian(&q, &mut jac);
        for j in 0..ARM_DOF {
            let mut qp = q;
            let mut qm = q;
            qp[j] += h;
            qm[j] -= h;
            let (a, b) = (kin.ee_pose(&qp), kin.ee_pose(&qm));
            let lin = (a.pos - b.pos) / (2.0 * h);
            let ang = rot_error(&a.rot, &b.rot) / (2.0 * h);
            for r in 0..3 {
                assert!((jac[(r, j)] - lin[r]).abs() < 1e-6, "{name}: dp/dq{j}[{r}] {} vs fd {}", jac[(r, j)], lin[r]);
                assert!((jac[(r + 3, j)] - ang[r]).abs() < 1e-6, "{name}: dw/dq{j}[{r}] {} vs fd {}", jac[(r + 3, j)], ang[r]);
            }
        }
        // The pose returned with the Jacobian is the FK pose.
        assert!((p0.pos - kin.ee_pose(&q).pos).norm() < 1e-12);
    }
}

#[test]
fn mj_jac_site_matches_finite_differences() {
    let plant = MujocoPlant::bundled().expect("bundled");
    check_jacobian_fd(&mut plant.mj_kinematics(), "mujoco");
}

fn down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f64::consts::PI)
}

#[test]
fn ik_converges_within_1mm_on_reachable_targets() {
    let plant = MujocoPlant::bundled().expect("bundled");
    let mut kin = plant.mj_kinematics();
    let mut ik = Ik::panda();
    let home = corridor_sim::limits::PANDA_HOME;
    let l = ArmLimits::panda();
    let mut q = [0.0; ARM_DOF];
    let mut n = 0;
    // Task workspace, gripper pointing down at random yaw.
    let mut rng = Rng::new(3, 0);
    for _ in 0..60 {
        let t = Pose {
            pos: Vector3::new(rng.uniform(0.3, 0.7), rng.uniform(-0.3, 0.3), rng.uniform(0.03, 0.5)),
            rot: down(rng.uniform(-1.0, 1.0)),
        };
        let r = ik.solve(&mut kin, &t, &home, &mut q).expect("finite");
        assert_eq!(r.status, IkStatus::Converged, "target {:?}: {r:?}", t.pos);
        let fk = kin.ee_pose(&q);
        assert!((fk.pos - t.pos).norm() < 1e-3, "error {}", (fk.pos - t.pos).norm());
        assert!(rot_error(&t.rot, &fk.rot).norm() < 2e-3);
        assert!(l.contains(&q, 0.0), "solution outside the joint limits");
        n += 1;
    }
    // Targets from FK of postures around home (arbitrary orientations).
    for _ in 0..60 {
        let qt: [f64; ARM_DOF] = core::array::from_fn(|i| (home[i] + rng.uniform(-0.5, 0.5)).clamp(l.q_min[i] + 0.05, l.q_max[i] - 0.05));
        let t = kin.ee_pose(&qt);
        let r = ik.solve(&mut kin, &t, &home, &mut q).expect("finite");
        assert_eq!(r.status, IkStatus::Converged, "{r:?}");
        assert!((kin.ee_pose(&q).pos - t.pos).norm() < 1e-3);
        n += 1;
    }
    assert_eq!(n, 120);
}

