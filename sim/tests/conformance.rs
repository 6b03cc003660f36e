#![allow(clippy::needless_range_loop)]
//! Behaviour every `Plant` must have, run against the MuJoCo plant and the kinematic mock.
mod common;

use common::bits;
use corridor_sim::{CommandError, Plant, PlantState, Task, ARM_DOF};

fn state<P: Plant>(p: &P) -> PlantState {
    let mut s = PlantState::default();
    p.read_world(&mut s);
    s
}

pub fn reset_reads_scene<P: Plant>(mut p: P) {
    for task in Task::ALL {
        let scene = p.reset(task, 7).expect("valid scene");
        let s = state(&p);
        assert_eq!(s.arm.time, 0.0);
        assert_eq!(s.task, task);
        assert_eq!(s.goal, scene.goal);
        for i in 0..ARM_DOF {
            assert!((s.arm.q[i] - scene.q0[i]).abs() < 1e-12, "q[{i}]");
            assert_eq!(s.arm.qd[i], 0.0);
            assert_eq!(s.arm.q_cmd[i], scene.q0[i]);
        }
        assert!((s.object.pos - scene.object.pos).norm() < 1e-9);
        assert_eq!(s.arm.gripper_cmd, -1.0);
    }
}

pub fn tracks_joint_targets<P: Plant>(mut p: P) {
    let scene = p.reset(Task::Reach, 1).expect("valid scene");
    let mut target = scene.q0;
    target[0] += 0.2;
    target[3] += 0.15;
    target[6] -= 0.3;
    let n = (0.8 / p.timestep()).round() as usize;
    for _ in 0..n {
        p.write_joint_targets(&target).expect("valid target");
        p.step();
    }
    let s = state(&p);
    assert!((s.arm.time - n as f64 * p.timestep()).abs() < 1e-9);
    for i in 0..ARM_DOF {
        assert!((s.arm.q[i] - target[i]).abs() < 5e-3, "joint {i}: {} vs {}", s.arm.q[i], target[i]);
        assert!(s.arm.qd[i].abs() <= p.limits().qd_max[i] * 1.05, "joint {i} speed {}", s.arm.qd[i]);
    }
    // The reported EE pose is the kinematics of the reported joints.
    let mut kin = p.make_kinematics();
    let fk = kin.ee_pose(&s.arm.q);
    assert!((fk.pos - s.arm.ee.pos).norm() < 1e-9, "EE pose stale by {}", (fk.pos - s.arm.ee.pos).norm());
}

/// A moving target (0.5 rad/s ramps) is followed with a small lag.
pub fn follows_moving_targets<P: Plant>(mut p: P) {
    let scene = p.reset(Task::Reach, 2).expect("valid scene");
    let dt = p.timestep();
    let n = (0.5 / dt).round() as usize;
    let mut q = scene.q0;
    for k in 1..=n {
        let t = k as f64 * dt;
        q[0] = scene.q0[0] + 0.5 * t;
        q[3] = scene.q0[3] + 0.5 * t;
        q[5] = scene.q0[5] - 0.5 * t;
        p.write_joint_targets(&q).expect("valid");
        p.step();
    }
    let s = state(&p);
    for i in [0, 3, 5] {
        assert!((s.arm.q[i] - q[i]).abs() < 0.01, "joint {i} lags by {} rad", (s.arm.q[i] - q[i]).abs());
    }
}

