//! Drives a Franka (or franky-sim) through `FrankaArm` for a few seconds and prints the
//! exchange's figures: states per second, missed cycles, command success rate, and the
//! client's latency from a state's arrival to the command's departure (p50/p99/max).
//!
//! ```sh
//! cargo run --release -p corridor-franka --example franka_motion -- HOST [SECONDS] [AMPLITUDE_RAD]
//! ```
//! The motion: joint 0 swings to +AMPLITUDE, back, to −AMPLITUDE and back (default 0.05 rad),
//! each leg a 1 s minimum-jerk profile (zero velocity and acceleration at both ends), repeated
//! for whole 4 s periods. Use a free workspace on a real robot, user stop at hand.
use std::process::ExitCode;
use std::time::{Duration, Instant};

use corridor_arm::{ArmState, Robot};
use corridor_franka::{ArmConfig, FrankaArm};

/// 0 → 1 over s in [0, 1] with zero velocity and acceleration at both ends.
fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(host) = args.first() else {
        eprintln!("usage: franka_motion HOST [SECONDS] [AMPLITUDE_RAD]");
        return ExitCode::from(2);
    };
    let seconds: f64 = match args.get(1).map(|s| s.parse()) {
        None => 4.0,
        Some(Ok(v)) if v > 0.0 && v <= 60.0 => v,
        Some(_) => {
            eprintln!("error: SECONDS must be a number in (0, 60]");
            return ExitCode::from(2);
        }
    };
    let amp: f64 = match args.get(2).map(|s| s.parse()) {
        None => 0.05,
        Some(Ok(v)) if (0.0..=0.3).contains(&v) => v,
        Some(_) => {
            eprintln!("error: AMPLITUDE_RAD must be a number in [0, 0.3]");
            return ExitCode::from(2);
        }
    };
    let mut arm = match FrankaArm::connect(host, ArmConfig::default()) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut st = ArmState::default();
    arm.read(&mut st);
    let q0 = st.q_cmd;
    let t0 = st.time;
    let cycles = (seconds * 1000.0) as usize;
    let mut lat: Vec<Duration> = Vec::with_capacity(cycles + 10);
    let wall = Instant::now();
    // Whole periods of 4 s, so the swing ends at rest where it started.
    let end = (seconds / 4.0).ceil().max(1.0) * 4.0;
    let legs = [0.0, amp, 0.0, -amp, 0.0];
    loop {
        arm.read(&mut st);
        let t = st.time - t0;
        if t >= end {
            break;
        }
        let mut q = q0;
        let leg = (t as usize) % 4;
        q[0] += legs[leg] + (legs[leg + 1] - legs[leg]) * min_jerk(t.fract());
        if let Err(e) = arm.write_joint_targets(&q) {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
        arm.step();
        if let Some(f) = arm.fault() {
            eprintln!("error: {f}");
            return ExitCode::FAILURE;
        }
        lat.push(arm.last_latency());
    }
    let wall = wall.elapsed().as_secs_f64();
    let s = arm.stats();
    let (excess, peaks) = (arm.stream_excess(), arm.stream_peaks());
    if let Err(e) = arm.finish() {
        eprintln!("error: finishing the motion: {e}");
        return ExitCode::FAILURE;
    }
    lat.sort_unstable();
    let pct = |p: f64| lat.get(((lat.len() as f64 * p) as usize).min(lat.len().saturating_sub(1))).copied().unwrap_or_default();
    println!(
        "{} cycles in {wall:.2} s wall ({:.0} states/s); commands {}, missed {}, command success rate {:.4}; state-in to command-out p50 {:?}, p99 {:?}, max {:?}",
        lat.len(),
        s.states as f64 / wall,
        s.commands,
        s.missed,
        s.success_rate(),
        pct(0.5),
        pct(0.99),
        lat.last().copied().unwrap_or_default()
    );
    println!(
        "command stream vs the FR3's limits: excess {excess:?}; peaks velocity {:.3}, acceleration {:.3}, jerk {:.4} of the limits",
        peaks.velocity, peaks.acceleration, peaks.jerk
    );
    ExitCode::SUCCESS
}
