//! The scripted expert as `corridor-policy --mode expert` serves it (the task library's chunk
//! adapter behind the `Policy` interface): chunk contents, anchors, smoothness, orientation,
//! and closed-loop task completion on a kinematic stand-in for the plant (EE follows the commanded Δpos exactly; a
//! gripper closing with the TCP at the cube centre grasps it, opening drops it onto the table or
//! the bin floor; a pusher at cube-centre height shoves the cube ahead of it).
//!
//! The closed-loop MuJoCo check is the executor run in lockstep (see `model/README.md`):
//! `corridor-executor --task {reach,push,pick_place} --episodes N --clock sim`.

#![allow(clippy::needless_range_loop)] // xyz index loops read like the geometry

mod common;

use common::observation;
use corridor::msg::{layout, ActionChunk, Observation};
use corridor::{AnchorSelector, ChunkLimits, SelectionMode};
use corridor_arm::pose::rot_exp;
use corridor_model::{Policy, ScriptedExpert};
use corridor_tasks::geometry::{tcp_down, BIN_FLOOR_Z, BIN_INNER_HALF, CUBE_HALF};
use corridor_tasks::ChunkConfig;
use nalgebra::{UnitQuaternion, Vector3};

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn dpos(c: &ActionChunk, i: usize) -> [f64; 3] {
    let a = c.actions[i];
    [a[0] as f64, a[1] as f64, a[2] as f64]
}

fn chunk_for(expert: &mut ScriptedExpert, o: &Observation) -> ActionChunk {
    let mut c = ActionChunk::zeroed();
    expert.infer(o, &mut c).expect("infer");
    assert!(c.validate(&ChunkLimits::default()).is_ok(), "{:?}", c.validate(&ChunkLimits::default()));
    c
}

fn wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.quaternion();
    [c.w, c.i, c.j, c.k]
}

#[test]
fn reach_chunk_moves_straight_to_the_goal_and_anchors_are_selected_increments() {
    let cfg = ChunkConfig::default();
    let mut ex = ScriptedExpert::new(cfg);
    let mut o = observation(1, 0);
    o.goal = [o.ee_pos[0] + 0.2, o.ee_pos[1] - 0.1, o.ee_pos[2] + 0.05];
    let c = chunk_for(&mut ex, &o);
    assert_eq!((c.t, c.d, c.k), (50, 10, 3));
    let mut p = o.ee_pos;
    let mut dp = Vec::new();
    let dir = {
        let d = [o.goal[0] - p[0], o.goal[1] - p[1], o.goal[2] - p[2]];
        let n = norm(d);
        [d[0] / n, d[1] / n, d[2] / n]
    };
    for i in 0..50 {
        let a = c.actions[i];
        let step = dpos(&c, i);
        assert!(norm(step) <= cfg.script.max_step + 1e-6, "step {i} too long");
        assert_eq!(&a[layout::DP], &a[layout::DPOS], "planned Δp = commanded Δpos");
        // The observation's orientation is far from "down": the script keeps it.
        assert_eq!(&a[layout::DROT], &[0.0; 3]);
        assert_eq!(a[layout::GRIPPER], -1.0, "reach keeps the gripper open");
        // Straight: every step along the start → goal direction.
        let along = step[0] * dir[0] + step[1] * dir[1] + step[2] * dir[2];
        assert!((norm(step) - along).abs() < 1e-6, "step {i} leaves the line");
        for k in 0..3 {
            p[k] += step[k];
        }
        dp.push(step);
    }
    // 0.23 m at ≤ 0.012 m/step with 0.002 m/step² ramps: reached within the chunk, at rest.
    let err = norm([p[0] - o.goal[0], p[1] - o.goal[1], p[2] - o.goal[2]]);
    assert!(err < 1e-5, "ends at the goal, error {err}");
    assert_eq!(dp[49], [0.0; 3], "at rest at the end");
    assert!(norm(dp[0]) <= cfg.script.accel + 1e-6, "starts from rest with one acceleration step");
    // Anchors: the Δp at the steps AnchorSelector picks, last one at T − 1.
    let sel = AnchorSelector::new().select(&dp, 3, SelectionMode::Rdp { epsilon: cfg.rdp_epsilon }).expect("select");
    assert_eq!(*sel.indices().last().expect("k > 0"), 49);
    for (j, &i) in sel.indices().iter().enumerate() {
        for k in 0..3 {
            assert_eq!(c.anchors[j][k], dp[i as usize][k] as f32, "anchor {j}");
        }
    }
    // The trajectory moves then stops, so the anchors are not all equal.
    assert_ne!(c.anchors[0], c.anchors[2]);
}

