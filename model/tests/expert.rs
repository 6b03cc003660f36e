//! The scripted expert: chunk contents, anchors, and closed-loop task completion on a
//! kinematic stand-in for the plant (EE follows the commanded Δpos exactly; a closed gripper
//! near the object carries it; a low pusher behind it pushes it).

#![allow(clippy::needless_range_loop)] // xyz index loops read like the geometry

mod common;

use common::observation;
use corridor::msg::{layout, ActionChunk, Observation};
use corridor::{AnchorSelector, ChunkLimits, SelectionMode};
use corridor_model::{ExpertConfig, Policy, ScriptedExpert};

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

fn chunk_for(expert: &mut ScriptedExpert, o: &Observation) -> ActionChunk {
    let mut c = ActionChunk::zeroed();
    expert.infer(o, &mut c).expect("infer");
    assert!(c.validate(&ChunkLimits::default()).is_ok(), "{:?}", c.validate(&ChunkLimits::default()));
    c
}

#[test]
fn reach_chunk_moves_straight_to_the_goal_and_anchors_are_selected_increments() {
    let cfg = ExpertConfig::default();
    let mut ex = ScriptedExpert::new(cfg.clone());
    let mut o = observation(1, 0);
    o.goal = [o.ee_pos[0] + 0.2, o.ee_pos[1] - 0.1, o.ee_pos[2] + 0.05];
    let c = chunk_for(&mut ex, &o);
    assert_eq!((c.t, c.d, c.k), (50, 10, 3));
    let mut p = o.ee_pos;
    let mut dp = Vec::new();
    for i in 0..50 {
        let a = c.actions[i];
        let step = [a[0] as f64, a[1] as f64, a[2] as f64];
        assert!(norm(step) <= cfg.max_step + 1e-6, "step {i} too long");
        assert_eq!(&a[layout::DP], &a[layout::DPOS], "planned Δp = commanded Δpos");
        assert_eq!(&a[layout::DROT], &[0.0; 3]);
        assert_eq!(a[layout::GRIPPER], -1.0, "reach keeps the gripper open");
        for k in 0..3 {
            p[k] += step[k];
        }
        dp.push(step);
    }
    // 0.23 m at 0.012 m/step: reached within the chunk.
    let err = norm([p[0] - o.goal[0], p[1] - o.goal[1], p[2] - o.goal[2]]);
    assert!(err < 1e-4, "ends at the goal, error {err}");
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

/// Executes the first `n` steps of each chunk on the stand-in plant until `done` or `chunks`.
fn closed_loop(task: u32, mut o: Observation, chunks: usize, n: usize, done: impl Fn(&Observation) -> bool) -> (Observation, Vec<f32>) {
    let mut ex = ScriptedExpert::new(ExpertConfig::default());
    let offset = ExpertConfig::default().push_offset;
    let mut grips = Vec::new();
    let mut carry: Option<[f64; 3]> = None;
    for _ in 0..chunks {
        if done(&o) {
            break;
        }
        let c = chunk_for(&mut ex, &o);
        for i in 0..n {
            let a = c.actions[i];
            for k in 0..3 {
                o.ee_pos[k] += a[k] as f64;
            }
            let g = a[layout::GRIPPER] as f64;
            grips.push(a[layout::GRIPPER]);
            let rel = [o.object[0] - o.ee_pos[0], o.object[1] - o.ee_pos[1], o.object[2] - o.ee_pos[2]];
            if g > 0.0 && o.gripper <= 0.0 && norm(rel) < 0.01 {
                carry = Some(rel);
            }
            if g < 0.5 {
                carry = None;
            }
            o.gripper = g;
            if let Some(off) = carry {
                o.object = [o.ee_pos[0] + off[0], o.ee_pos[1] + off[1], o.ee_pos[2] + off[2]];
            }
            if task == 1 {
                // Pushing: a pusher at object height within the contact offset shoves the
                // object ahead along the pusher→object direction.
                let d = [o.object[0] - o.ee_pos[0], o.object[1] - o.ee_pos[1], 0.0];
                let dn = norm(d);
                if (o.ee_pos[2] - o.object[2]).abs() < 0.01 && dn < offset - 1e-6 && dn > 1e-9 {
                    o.object[0] = o.ee_pos[0] + d[0] / dn * offset;
                    o.object[1] = o.ee_pos[1] + d[1] / dn * offset;
                }
            }
        }
        o.seq += n as u64;
    }
    (o, grips)
}

#[test]
fn pick_place_completes_closed_loop() {
    let o = observation(1, 2);
    let (end, grips) = closed_loop(2, o, 40, 25, |_| false);
    let err = norm([end.object[0] - end.goal[0], end.object[1] - end.goal[1], end.object[2] - end.goal[2]]);
    assert!(err < 0.01, "object placed at the goal, error {err}");
    assert!(grips.contains(&1.0), "the gripper closed at some point");
    assert_eq!(end.gripper, -1.0, "and is open at the end");
    assert!(end.ee_pos[2] > end.goal[2] + 0.05, "retreated upwards");
}

#[test]
fn push_completes_closed_loop() {
    let o = observation(1, 1);
    let (end, grips) = closed_loop(1, o, 40, 25, |_| false);
    let err = ((end.object[0] - end.goal[0]).powi(2) + (end.object[1] - end.goal[1]).powi(2)).sqrt();
    assert!(err < 0.01, "object pushed to the goal, error {err} (object {:?})", end.object);
    assert!(grips.iter().all(|&g| g == -1.0), "pushing never closes the gripper");
}

#[test]
fn unknown_task_is_refused() {
    let mut ex = ScriptedExpert::new(ExpertConfig::default());
    let mut c = ActionChunk::zeroed();
    assert!(ex.infer(&observation(1, 7), &mut c).is_err());
}