pub fn bad_commands_leave_state_untouched<P: Plant>(mut p: P) {
    let scene = p.reset(Task::Push, 3).expect("valid scene");
    let mut q = scene.q0;
    q[1] += 0.1;
    p.write_joint_targets(&q).expect("valid");
    for _ in 0..20 {
        p.step();
    }
    let before = bits(&state(&p));
    let mut nan = q;
    nan[4] = f64::NAN;
    assert_eq!(p.write_joint_targets(&nan), Err(CommandError::NonFinite { what: "q", index: 4 }));
    let mut inf = q;
    inf[0] = f64::INFINITY;
    assert!(matches!(p.write_joint_targets(&inf), Err(CommandError::NonFinite { index: 0, .. })));
    assert_eq!(p.write_joint_targets(&q[..6]), Err(CommandError::WrongLength { expected: 7, got: 6 }));
    let mut far = q;
    far[3] = 0.5; // joint 4 upper limit is -0.0698
    assert!(matches!(p.write_joint_targets(&far), Err(CommandError::OutOfRange { index: 3, .. })));
    assert!(matches!(p.write_gripper(f64::NAN), Err(CommandError::NonFinite { .. })));
    assert!(matches!(p.write_gripper(1.5), Err(CommandError::OutOfRange { .. })));
    let mut bad_scene = scene;
    bad_scene.q0[2] = f64::NAN;
    assert!(p.reset_to(&bad_scene).is_err());
    assert_eq!(bits(&state(&p)), before, "a rejected command changed the state");
    // The previous command is still in force: stepping continues toward q.
    for _ in 0..400 {
        p.step();
    }
    let s = state(&p);
    assert!((s.arm.q[1] - q[1]).abs() < 5e-3);
    assert!(s.arm.q.iter().all(|v| v.is_finite()));
}

fn scripted_run<P: Plant>(p: &mut P, seed: u64) -> Vec<Vec<u64>> {
    let scene = p.reset(Task::PickPlace, seed).expect("valid scene");
    let mut out = Vec::new();
    let mut s = PlantState::default();
    for k in 0..600 {
        let t = k as f64 * 0.004;
        let mut q = scene.q0;
        q[0] += 0.3 * t.sin();
        q[1] += 0.2 * (1.0 - (2.0 * t).cos());
        q[5] += 0.1 * t;
        p.write_joint_targets(&q).expect("valid");
        p.write_gripper(if k > 300 { 1.0 } else { -1.0 }).expect("valid");
        p.step();
        p.read_world(&mut s);
        out.push(bits(&s));
    }
    out
}

pub fn deterministic<P: Plant>(mut a: P, mut b: P) {
    let ra = scripted_run(&mut a, 11);
    let rb = scripted_run(&mut b, 11);
    assert_eq!(ra, rb, "two plants, same seed: trajectories differ");
    // Re-running on a used plant after reset gives the same bits too.
    let _ = scripted_run(&mut a, 99);
    let ra2 = scripted_run(&mut a, 11);
    assert_eq!(ra, ra2, "reset did not restore the same initial state");
    let other = scripted_run(&mut b, 12);
    assert_ne!(ra, other, "different seeds gave the same trajectory");
}

pub fn seeds_randomize<P: Plant>(mut p: P) {
    for task in Task::ALL {
        let a = p.reset(task, 1).expect("valid");
        let b = p.reset(task, 2).expect("valid");
        let a2 = p.reset(task, 1).expect("valid");
        assert_eq!(a, a2);
        assert_ne!(a.object.pos, b.object.pos);
        assert_ne!(a.goal, b.goal);
        assert_ne!(a.q0, b.q0);
    }
}

macro_rules! conformance {
    ($name:ident, $make:expr) => {
        mod $name {
            #[allow(unused_imports)]
            use super::*;
            #[allow(unused_imports)]
            use corridor_sim::{KinematicPlant, MujocoPlant};
            #[test]
            fn reset_reads_scene() {
                super::reset_reads_scene($make);
            }
            #[test]
            fn tracks_joint_targets() {
                super::tracks_joint_targets($make);
            }
            #[test]
            fn follows_moving_targets() {
                super::follows_moving_targets($make);
            }
            #[test]
            fn bad_commands_leave_state_untouched() {
                super::bad_commands_leave_state_untouched($make);
            }
            #[test]
            fn deterministic() {
                super::deterministic($make, $make);
            }
            #[test]
            fn seeds_randomize() {
                super::seeds_randomize($make);
            }
        }
    };
}

conformance!(mujoco, MujocoPlant::bundled().expect("bundled model loads"));
conformance!(mock, KinematicPlant::default());
