//! `franka-stand-in`: a stand-in Franka for the executor's robot-error tests
//! (tests/franka_reach.rs), what franky-sim cannot do: raise a reflex.
//!
//! ```text
//! franka-stand-in [--ip 127.0.43.1] [--port 1337] [--reflex-after N]
//! ```
//! Serves one client (`corridor_franka::stand_in`), prints `LISTENING ip port` once it
//! listens, and on the client hanging up `DONE reflexes R recoveries A` (the reflexes it
//! raised and the AutomaticErrorRecovery requests it received), then exits.
use std::net::IpAddr;

use corridor_franka::stand_in::{StandIn, StandInOptions};
use corridor_ipc::flags;

/// A stand-in Franka robot (protocol version 10) on a loopback address.
#[derive(Debug, clap::Parser)]
#[command(name = "franka-stand-in")]
struct Cli {
    /// Address to listen on (a loopback address of the test's own).
    #[arg(long, default_value = "127.0.0.1")]
    ip: IpAddr,
    /// TCP port [range: 0 <= x <= 65535]; a Franka's is 1337.
    #[arg(long, default_value_t = 1337, value_parser = flags::int::<u16>(0, 65535))]
    port: u16,
    /// Raise one velocity-discontinuity reflex after this many commands of a motion; 0: never
    /// [range: 0 <= x <= 4294967295]
    #[arg(long, default_value_t = 0, value_parser = flags::int::<u32>(0, u32::MAX))]
    reflex_after: u32,
}

fn main() -> std::process::ExitCode {
    let cli = <Cli as clap::Parser>::parse();
    let opts = StandInOptions { ip: cli.ip, port: cli.port, reflex_after: (cli.reflex_after > 0).then_some(cli.reflex_after), ..StandInOptions::default() };
    let robot = match StandIn::spawn(opts) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("franka-stand-in: error: listening on {}:{}: {e}", cli.ip, cli.port);
            return std::process::ExitCode::from(2);
        }
    };
    println!("LISTENING {} {}", cli.ip, robot.port);
    let (reflexes, recoveries) = robot.wait();
    println!("DONE reflexes {reflexes} recoveries {recoveries}");
    std::process::ExitCode::SUCCESS
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
