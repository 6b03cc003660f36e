//! Chunk switches: no jump in the commanded position; velocity, acceleration and jerk within
//! the arm's limits across switches — from a cold start, with late, early, duplicate and
//! out-of-order chunks — and the arm goes where the chunks say.
mod common;

use common::*;
use corridor_executor::{ExecutorConfig, Fault, State};
use sim_bridge::Plant;

#[test]
fn cold_start_and_continuous_chunks_stay_within_limits() {
    let mut s = mock_sim(ExecutorConfig::default());
    let q0 = s.ex.command().q;
    let p0 = s.ee();
    s.run(6000); // 6 s: several chunk switches at 0.05 m/s along +x
    let first = s.rec[0].q;
    for j in 0..7 {
        assert!((first[j] - q0[j]).abs() < 1e-6, "cold start: no jump");
    }
    assert!(s.ex.chunks_accepted() >= 4, "chunks were switched: {}", s.ex.chunks_accepted());
    assert!(s.rejected.is_empty(), "{:?}", s.rejected);
    let worst = check_limits(&s.rec, s.ex.plant().limits(), 1e-3);
    eprintln!("worst ratio to limits (pos, vel, acc, jerk): {worst:?}");
    assert!(worst[1] > 0.0, "the arm moved");
    let p = s.ee();
    // about 6 s · 0.05 m/s minus the start-up latency
    assert!(p[0] - p0[0] > 0.2 && p[0] - p0[0] < 0.32, "moved {:.3} m along x", p[0] - p0[0]);
    assert!((p[1] - p0[1]).abs() < 0.01 && (p[2] - p0[2]).abs() < 0.01);
    assert_eq!(s.ex.fault_count(Fault::CorridorViolation), 0);
    assert_eq!(s.ex.state(), State::Nominal);
}
