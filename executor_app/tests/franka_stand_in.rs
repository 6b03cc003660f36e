//! The Franka path against a stand-in robot (`corridor_franka::stand_in`), for what franky-sim
//! cannot show: cycles the client leaves unanswered while it moves the arm between episodes.
//! A real FR3 extrapolates such cycles from the last command at constant acceleration and
//! refuses a stream whose backward-difference acceleration or jerk leaves its limits; the
//! client's own check ([`corridor_franka::StreamCheck`]) models that, and must stay clean.
#![allow(clippy::unwrap_used)]

use std::cell::Cell;
use std::time::Duration;

use corridor_arm::{ArmState, Robot};
use corridor_executor::{Executor, ExecutorConfig};
use corridor_executor_app::franka::{move_to, PacedFranka};
use corridor_franka::stand_in::{StandIn, StandInOptions};
use corridor_franka::{ArmConfig, Config, FrankaArm};

fn connect(robot: &StandIn) -> Executor<PacedFranka> {
    let cfg = ArmConfig { robot: Config { port: robot.port, ..Config::default() }, ..ArmConfig::default() };
    let arm = FrankaArm::connect_idle("127.0.0.1", cfg).unwrap();
    let mut paced = PacedFranka::new(arm);
    let clock = paced.clock();
    paced.start_motion().unwrap();
    let mut ex = Executor::new(ExecutorConfig::default(), paced, corridor_executor::clock::Clock::now_ns(&clock)).unwrap();
    ex.restart_holding_command(corridor_executor::clock::Clock::now_ns(&clock));
    ex
}

/// Moves to `goal`, leaving the cycles the robot runs during `stall` unanswered every `every`
/// path steps (a client descheduled mid-path).
fn move_with_stalls(ex: &mut Executor<PacedFranka>, goal: &[f64; 7], every: u32, stall: Duration) {
    let n = Cell::new(0u32);
    move_to(ex, goal, 0.05, || {
        n.set(n.get() + 1);
        if n.get() % every == every / 2 {
            std::thread::sleep(stall);
        }
        false
    })
    .unwrap();
}

#[test]
fn cycles_left_unanswered_mid_path_keep_the_stream_inside_the_robot_limits() {
    let robot = StandIn::spawn(StandInOptions::default()).unwrap();
    let mut ex = connect(&robot);
    let start = ex.robot().arm().robot_state().q;
    // Two joints about 0.3-0.4 rad away: a path of about a second, its jerk up to half the limit.
    let mut goal = start;
    goal[0] += 0.4;
    goal[3] += 0.3;
    move_with_stalls(&mut ex, &goal, 37, Duration::from_millis(4));
    let arm = ex.robot().arm();
    let stats = arm.stats();
    eprintln!("there: {:?} missed {} of {} states; peaks {:?}", arm.stream_excess(), stats.missed, stats.states, arm.stream_peaks());
    assert!(stats.missed >= 20, "the stalls left cycles unanswered: {stats:?}");
    assert!(arm.stream_excess().is_clean(), "{:?} (peaks {:?})", arm.stream_excess(), arm.stream_peaks());
    let mut st = ArmState::default();
    ex.robot().read(&mut st);
    // The state is f32 on the wire.
    for (j, (q, g)) in st.q.iter().zip(&goal).enumerate() {
        assert!((q - g).abs() < 1e-6, "joint {j}: {q} vs {g}");
    }
    // And back, with longer stalls (10 ms: the robot extrapolates for ten cycles).
    move_with_stalls(&mut ex, &start, 53, Duration::from_millis(10));
    let arm = ex.robot().arm();
    assert!(arm.stream_excess().is_clean(), "{:?} (peaks {:?})", arm.stream_excess(), arm.stream_peaks());
    assert!(arm.stream_peaks().jerk > 0.1, "the path used its jerk: {:?}", arm.stream_peaks());
    drop(ex);
    robot.join();
}

#[test]
fn a_path_that_starts_after_a_pause_answers_the_current_cycle() {
    // The work between two episodes (the report) can outlast a cycle: the next path must
    // answer the robot's current state, not the one read before the pause.
    let robot = StandIn::spawn(StandInOptions::default()).unwrap();
    let mut ex = connect(&robot);
    let mut goal = ex.robot().arm().robot_state().q;
    goal[1] += 0.2;
    std::thread::sleep(Duration::from_millis(30));
    move_to(&mut ex, &goal, 0.05, || false).unwrap();
    let arm = ex.robot().arm();
    assert!(arm.stream_excess().is_clean(), "{:?} (peaks {:?})", arm.stream_excess(), arm.stream_peaks());
    assert!(arm.stats().missed >= 10, "the pause left cycles unanswered: {:?}", arm.stats());
    drop(ex);
    robot.join();
}