#[test]
fn orientation_is_servoed_to_pointing_down_without_moving_the_tcp() {
    let cfg = ChunkConfig::default();
    let mut ex = ScriptedExpert::new(cfg);
    let mut o = observation(1, 0);
    o.goal = o.ee_pos; // no translation
    // 0.3 rad off "down" about a tilted axis.
    let q0 = rot_exp(&Vector3::new(0.2, -0.15, 0.16)) * tcp_down();
    o.ee_quat = wxyz(&q0);
    let c = chunk_for(&mut ex, &o);
    let mut q = q0;
    for i in 0..50 {
        let a = c.actions[i];
        let r = Vector3::new(a[3] as f64, a[4] as f64, a[5] as f64);
        assert!(r.norm() <= cfg.script.rot_step + 1e-6, "rotation step {i} too large");
        assert_eq!(dpos(&c, i), [0.0; 3], "rotating about the TCP does not move it");
        q = rot_exp(&r) * q; // world frame, applied on the left (as the executor does)
    }
    let err = q.angle_to(&tcp_down());
    assert!(err < 1e-3, "ends pointing down, error {err} rad");
    // The observation's quaternion need not be normalized, and a zero one is not NaN.
    let mut o2 = o;
    o2.ee_quat = wxyz(&q0).map(|v| 2.0 * v);
    let c2 = chunk_for(&mut ex, &o2);
    assert!((0..50).all(|i| c2.actions[i][3..6] == c.actions[i][3..6]), "scaled quaternion, same servo");
    o2.ee_quat = [0.0; 4];
    let _ = chunk_for(&mut ex, &o2);
}

/// The stand-in plant's state besides the observation.
#[derive(Default)]
struct World {
    carry: Option<[f64; 3]>,
}

/// Apply one chunk step to the stand-in plant.
fn plant_step(task: u32, o: &mut Observation, w: &mut World, a: &[f32], contact: f64) {
    for k in 0..3 {
        o.ee_pos[k] += a[k] as f64;
    }
    let g = a[layout::GRIPPER] as f64;
    let rel = [o.object[0] - o.ee_pos[0], o.object[1] - o.ee_pos[1], o.object[2] - o.ee_pos[2]];
    if g > 0.0 && o.gripper <= 0.0 && norm(rel) < 0.01 {
        w.carry = Some(rel);
    }
    if g < 0.5 && w.carry.take().is_some() {
        // Dropped: onto the bin floor (8 mm high) when over the bin, else onto the table.
        let in_bin = (o.object[0] - o.goal[0]).abs() < BIN_INNER_HALF && (o.object[1] - o.goal[1]).abs() < BIN_INNER_HALF;
        o.object[2] = CUBE_HALF + if task == 2 && in_bin { BIN_FLOOR_Z } else { 0.0 };
    }
    o.gripper = g;
    o.gripper_width = if g <= 0.0 {
        0.08
    } else if w.carry.is_some() {
        2.0 * CUBE_HALF
    } else {
        0.0
    };
    if let Some(off) = w.carry {
        o.object = [o.ee_pos[0] + off[0], o.ee_pos[1] + off[1], o.ee_pos[2] + off[2]];
    }
    if task == 1 {
        // A pusher at cube-centre height within the contact distance shoves the cube ahead
        // along the pusher → cube direction.
        let d = [o.object[0] - o.ee_pos[0], o.object[1] - o.ee_pos[1], 0.0];
        let dn = norm(d);
        if (o.ee_pos[2] - o.object[2]).abs() < 0.01 && dn < contact - 1e-6 && dn > 1e-9 {
            o.object[0] = o.ee_pos[0] + d[0] / dn * contact;
            o.object[1] = o.ee_pos[1] + d[1] / dn * contact;
        }
    }
}

/// Executes the first `n` steps of each chunk on the stand-in plant until `done` or `chunks`.
/// Checks every chunk: valid, smooth (|Δv| ≤ accel per step, also across the splice), the
/// planned Δp equal to the commanded Δpos.
fn closed_loop(task: u32, mut o: Observation, chunks: usize, n: usize, done: impl Fn(&Observation) -> bool) -> (Observation, Vec<f32>) {
    let cfg = ChunkConfig::default();
    let mut ex = ScriptedExpert::new(cfg);
    let mut grips = Vec::new();
    let mut w = World::default();
    let mut prev_step: Option<[f64; 3]> = None;
    for _ in 0..chunks {
        if done(&o) {
            break;
        }
        let c = chunk_for(&mut ex, &o);
        for i in 0..c.t as usize {
            let a = c.actions[i];
            assert_eq!(&a[layout::DP], &a[layout::DPOS], "planned Δp = commanded Δpos");
            let s = dpos(&c, i);
            let before = if i == 0 { prev_step } else { Some(dpos(&c, i - 1)) };
            if let Some(b) = before {
                let dv = norm([s[0] - b[0], s[1] - b[1], s[2] - b[2]]);
                assert!(dv <= cfg.script.accel + 1e-6, "task {task}: step {i} changes the velocity by {dv} m/step");
            }
        }
        for i in 0..n {
            let a = c.actions[i];
            grips.push(a[layout::GRIPPER]);
            plant_step(task, &mut o, &mut w, &a, cfg.script.push_contact);
            o.seq += 1;
        }
        prev_step = Some(dpos(&c, n - 1));
    }
    (o, grips)
}

