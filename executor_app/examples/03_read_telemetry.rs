//! Example 03 — reading the executor's telemetry.
//!
//! `{prefix}/telemetry` carries, at the chunk-step rate, the executor's state, the chunk in
//! force, the corridor's δ and tolerance, the last corridor distances, the loop's lateness and
//! compute percentiles, and one counter per fault class. Any number of processes may listen;
//! they cannot command the arm.
//!
//! ```sh
//! cargo run -p corridor-executor-app --example 03_read_telemetry -- --prefix demo --seconds 30
//! ```
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use corridor_executor::{Fault, State};
use corridor_ipc::Services;

/// Example 03: print the executor's telemetry once a second.
#[derive(Debug, Parser)]
struct Cli {
    /// iceoryx2 service-name prefix (the executor's `--prefix`).
    #[arg(long, default_value = "corridor")]
    prefix: String,
    /// Stop after this long (s) [range: 0 <= x <= 86400]
    #[arg(long, default_value_t = 30.0, value_parser = corridor_ipc::flags::real(0.0, 86_400.0))]
    seconds: f64,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("03_read_telemetry: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: &Cli) -> Result<(), Box<dyn std::error::Error>> {
    let sv = Services::builder().prefix(cli.prefix.clone()).node_name("example-telemetry").open()?;
    let telemetry = sv.telemetry_subscriber()?;
    let end = Instant::now() + Duration::from_secs_f64(cli.seconds);
    let mut next_print = Instant::now();
    while Instant::now() < end {
        let (latest, _) = telemetry.try_receive_latest()?;
        if let Some(t) = latest {
            if Instant::now() >= next_print {
                next_print += Duration::from_secs(1);
                let state = State::ALL.get(t.state as usize).map_or("?", |s| s.name());
                let faults: Vec<String> = t.faults.iter().enumerate().filter(|(_, n)| **n > 0).map(|(i, n)| format!("{}={n}", Fault::name_of(i))).collect();
                println!(
                    "t {:.2} s  state {state}  chunk {}  accepted {}  δ {:.1} mm  tol {:.1} mm  last increment {:.1} mm  lateness p99 {:.1} µs  faults [{}]",
                    t.time_ns as f64 * 1e-9,
                    t.chunk_seq,
                    t.chunks_accepted,
                    t.delta_chunk * 1e3,
                    t.tolerance * 1e3,
                    t.increment_distance * 1e3,
                    t.lateness_ns[1] as f64 / 1e3,
                    faults.join(", ")
                );
            }
        } else {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
