//! Example 02 — publishing chunks from your own policy process.
//!
//! A policy process subscribes to `{prefix}/observation`, and when an observation asks for a
//! chunk (`OBS_FLAG_REQUEST_CHUNK`, or whenever it likes in wall-clock mode) writes an
//! `ActionChunk` straight into a loaned shared-memory sample on `{prefix}/chunk`. The chunk
//! says which observation it was computed from (`obs_seq`, `obs_time_ns`); its rows are
//! `[Δpos 3, Δrot 3, gripper, planned Δp 3]` per 50 ms step; its K anchors are the planned Δp
//! at the steps the corridor's own selection picks, so the executor's corridor check means
//! "follow your own plan". This one draws a slow circle in the horizontal plane.
//!
//! ```sh
//! cargo run -p corridor-executor-app --example 02_publish_chunks -- --prefix demo --seconds 30
//! ```
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use corridor::msg::{layout, OBS_FLAG_REQUEST_CHUNK};
use corridor::{AnchorSelector, SelectionMode, T_MAX};
use corridor_ipc::Services;

/// Example 02: a policy process that answers observations with circle chunks.
#[derive(Debug, Parser)]
struct Cli {
    /// iceoryx2 service-name prefix (the executor's `--prefix`).
    #[arg(long, default_value = "corridor")]
    prefix: String,
    /// Stop after this long (s) [range: 0 <= x <= 86400]
    #[arg(long, default_value_t = 30.0, value_parser = corridor_ipc::flags::real(0.0, 86_400.0))]
    seconds: f64,
    /// EE speed (m/s) [range: 0 <= x <= 1]
    #[arg(long, default_value_t = 0.05, value_parser = corridor_ipc::flags::real(0.0, 1.0))]
    speed: f64,
}

const T: usize = 20;
const K: usize = 3;
const STEP_NS: u64 = 50_000_000;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(n) => {
            println!("02_publish_chunks: sent {n} chunks");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("02_publish_chunks: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: &Cli) -> Result<u64, Box<dyn std::error::Error>> {
    let sv = Services::builder().prefix(cli.prefix.clone()).node_name("example-policy").open()?;
    let observations = sv.observation_subscriber()?;
    let chunks = sv.chunk_publisher()?;
    let mut selector = AnchorSelector::new();
    let mut seq = 0u64;
    let end = Instant::now() + Duration::from_secs_f64(cli.seconds);
    while Instant::now() < end {
        let (latest, _skipped) = observations.try_receive_latest()?;
        let Some(obs) = latest else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        if obs.flags & OBS_FLAG_REQUEST_CHUNK == 0 {
            continue;
        }
        // The plan: T steps along a circle of the EE's heading; planned Δp = commanded Δpos.
        let dt = STEP_NS as f64 * 1e-9;
        let phase = obs.time_ns as f64 * 1e-9 * 0.5;
        let mut dp = [[0.0f64; 3]; T_MAX];
        for (i, d) in dp.iter_mut().enumerate().take(T) {
            let th = phase + 0.5 * dt * i as f64;
            // Store what will be sent (f32), so the anchors match the chunk exactly.
            *d = [(cli.speed * dt * th.cos()) as f32 as f64, (cli.speed * dt * th.sin()) as f32 as f64, 0.0];
        }
        let anchors = selector.select(&dp[..T], K, SelectionMode::Rdp { epsilon: 0.001 })?;
        seq += 1;
        chunks.publish_with(|c| {
            c.seq = seq;
            c.answer(&obs);
            c.send_time_ns = corridor_ipc::time::monotonic_ns();
            c.step_period_ns = STEP_NS;
            c.t = T as u32;
            c.d = layout::D_MIN as u32;
            c.k = K as u32;
            for (i, d) in dp.iter().enumerate().take(T) {
                let row = &mut c.actions[i];
                for a in 0..3 {
                    row[layout::DPOS.start + a] = d[a] as f32;
                    row[layout::DP.start + a] = d[a] as f32;
                }
                row[layout::GRIPPER] = -1.0; // open
            }
            for (j, &idx) in anchors.indices().iter().enumerate() {
                let d = dp[idx as usize];
                c.anchors[j] = [d[0] as f32, d[1] as f32, d[2] as f32];
            }
            Ok::<(), std::convert::Infallible>(())
        })?;
    }
    Ok(seq)
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
