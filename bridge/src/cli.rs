//! `corridor bridge robot|policy|bench`: the arguments (clap) and the entry point the `corridor`
//! CLI calls.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use crate::relay::{self, BridgeConfig, Role};
use crate::zconfig::ZenohArgs;

/// Relay the corridor services between this host's iceoryx2 bus and Zenoh, so a policy can run
/// on another machine.
///
/// On the robot host (next to corridor-executor): `corridor bridge robot --connect
/// tcp/GPU_HOST:7447` (or `--listen`). On the policy host: `corridor bridge policy --listen
/// tcp/0.0.0.0:7447`, then start the policy there on the same --prefix as usual. Both sides must
/// use the same --key-prefix. Beyond a trusted LAN use Zenoh's TLS and access control through
/// --zenoh-config (see bridge/README.md).
#[derive(Debug, clap::Args)]
pub struct BridgeArgs {
    /// Which side.
    #[command(subcommand)]
    pub cmd: BridgeCmd,
}

/// The bridge's subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum BridgeCmd {
    /// Robot host: local observation and telemetry → Zenoh; Zenoh chunks → local (the arm's
    /// one chunk publisher).
    Robot(SideArgs),
    /// Policy host: local chunks → Zenoh; Zenoh observation and telemetry → local.
    Policy(SideArgs),
    /// Measure chunk hand-off and observation→chunk round-trip latency over two bridges on
    /// loopback (both started by this command); prints a table and one JSON line.
    Bench(crate::bench::BenchArgs),
}

/// The longest `--report-s` (a day); far beyond, `Duration::from_secs_f64` would panic.
const REPORT_S_MAX: f64 = 86_400.0;

/// Options of one side.
#[derive(Debug, Clone, clap::Args)]
pub struct SideArgs {
    /// The iceoryx2 prefix on this host: the executor's or the policy's --prefix.
    #[command(flatten)]
    pub services: corridor_process::PrefixArgs,
    /// Zenoh key prefix (`{key_prefix}/chunk`, `/observation`, `/telemetry`); the same on both
    /// sides. One per arm when several share a Zenoh network.
    #[arg(long, default_value = "corridor")]
    pub key_prefix: String,
    /// Zenoh endpoints and configuration.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// How often the local iceoryx2 subscribers are polled (µs). Smaller: lower latency, more
    /// wake-ups. Messages from Zenoh are forwarded as they arrive, whatever this is
    /// [range: 1 <= x <= 1000000]
    #[arg(long, default_value_t = 100, value_parser = corridor_ipc::flags::int::<u64>(1, 1_000_000))]
    pub poll_us: u64,
    /// Log a summary line (forwarded/dropped/refused per channel) this often (s; 0: only at exit)
    /// [range: 0 <= x <= 86400]
    #[arg(long, default_value_t = 10.0, value_parser = corridor_ipc::flags::real(0.0, REPORT_S_MAX))]
    pub report_s: f64,
    /// Write the final summary as JSON here.
    #[arg(long, value_name = "FILE")]
    pub summary_json: Option<PathBuf>,
    /// Also relay the camera's frames (`{prefix}/image`: robot → policy), for a vision policy
    /// on the policy host. Both sides need it. Each frame is ~55 KB: at 30 frames/s ~13 Mbit/s.
    #[arg(long)]
    pub images: bool,
}

impl SideArgs {
    /// The run configuration of `role`.
    pub fn config(&self, role: Role) -> Result<BridgeConfig, crate::BridgeError> {
        if !(self.report_s.is_finite() && (0.0..=REPORT_S_MAX).contains(&self.report_s)) {
            return Err(crate::BridgeError::ZenohConfig { what: "--report-s".into(), msg: format!("{} is not a duration in seconds", self.report_s) });
        }
        Ok(BridgeConfig {
            role,
            prefix: self.services.prefix.clone(),
            key_prefix: self.key_prefix.clone(),
            zenoh: self.zenoh.to_config()?,
            poll: Duration::from_micros(self.poll_us),
            report_every: Duration::from_secs_f64(self.report_s),
            summary_json: self.summary_json.clone(),
            images: self.images,
        })
    }
}

/// Logs to stderr: `RUST_LOG` if set, else the bridge's info lines and everyone's warnings
/// (Zenoh's own info lines are many). Colour only on a terminal.
pub fn init_logging() {
    corridor_process::init_logging("warn,corridor_bridge=info");
}

/// Run `corridor bridge …` (the `corridor-bridge` binary); `exe` is the program to start
/// bridges with for the bench (`exe robot …`). Errors are one line on stderr, exit code 2.
pub fn main(args: BridgeArgs, exe: PathBuf) -> ExitCode {
    init_logging();
    let stop = match corridor_process::install_stop_handlers() {
        Ok(stop) => stop,
        Err(e) => {
            eprintln!("corridor bridge: error: {e}");
            return ExitCode::from(2);
        }
    };
    let r = match &args.cmd {
        BridgeCmd::Robot(a) => a.config(Role::Robot).and_then(|c| relay::run(c, stop)).map(|_| ()),
        BridgeCmd::Policy(a) => a.config(Role::Policy).and_then(|c| relay::run(c, stop)).map(|_| ()),
        BridgeCmd::Bench(b) => crate::bench::run(b, &exe, stop),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("corridor bridge: error: {e}");
            ExitCode::from(2)
        }
    }
}
