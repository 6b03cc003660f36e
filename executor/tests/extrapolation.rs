//! Missed cycles on a robot that paces the loop (a Franka): the robot extrapolates its command
//! stream at constant acceleration, per cycle on the stream's backward differences, and the
//! executor goes on from what the robot made up. The whole stream the robot sees — commands,
//! made-up cycles, commands — keeps its finite-difference velocity, acceleration and jerk within
//! the arm's limits, however many cycles are missed and wherever in a jerk-limited start it
//! happens (the robot's model here is written out on its own, not taken from the executor).
mod common;

use common::*;
use corridor_arm::{Robot, ARM_DOF};
use corridor_executor::ExecutorConfig;

/// The robot's extrapolation of `n` cycles after the commands `hist` (oldest first, ≥ 3).
fn robot_extrapolates(hist: &[[f64; ARM_DOF]], n: usize, dt: f64) -> Vec<[f64; ARM_DOF]> {
    let k = hist.len();
    let (q0, q1, q2) = (hist[k - 1], hist[k - 2], hist[k - 3]);
    let mut q = q0;
    let mut v: [f64; ARM_DOF] = core::array::from_fn(|j| (q0[j] - q1[j]) / dt);
    let a: [f64; ARM_DOF] = core::array::from_fn(|j| (q0[j] - 2.0 * q1[j] + q2[j]) / (dt * dt));
    (0..n)
        .map(|_| {
            for j in 0..ARM_DOF {
                v[j] += a[j] * dt;
                q[j] += v[j] * dt;
            }
            q
        })
        .collect()
}

#[test]
fn the_stream_stays_within_the_limits_across_missed_cycles() {
    let dt = 0.001;
    let mut worst = [0.0f64; 4];
    for missed in [1usize, 2, 3, 7, 20] {
        // Moments in the start from rest (the ramp: acceleration and jerk at their largest) and
        // in cruise.
        for at in [5usize, 12, 20, 35, 60, 150, 400] {
            let mut s = mock_sim(ExecutorConfig::default());
            s.latency_ns = 0;
            assert!(s.run_until(2000, |s| s.ex.chunks_accepted() == 1), "a chunk");
            s.run(at);
            let mut stream: Vec<Rec> = s.rec.clone();
            let hist: Vec<[f64; ARM_DOF]> = stream.iter().map(|r| r.q).collect();
            for q in robot_extrapolates(&hist, missed, dt) {
                stream.push(Rec { t_ns: 0, q, state: stream[stream.len() - 1].state });
            }
            s.ex.advance_motion(missed as u64);
            s.now += missed as u64 * s.ex.period_ns();
            let from = s.rec.len();
            s.run(300);
            stream.extend_from_slice(&s.rec[from..]);
            let w = check_limits(&stream, s.ex.robot().limits(), dt);
            for (x, y) in worst.iter_mut().zip(w) {
                *x = x.max(y);
            }
        }
    }
    eprintln!("worst ratio to the limits (pos, vel, acc, jerk): {worst:?}");
    assert!(worst[2] > 0.3, "the moments chosen do accelerate: {worst:?}");
}