#[test]
fn pick_place_completes_closed_loop() {
    let o = observation(1, 2);
    let (end, grips) = closed_loop(2, o, 40, 25, |_| false);
    let d = [end.object[0] - end.goal[0], end.object[1] - end.goal[1]];
    assert!(d[0].abs() < 0.02 && d[1].abs() < 0.02, "cube dropped at the bin centre, offset {d:?}");
    assert!(end.object[2] < 0.06, "cube in the bin (z {})", end.object[2]);
    assert!(grips.contains(&1.0), "the gripper closed at some point");
    assert_eq!(end.gripper, -1.0, "and is open at the end");
    assert!(end.ee_pos[2] > 0.15, "retreated upwards");
}

#[test]
fn pick_place_reopens_after_closing_on_nothing() {
    let mut o = observation(1, 2);
    o.gripper = 1.0;
    o.gripper_width = 0.0;
    let mut ex = ScriptedExpert::new(ChunkConfig::default());
    let c = chunk_for(&mut ex, &o);
    assert_eq!(c.actions[0][layout::GRIPPER], -1.0, "opens first");
    assert_eq!(dpos(&c, 0), [0.0; 3], "while standing still");
}

#[test]
fn push_completes_closed_loop() {
    let o = observation(1, 1);
    let (end, grips) = closed_loop(1, o, 40, 25, |_| false);
    let err = ((end.object[0] - end.goal[0]).powi(2) + (end.object[1] - end.goal[1]).powi(2)).sqrt();
    assert!(err < 0.01, "object pushed to the goal, error {err} (object {:?})", end.object);
    assert!((end.object[2] - CUBE_HALF).abs() < 1e-9, "the cube stayed on the table");
    assert!(grips.iter().all(|&g| g == 1.0), "pushing with the gripper closed");
}

#[test]
fn push_recovers_when_the_cube_slips_sideways() {
    // Pushing, then the cube jumps 3 cm sideways: the next chunk goes back up and around.
    let o = observation(1, 1);
    let (mut mid, _) = closed_loop(1, o, 3, 25, |_| false);
    mid.object[0] += 0.03 * 0.6;
    mid.object[1] += 0.03 * 0.8;
    let (end, _) = closed_loop(1, mid, 40, 25, |_| false);
    let err = ((end.object[0] - end.goal[0]).powi(2) + (end.object[1] - end.goal[1]).powi(2)).sqrt();
    assert!(err < 0.01, "object pushed to the goal after the slip, error {err}");
}

#[test]
fn unknown_task_is_refused() {
    let mut ex = ScriptedExpert::new(ChunkConfig::default());
    let mut c = ActionChunk::zeroed();
    let e = ex.infer(&observation(1, 7), &mut c).expect_err("task 7 refused");
    assert!(matches!(e, corridor_model::InferError::Observation(ref m) if m.contains("task_id 7")), "{e}");
    let mut bad = observation(1, 0);
    bad.ee_pos[1] = f64::NAN;
    assert!(matches!(ex.infer(&bad, &mut c), Err(corridor_model::InferError::Observation(_))));
}

#[test]
fn moves_are_straight_smooth_and_arrive_without_overshoot_for_random_goals() {
    let cfg = ChunkConfig::default();
    let mut state: u64 = 0x2545_F491_4F6C_DD1D;
    let mut uniform = |lo: f64, hi: f64| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
    };
    for case in 0..500 {
        let mut ex = ScriptedExpert::new(cfg);
        let mut o = observation(1, 0);
        let dist = uniform(0.0, 0.3);
        let dir = [uniform(-1.0, 1.0), uniform(-1.0, 1.0), uniform(-1.0, 1.0)];
        let n = norm(dir).max(1e-9);
        o.goal = [o.ee_pos[0] + dist * dir[0] / n, o.ee_pos[1] + dist * dir[1] / n, o.ee_pos[2] + dist * dir[2] / n];
        let c = chunk_for(&mut ex, &o);
        let mut p = o.ee_pos;
        let mut prev = [0.0; 3];
        for i in 0..50 {
            let s = dpos(&c, i);
            let dv = norm([s[0] - prev[0], s[1] - prev[1], s[2] - prev[2]]);
            assert!(dv <= cfg.script.accel + 1e-6, "case {case} step {i}: |Δv| {dv}");
            let along = (s[0] * dir[0] + s[1] * dir[1] + s[2] * dir[2]) / n;
            assert!(along >= -1e-7 && (norm(s) - along).abs() < 1e-6, "case {case} step {i}: off the line or backwards");
            for k in 0..3 {
                p[k] += s[k];
            }
            prev = s;
        }
        let err = norm([p[0] - o.goal[0], p[1] - o.goal[1], p[2] - o.goal[2]]);
        assert!(err < 1e-5, "case {case}: {dist:.3} m reached within the chunk, error {err}");
    }
}
