//! `corridor-bridge`: the Zenoh bridge as its own program. `corridor bridge …` runs it (the
//! front door execs it), so the main job (`corridor run`) does not build Zenoh.
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use corridor_bridge::cli::BridgeArgs;

/// Relay the corridor services over Zenoh, for a policy on another machine (robot side, policy
/// side, or the latency bench). Usually started as `corridor bridge …`.
#[derive(Debug, Parser)]
#[command(name = "corridor bridge", bin_name = "corridor bridge", version, about, long_about)]
struct Cli {
    #[command(flatten)]
    args: BridgeArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // The bench starts its two bridges as `<this program> robot|policy …`.
    let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("corridor-bridge"));
    corridor_bridge::cli::main(cli.args, exe)
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
