//! Cross-check against libfranka's official client: the same joint trajectory (joint 0 by
//! 0.1 rad, minimum jerk over 1 s, held 0.3 s, a function of the robot's time) sent by our
//! client and by pylibfranka 0.21.3 (`tests/support/pylibfranka_trace.py`), each against a
//! fresh franky-sim, gives the same measured q trace.
//!
//! Tolerance: franky-sim is deterministic for a given command per tick (MuJoCo from the same
//! initial state). The traces can differ only where one client's command reached the
//! simulator a tick late (a missed cycle: the previous command is held for a tick). At the
//! trajectory's peak speed (1.875 × 0.1 rad / 1 s = 0.19 rad/s) a held tick shifts the target by
//! at most 0.19 mrad, and the simulator's joint controller passes on less than that. We allow
//! 1 mrad: five such ticks in a row, far below the 0.1 rad motion and far above the f32
//! resolution of q (1e-7 rad). Both clients answering every tick would give ≈ 0.
#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

mod common;

use std::process::Command;
use std::time::Duration;

use common::{host, min_jerk, serial, venv_bin, FrankySim};
use corridor_arm::ARM_DOF;
use corridor_franka::{Config, FrankaRobot};

const DELTA: f64 = 0.1;
const MOVE_MS: u64 = 1000;
const HOLD_MS: u64 = 300;

type Trace = Vec<(u64, [f64; ARM_DOF])>;

fn ours(host: &str) -> (Trace, u64) {
    let mut r = FrankaRobot::connect(host, Config { state_timeout: Duration::from_millis(500), ..Config::default() }).unwrap();
    let s0 = r.start_joint_position_motion().unwrap();
    let (id0, q0) = (s0.message_id, s0.q_d);
    let mut rows = Vec::new();
    let mut t = 0;
    loop {
        rows.push((t, r.state().q));
        let mut q = q0;
        q[0] += DELTA * min_jerk(t as f64 / MOVE_MS as f64);
        if t >= MOVE_MS + HOLD_MS {
            r.finish_motion(&q).unwrap();
            break;
        }
        r.send_joint_command(&q, false).unwrap();
        t = r.read_state().unwrap().message_id - id0;
    }
    (rows, r.stats().missed)
}

fn reference(host: &str) -> Trace {
    let out = Command::new(venv_bin("python"))
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/support/pylibfranka_trace.py"))
        .args([host, &DELTA.to_string(), &MOVE_MS.to_string(), &HOLD_MS.to_string()])
        .output()
        .unwrap();
    assert!(out.status.success(), "pylibfranka run failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.trim_matches(['[', ']']).split(',').map(|x| x.trim().parse().unwrap()).collect();
            (v[0] as u64, core::array::from_fn(|i| v[1 + i]))
        })
        .collect()
}

#[test]
fn our_q_trace_matches_pylibfrankas() {
    let _g = serial();
    let h = host(8);
    let (a, missed) = {
        let _sim = FrankySim::start(&h);
        ours(&h)
    };
    let b = {
        let _sim = FrankySim::start(&h);
        reference(&h)
    };
    let (mut worst, mut at, mut n) = (0.0f64, 0, 0);
    for (t, qa) in &a {
        let Some((_, qb)) = b.iter().find(|(tb, _)| tb == t) else { continue };
        n += 1;
        for j in 0..ARM_DOF {
            let d = (qa[j] - qb[j]).abs();
            if d > worst {
                (worst, at) = (d, *t);
            }
        }
    }
    let moved = (a.last().unwrap().1[0] - a[0].1[0], b.last().unwrap().1[0] - b[0].1[0]);
    eprintln!(
        "{n} common ticks (ours {}, pylibfranka {}; we missed {missed}); joint 0 moved {:.4} / {:.4} rad; worst |q_ours - q_pylibfranka| = {:.2e} rad at t = {at} ms",
        a.len(),
        b.len(),
        moved.0,
        moved.1,
        worst
    );
    assert!(n as u64 > (MOVE_MS + HOLD_MS) * 9 / 10, "too few common ticks: {n}");
    assert!(worst < 1e-3, "q traces differ by {worst:.2e} rad at t = {at} ms");
}
