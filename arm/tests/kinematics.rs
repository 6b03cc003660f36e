//! The arm crate alone (no simulator): the analytic Panda's Jacobian against finite
//! differences, the IK on reachable, unreachable and limit-bound targets, and the command
//! checks every `Robot` applies (a rejected command changes nothing). The MJCF arm is checked
//! against `PandaDh` in corridor-sim's tests.
use corridor_arm::pose::rot_error;
use corridor_arm::{check_gripper, check_joint_targets, ArmLimits, ArmState, CommandError, Ik, IkError, IkStatus, Jacobian, KinematicArm, Kinematics, PandaDh, Pose, Robot, UnreachableReason, ARM_DOF, PANDA_HOME};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cases() -> usize {
    std::env::var("CORRIDOR_TEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(60)
}
fn rng(stream: u64) -> ChaCha8Rng {
    let seed = std::env::var("CORRIDOR_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(7u64);
    ChaCha8Rng::seed_from_u64(seed ^ (stream << 32))
}
fn random_q(r: &mut ChaCha8Rng) -> [f64; ARM_DOF] {
    let l = ArmLimits::panda();
    core::array::from_fn(|i| r.random_range(l.q_min[i] + 0.05..l.q_max[i] - 0.05))
}
fn down(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f64::consts::PI)
}

#[test]
fn dh_jacobian_matches_finite_differences() {
    let mut kin = PandaDh::default();
    let mut r = rng(1);
    let mut jac = Jacobian::zeros();
    let h = 1e-6;
    for _ in 0..cases() {
        let q = random_q(&mut r);
        let p0 = kin.ee_pose_and_jacobian(&q, &mut jac);
        for j in 0..ARM_DOF {
            let (mut qp, mut qm) = (q, q);
            qp[j] += h;
            qm[j] -= h;
            let (a, b) = (kin.ee_pose(&qp), kin.ee_pose(&qm));
            let lin = (a.pos - b.pos) / (2.0 * h);
            let ang = rot_error(&a.rot, &b.rot) / (2.0 * h);
            for row in 0..3 {
                assert!((jac[(row, j)] - lin[row]).abs() < 1e-6, "dp/dq{j}[{row}] {} vs fd {}", jac[(row, j)], lin[row]);
                assert!((jac[(row + 3, j)] - ang[row]).abs() < 1e-6, "dw/dq{j}[{row}] {} vs fd {}", jac[(row + 3, j)], ang[row]);
            }
        }
        assert!((p0.pos - kin.ee_pose(&q).pos).norm() < 1e-12, "the pose returned with the Jacobian is the FK pose");
    }
}

#[test]
fn ik_converges_within_1mm_on_reachable_targets() {
    let mut kin = PandaDh::default();
    let mut ik = Ik::panda();
    let l = ArmLimits::panda();
    let mut r = rng(2);
    let mut q = [0.0; ARM_DOF];
    for _ in 0..cases() {
        // Targets from FK of postures around home: reachable by construction.
        let qt: [f64; ARM_DOF] = core::array::from_fn(|i| (PANDA_HOME[i] + r.random_range(-0.5..0.5)).clamp(l.q_min[i] + 0.05, l.q_max[i] - 0.05));
        let t = kin.ee_pose(&qt);
        let rep = ik.solve(&mut kin, &t, &PANDA_HOME, &mut q).expect("finite");
        assert_eq!(rep.status, IkStatus::Converged, "{rep:?}");
        let fk = kin.ee_pose(&q);
        assert!((fk.pos - t.pos).norm() < 1e-3);
        assert!(rot_error(&t.rot, &fk.rot).norm() < 2e-3);
        assert!(l.contains(&q, 0.0), "solution outside the joint limits");
    }
}

#[test]
fn ik_reports_unreachable_targets_and_bad_input() {
    let mut kin = PandaDh::default();
    let mut ik = Ik::panda();
    let mut q = [0.0; ARM_DOF];
    // Far outside the reach sphere: reported before iterating, the seed is returned.
    let far = Pose { pos: Vector3::new(1.5, 0.0, 0.3), rot: down(0.0) };
    let r = ik.solve(&mut kin, &far, &PANDA_HOME, &mut q).expect("finite");
    assert_eq!(r.status, IkStatus::Unreachable(UnreachableReason::OutOfReach));
    assert_eq!(r.iterations, 0);
    assert_eq!(q, PANDA_HOME);
    // Inside the sphere but impossible (TCP pointing down 1.3 m up): a stall, well before the
    // iteration budget, best effort within the limits.
    let high = Pose { pos: Vector3::new(0.0, 0.0, 1.3), rot: down(0.0) };
    let r = ik.solve(&mut kin, &high, &PANDA_HOME, &mut q).expect("finite");
    assert_eq!(r.status, IkStatus::Unreachable(UnreachableReason::Stalled), "{r:?}");
    assert!(r.iterations < ik.config.max_iters, "{r:?}");
    assert!(ArmLimits::panda().contains(&q, 0.0));
    let nan = Pose { pos: Vector3::new(f64::NAN, 0.0, 0.3), rot: down(0.0) };
    assert_eq!(ik.solve(&mut kin, &nan, &PANDA_HOME, &mut q), Err(IkError::NonFiniteTarget));
    let mut seed = PANDA_HOME;
    seed[2] = f64::NAN;
    assert_eq!(ik.solve(&mut kin, &far, &seed, &mut q), Err(IkError::NonFiniteSeed(2)));
}

#[test]
fn ik_stays_within_the_joint_limits_when_the_target_needs_more() {
    let mut kin = PandaDh::default();
    let mut ik = Ik::panda();
    let mut q = [0.0; ARM_DOF];
    let t = Pose { pos: Vector3::new(0.0, 0.0, 0.333 + 0.316 + 0.384 + 0.2), rot: UnitQuaternion::identity() };
    let r = ik.solve(&mut kin, &t, &PANDA_HOME, &mut q).expect("finite");
    assert!(ArmLimits::panda().contains(&q, 0.0));
    assert!(!r.converged(), "{r:?}");
}

#[test]
fn command_checks_reject_bad_commands_and_leave_the_arm_untouched() {
    let l = ArmLimits::panda();
    assert_eq!(check_joint_targets(&[0.0; 6], &l), Err(CommandError::WrongLength { expected: 7, got: 6 }));
    let mut q = PANDA_HOME;
    q[3] = f64::NAN;
    assert_eq!(check_joint_targets(&q, &l), Err(CommandError::NonFinite { what: "q", index: 3 }));
    q[3] = 0.5; // joint 4's range is [-3.07, -0.07]
    assert!(matches!(check_joint_targets(&q, &l), Err(CommandError::OutOfRange { index: 3, .. })));
    assert!(check_gripper(1.5).is_err() && check_gripper(f64::INFINITY).is_err() && check_gripper(-1.0).is_ok());

    let mut arm = KinematicArm::new(0.001);
    let mut target = PANDA_HOME;
    target[0] += 0.1;
    arm.write_joint_targets(&target).expect("valid");
    let mut before = ArmState::default();
    arm.read(&mut before);
    assert!(arm.write_joint_targets(&q).is_err());
    assert!(arm.write_gripper(f64::NAN).is_err());
    let mut after = ArmState::default();
    arm.read(&mut after);
    assert_eq!(before, after, "a rejected command changes nothing");
    // and the previous command stays in force
    for _ in 0..500 {
        arm.step();
    }
    arm.read(&mut after);
    assert!((after.q[0] - target[0]).abs() < 1e-3, "tracks the last valid target");
}
