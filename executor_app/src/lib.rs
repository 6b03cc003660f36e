//! # corridor-executor-app — the executor process
//!
//! The executor process around any [`Robot`]: configuration, the iceoryx2 services, signals,
//! the logger thread, real-time settings, the clock, and the run summary. A binary for a
//! particular arm is a few lines on top (`examples/01_own_arm.rs`; the simulated arm's
//! `corridor-executor`, this crate's binary with its default `sim` feature):
//!
//! ```text
//! let args = ProcessArgs::parse();            // or #[command(flatten)] into your own CLI
//! let Some(cfg) = args.load_config()? else { return Ok(()) };   // --print-config printed
//! let mut p = Process::start(&args, cfg, MyArm::connect()?, "my-arm")?;
//! p.run(&mut Until(|_, _| Stop::Continue));  // until SIGINT/SIGTERM
//! p.finish("my-task")?;
//! ```
//!
//! An out-of-tree arm depends on this crate with `default-features = false`: the `sim`
//! feature (default) only builds the simulated arm's binaries, `corridor-executor` and
//! `bench-jitter`; the `franka` feature (default) adds [`franka`], a Franka as the robot
//! (`corridor-executor --robot franka`).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use clap::ValueEnum;
use corridor::{ActionChunk, Observation, Telemetry};
use corridor_arm::Robot;
use corridor_ipc::{Publisher, Services, Subscriber};

use corridor_executor::clock::{monotonic_ns, Clock, SimClock, WallClock};
use corridor_executor::config::ExecutorConfig;
use corridor_executor::exec::Executor;
use corridor_executor::runner::{self, ChunkSource, EventLog, Io, LoopStats, PolicyLink, RunEnd, Sink, Stop, Supervisor};
use corridor_process::summary::{EpisodeResult, LateTicks, RobotLink, RunEvent, RunSummary, Timing};
use corridor_process::{signals, ProcessError};

#[cfg(feature = "franka")]
pub mod franka;

/// Which clock drives the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockKind {
    /// Real time at the configured rate (absolute deadlines).
    Wall,
    /// Simulated time in lockstep with the policy: each chunk request waits for its answer.
    Sim,
}

impl ClockKind {
    /// `wall` or `sim`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Wall => "wall",
            Self::Sim => "sim",
        }
    }
}

/// Lockstep: what a lost policy ends in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PolicyLostAction {
    /// Bring the arm to rest and end the run with exit code 3 (and, at start, exit with an
    /// error when no policy connects within `--policy-wait-s`).
    Exit,
    /// Bring the arm to rest and hold simulated time until a new policy connects (at start:
    /// wait for one without a limit).
    Wait,
}

/// Exit code of a lockstep run ended because its policy was lost (`--policy-lost exit`).
pub const EXIT_POLICY_LOST: u8 = 3;

/// Lockstep: chunk requests in a row left unanswered for `--chunk-wait-ms` after which a
/// policy whose process is still there counts as lost (a dead or departed one is noticed
/// within the liveness period, without waiting for requests).
pub const LOST_AFTER_MISSES: u32 = 5;

/// How often the policy's liveness is checked, off the control thread.
pub const LIVENESS_PERIOD: Duration = Duration::from_millis(50);

/// How results are printed on stdout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Output {
    /// Lines for a person.
    Human,
    /// One JSON object per line (`summary::RunEvent`), for a supervising program.
    Jsonl,
}

/// The options every executor process has; flatten them into a binary's own CLI.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// TOML configuration (see `--print-config` for every key and its default).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Clock: real time, or lockstep simulated time.
    #[arg(long, value_enum, default_value = "wall")]
    pub clock: ClockKind,
    /// iceoryx2 service-name prefix (overrides the config).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Lockstep: wall time to wait for a requested chunk before moving on (ms)
    /// [range: 0 <= x <= 3600000]
    #[arg(long, default_value_t = 2000, value_parser = corridor_ipc::flags::int::<u64>(0, 3_600_000))]
    pub chunk_wait_ms: u64,
    /// Lockstep: before the first episode, wait up to this long (s) for a policy to connect
    /// (a chunk publisher and an observation subscriber), so that a slow policy start does
    /// not change the first episode. 0: do not wait [range: 0 <= x <= 86400]
    #[arg(long, default_value_t = 120, value_parser = corridor_ipc::flags::int::<u64>(0, 86_400))]
    pub policy_wait_s: u64,
    /// Lockstep: when the policy is lost (its process died or left, noticed within 50 ms, or
    /// 5 chunk requests in a row went unanswered) the arm is brought to rest; then `exit` ends
    /// the run with exit code 3, `wait` holds simulated time until a new policy connects. At
    /// start, `exit` also ends the run (an error) when no policy connects within
    /// `--policy-wait-s`; `wait` waits without a limit.
    #[arg(long, value_enum, default_value = "exit")]
    pub policy_lost: PolicyLostAction,
    /// Write the run summary (JSON) here.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// Results on stdout: for a person, or JSON lines.
    #[arg(long, value_enum, default_value = "human")]
    pub output: Output,
    /// The policy bundle being served: the corridor monitor enforces the corridor it was
    /// trained with (its manifest's `[corridor]` section: anchor selection, ε, σ); a corridor
    /// the monitor cannot honour, and a bundle the policy process would refuse (its manifest
    /// or graph files), are refused at start.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Override one `[monitor]` key of the configuration, after the file and the bundle's
    /// calibrated floors (repeatable; the last one of a key wins): e.g. `--monitor
    /// delta_min=0.02 --monitor alpha=3`. Units as in the configuration (tolerances in metres);
    /// `--print-config` lists the keys and their values.
    #[arg(long = "monitor", value_name = "KEY=VALUE")]
    pub monitor: Vec<String>,
}

/// A process-level problem, one line for the user.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// The configuration.
    #[error(transparent)]
    Config(#[from] corridor_executor::config::ConfigError),
    /// The executor refused to start.
    #[error(transparent)]
    Exec(#[from] corridor_executor::exec::ExecError),
    /// The policy bundle's corridor.
    #[error(transparent)]
    Bundle(#[from] corridor_executor::config::BundleCorridorError),
    /// The policy bundle itself (its manifest or graph files), checked as the policy process
    /// checks it.
    #[error("policy bundle: {0}")]
    PolicyBundle(#[from] corridor_bundle::BundleError),
    /// The iceoryx2 services.
    #[error("iceoryx2: {0}")]
    Ipc(#[from] corridor_ipc::IpcError),
    /// Signals, threads, files, JSON.
    #[error(transparent)]
    Process(#[from] ProcessError),
    /// Lockstep: no policy connected within `--policy-wait-s`.
    #[error("lockstep: no policy connected to {service} within {limit_s} s (--policy-wait-s); start the policy first, or pass --policy-lost wait to wait for it")]
    NoPolicy {
        /// The chunk service waited on.
        service: String,
        /// The limit (s).
        limit_s: u64,
    },
    /// `--print-config`: the configuration as TOML.
    #[error("cannot print the configuration: {0}")]
    PrintConfig(#[from] toml::ser::Error),
    /// A `--monitor KEY=VALUE` override that names no `[monitor]` key or has a bad value.
    #[error("--monitor {arg}: {reason}")]
    MonitorOverride {
        /// The argument as given.
        arg: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Applies `--monitor KEY=VALUE` overrides to `m`, in order. The value is read as a TOML value
/// (a bare word as a string, an integer where the key is a float as that float) and must have
/// the key's type; the domains are checked afterwards with the whole configuration.
pub fn apply_monitor_overrides(m: &mut corridor::MonitorConfig, overrides: &[String]) -> Result<(), AppError> {
    for arg in overrides {
        let err = |reason: String| AppError::MonitorOverride { arg: arg.clone(), reason };
        let (key, text) = arg.split_once('=').ok_or_else(|| err("expected KEY=VALUE".into()))?;
        let (key, text) = (key.trim(), text.trim());
        let toml::Value::Table(mut table) = toml::Value::try_from(*m).map_err(|e| err(e.to_string()))? else {
            return Err(err("the [monitor] settings are not a table".into()));
        };
        let Some(old) = table.get(key) else {
            let keys: Vec<&str> = table.keys().map(String::as_str).collect();
            return Err(err(format!("unknown key '{key}' (keys: {})", keys.join(", "))));
        };
        let parsed = toml::from_str::<toml::Table>(&format!("v = {text}")).ok().and_then(|mut t| t.remove("v"));
        let value = match (old, parsed) {
            (toml::Value::Float(_), Some(toml::Value::Integer(i))) => toml::Value::Float(i as f64),
            (_, Some(v)) => v,
            (toml::Value::String(_), None) => toml::Value::String(text.to_string()),
            (_, None) => return Err(err(format!("'{text}' is not a {}", old.type_str()))),
        };
        if std::mem::discriminant(old) != std::mem::discriminant(&value) {
            return Err(err(format!("'{text}' is a {}, {key} is a {}", value.type_str(), old.type_str())));
        }
        table.insert(key.to_string(), value);
        *m = toml::Value::Table(table).try_into().map_err(|e: toml::de::Error| err(e.message().to_string()))?;
    }
    Ok(())
}

static LOG_STOP: AtomicBool = AtomicBool::new(false);
static LIVENESS_STOP: AtomicBool = AtomicBool::new(false);

/// SIGINT/SIGTERM: stop after the current tick; SIGUSR1: the operator resets a latch.
pub fn install_signals() -> Result<&'static AtomicBool, ProcessError> {
    signals::install_reset_handler()?;
    signals::install_stop_handlers()
}

/// Lockstep: hold simulated time until a policy is connected (or `limit` passes, or a signal).
/// A lockstep episode is reproducible only if the policy answers its first request: its wait
/// for a chunk (`--chunk-wait-ms`) is sized for inference, not for a policy process still
/// loading its model, and an observation published before the policy subscribed is lost.
/// A chunk publisher left registered by a dead process does not count. No policy within the
/// limit: an error with `PolicyLostAction::Exit`; `Wait` has no limit.
fn wait_for_policy(services: &Services, limit: Duration, on_lost: PolicyLostAction) -> Result<(), AppError> {
    use corridor_ipc::{Channel, PublisherState};
    let connected = || services.chunk_publisher_state() == PublisherState::Alive && services.participants(Channel::Observation).subscribers >= 1;
    if limit.is_zero() || connected() {
        return Ok(());
    }
    let chunk = services.service_name::<ActionChunk>();
    match on_lost {
        PolicyLostAction::Exit => tracing::info!(limit_s = limit.as_secs(), service = %chunk, "lockstep: waiting for a policy to connect (--policy-wait-s)"),
        PolicyLostAction::Wait => tracing::info!(service = %chunk, "lockstep: waiting for a policy to connect, without a limit (--policy-lost wait)"),
    }
    let until = std::time::Instant::now() + limit;
    while !connected() {
        if shutdown_requested() {
            return Ok(());
        }
        if on_lost == PolicyLostAction::Exit && std::time::Instant::now() >= until {
            return Err(AppError::NoPolicy { service: chunk.to_string(), limit_s: limit.as_secs() });
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::info!("lockstep: policy connected");
    Ok(())
}

/// What the liveness thread found, for the control thread to read without a lock.
#[derive(Debug, Default)]
struct LinkState {
    /// A `PolicyLink` as u8 (0 unknown, 1 connected, 2 gone).
    link: AtomicU8,
    /// Policies lost so far (each connected → gone).
    losses: AtomicU64,
}

impl LinkState {
    fn link(&self) -> PolicyLink {
        match self.link.load(Ordering::Acquire) {
            1 => PolicyLink::Connected,
            2 => PolicyLink::Gone,
            _ => PolicyLink::Unknown,
        }
    }
}

/// The thread that watches the policy: every [`LIVENESS_PERIOD`] it asks iceoryx2 whether the
/// chunk service's publisher is there and its process alive. It runs on its own iceoryx2 node
/// (ports and nodes of this flavour are single-threaded, and the check reads node files and
/// allocates: nothing for the control thread). A policy seen alive whose publisher is then
/// dead (SIGKILL, a crash) or gone (it exited) is one loss, logged here and counted in
/// `LinkState::losses`; the control loop hands it to the executor.
fn spawn_liveness(prefix: String, state: Arc<LinkState>, stop: &'static AtomicBool) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new().name("executor-alive".into()).spawn(move || {
        use corridor_ipc::PublisherState;
        let services = match Services::builder().prefix(prefix).node_name("corridor-executor-liveness").open() {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(error = %e, "cannot watch the policy's liveness: a dead policy is noticed only by stale_after_ms (and in lockstep by unanswered requests)");
                return;
            }
        };
        let mut off = corridor_executor::rt::OffControlCpu::new();
        let mut alive = false;
        while !stop.load(Ordering::Relaxed) {
            off.check();
            let now = services.chunk_publisher_state();
            match now {
                PublisherState::Alive => {
                    if !alive {
                        tracing::info!("policy connected: its chunk publisher is alive");
                    }
                    alive = true;
                    state.link.store(1, Ordering::Release);
                }
                PublisherState::Dead | PublisherState::Absent if alive => {
                    alive = false;
                    let how = if now == PublisherState::Dead { "its process died" } else { "it closed its chunk publisher" };
                    tracing::warn!(fault = "policy_gone", "policy gone: {how}");
                    state.link.store(2, Ordering::Release);
                    state.losses.fetch_add(1, Ordering::AcqRel);
                }
                _ => {}
            }
            std::thread::sleep(LIVENESS_PERIOD);
        }
    })
}

/// Whether SIGINT/SIGTERM arrived.
pub fn shutdown_requested() -> bool {
    signals::stop_requested()
}

/// Logs to stderr, `RUST_LOG` (default `info`); colour only on a terminal.
pub fn init_logging() {
    corridor_process::init_logging("info");
}

/// The chunk subscriber and what the liveness thread found of its publisher.
struct IpcSource {
    sub: Subscriber<ActionChunk>,
    /// Receive errors.
    errors: u64,
    /// Queue depth: the most chunks one poll drains.
    depth: usize,
    /// The last poll drained a full queue (more may have arrived, the oldest been dropped).
    full: bool,
    /// The liveness thread's findings.
    link: Arc<LinkState>,
    /// Losses already handed to the loop.
    losses_seen: u64,
}
impl ChunkSource for IpcSource {
    fn poll(&mut self, f: &mut dyn FnMut(&ActionChunk)) {
        // Drain the queue (bounded by its depth), each chunk read in place.
        self.full = false;
        for _ in 0..self.depth {
            match self.sub.try_receive() {
                Ok(Some(c)) => f(&c),
                Ok(None) => return,
                Err(_) => {
                    self.errors += 1;
                    return;
                }
            }
        }
        // As many as the queue holds: more may have arrived, and the oldest been dropped.
        self.full = true;
    }
    fn overflowed(&self) -> bool {
        self.full
    }
    fn link(&self) -> PolicyLink {
        self.link.link()
    }
    fn take_lost(&mut self) -> bool {
        let n = self.link.losses.load(Ordering::Acquire);
        let lost = n != self.losses_seen;
        self.losses_seen = n;
        lost
    }
}

struct IpcSink(Publisher<Observation>, Publisher<Telemetry>, u64);
impl Sink for IpcSink {
    fn observation(&mut self, o: &Observation) {
        if self.0.send_copy(o).is_err() {
            self.2 += 1;
        }
    }
    fn telemetry(&mut self, t: &Telemetry) {
        if self.1.send_copy(t).is_err() {
            self.2 += 1;
        }
    }
}

/// The SIGUSR1 operator reset, around the application's supervisor.
struct Operator<'a, R: Robot>(&'a mut dyn Supervisor<R>);
impl<R: Robot> Supervisor<R> for Operator<'_, R> {
    fn observe(&mut self, robot: &R, obs: &mut Observation) {
        self.0.observe(robot, obs);
    }
    fn after_tick(&mut self, ex: &mut Executor<R>, now_ns: u64) -> Stop {
        if signals::take_reset() {
            tracing::info!("SIGUSR1: resetting the latch");
            ex.reset_latch(now_ns);
        }
        self.0.after_tick(ex, now_ns)
    }
}

impl ProcessArgs {
    /// The effective configuration (file, then `--prefix`, the bundle's corridor and
    /// calibrated floors, then `--monitor` overrides), checked; `None` after printing it
    /// for `--print-config`.
    pub fn load_config(&self) -> Result<Option<ExecutorConfig>, AppError> {
        let mut cfg = match &self.config {
            Some(p) => ExecutorConfig::from_file(p)?,
            None => ExecutorConfig::default(),
        };
        if let Some(p) = &self.prefix {
            cfg.services.prefix = p.clone();
        }
        if let Some(dir) = &self.bundle {
            let spec = ExecutorConfig::bundle_corridor(dir)?;
            cfg.apply_corridor(&spec, dir)?;
            tracing::info!(bundle = %dir.display(), selection = spec.selection.name(), sigma = spec.sigma, k = spec.k, "corridor from the policy bundle");
            match ExecutorConfig::bundle_monitor(dir)? {
                Some(m) => {
                    cfg.apply_monitor(&m);
                    tracing::info!(delta_min_mm = m.delta_min * 1e3, drift_min_mm = m.drift_min * 1e3, source = m.source.as_deref().unwrap_or("-"), "corridor tolerances calibrated by the policy bundle");
                }
                None => tracing::info!("the policy bundle has no calibrated [monitor] tolerances: the configuration's are used"),
            }
            // The bundle, as the policy process checks it before loading its graphs: an executor
            // does not start for a policy that cannot. A manifest-only folder (what a server of a
            // PyTorch checkpoint writes for the executor) has no graphs to check.
            corridor_bundle::Bundle::check(dir, corridor_bundle::Graphs::IfPresent)?;
        }
        if !self.monitor.is_empty() {
            apply_monitor_overrides(&mut cfg.monitor, &self.monitor)?;
            tracing::info!(overrides = ?self.monitor, "monitor settings overridden on the command line");
        }
        cfg.check()?;
        if self.print_config {
            print!("{}", toml::to_string_pretty(&cfg)?);
            return Ok(None);
        }
        Ok(Some(cfg))
    }
}

/// An executor process: the executor on `R`, its services, logger and clock.
pub struct Process<R: Robot> {
    ex: Executor<R>,
    source: IpcSource,
    sink: IpcSink,
    log: EventLog,
    log_thread: Option<std::thread::JoinHandle<()>>,
    liveness_thread: Option<std::thread::JoinHandle<()>>,
    policy_lost: bool,
    stats: LoopStats,
    args: ProcessArgs,
    sim_clock: SimClock,
    wall_clock: WallClock,
    episodes: Vec<EpisodeResult>,
    /// SIGINT/SIGTERM's flag.
    shutdown: &'static AtomicBool,
    robot_link: Option<RobotLink>,
    _services: Services,
}

impl<R: Robot> core::fmt::Debug for Process<R> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Process").field("ex", &self.ex).finish_non_exhaustive()
    }
}

/// Lockstep simulated time starts here (ns), so that no time stamp is zero.
const SIM_T0_NS: u64 = 1_000_000_000;

impl<R: Robot> Process<R> {
    /// Open the services, start the logger, build the executor on `robot`, and (wall clock)
    /// apply the real-time settings. Installs the signal handlers.
    pub fn start(args: &ProcessArgs, cfg: ExecutorConfig, robot: R, node_name: &str) -> Result<Self, AppError> {
        let shutdown = install_signals()?;
        let services = Services::builder().prefix(cfg.services.prefix.clone()).node_name(node_name).open()?;
        let link = Arc::new(LinkState::default());
        let source = IpcSource { sub: services.chunk_subscriber()?, errors: 0, depth: services.config().subscriber_buffer.max(1), full: false, link: link.clone(), losses_seen: 0 };
        let sink = IpcSink(services.observation_publisher()?, services.telemetry_publisher()?, 0);
        let (log, log_thread) = runner::spawn_logger(&LOG_STOP).map_err(|source| ProcessError::Thread { what: "logger", source })?;
        let liveness_thread = spawn_liveness(services.config().prefix.clone(), link, &LIVENESS_STOP).map_err(|source| ProcessError::Thread { what: "liveness", source })?;
        let rt = cfg.rt;
        let wall = args.clock == ClockKind::Wall;
        let now0 = if wall { monotonic_ns() } else { SIM_T0_NS };
        let mut cfg = cfg;
        if !wall {
            // Lockstep ticks run as fast as the compute allows: a trajectory asked for a few
            // ticks ahead would come back after its switch, a thread's work for nothing.
            cfg.prefetch_ticks = 0;
        }
        let ex = Executor::new(cfg, robot, now0)?;
        if wall {
            let applied = corridor_executor::rt::apply(&rt);
            tracing::info!(?applied, "real-time settings");
        }
        if !wall {
            wait_for_policy(&services, Duration::from_secs(args.policy_wait_s), args.policy_lost)?;
        }
        tracing::info!(prefix = %services.config().prefix, clock = args.clock.name(), "executor up; waiting for chunks");
        Ok(Self {
            ex,
            source,
            sink,
            log,
            log_thread: Some(log_thread),
            liveness_thread: Some(liveness_thread),
            policy_lost: false,
            stats: LoopStats::default(),
            args: args.clone(),
            sim_clock: SimClock::new(SIM_T0_NS),
            wall_clock: rt.wall_clock(),
            episodes: Vec::new(),
            shutdown,
            robot_link: None,
            _services: services,
        })
    }

    /// The executor (between runs: reset a simulation, read counters).
    pub fn executor(&mut self) -> &mut Executor<R> {
        &mut self.ex
    }

    /// Now on the loop's clock (ns).
    pub fn now(&self) -> u64 {
        match self.args.clock {
            ClockKind::Wall => self.wall_clock.now_ns(),
            ClockKind::Sim => self.sim_clock.now_ns(),
        }
    }

    /// The process's services (to open more ports on its node, e.g. the camera path's).
    pub fn services(&self) -> &Services {
        &self._services
    }

    /// The loop's statistics so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// Run the loop until `sup` says stop or a shutdown signal arrives (or, lockstep with
    /// `--policy-lost exit`, the policy is lost: [`Process::policy_lost`]).
    pub fn run(&mut self, sup: &mut dyn Supervisor<R>) {
        let mut op = Operator(sup);
        let mut io = Io { source: &mut self.source, sink: &mut self.sink, log: &mut self.log, supervisor: &mut op, shutdown: self.shutdown };
        match self.args.clock {
            ClockKind::Wall => runner::run(&mut self.ex, &mut self.wall_clock, &mut io, &mut self.stats),
            ClockKind::Sim => {
                let on_lost = match self.args.policy_lost {
                    PolicyLostAction::Exit => runner::OnLost::End,
                    PolicyLostAction::Wait => runner::OnLost::WaitForNew,
                };
                let opts = runner::Lockstep { wait: Duration::from_millis(self.args.chunk_wait_ms), lost_after_misses: LOST_AFTER_MISSES, on_lost };
                if runner::run_lockstep_with(&mut self.ex, &mut self.sim_clock, &mut io, &mut self.stats, opts) == RunEnd::PolicyLost {
                    self.policy_lost = true;
                }
            }
        }
    }

    /// Run the loop paced by the robot (its state packets are the clock; `clock` reads the
    /// robot's time) until `sup` says stop or a shutdown signal arrives: see
    /// [`runner::run_paced`]. For a wall-clock process only.
    pub fn run_paced<C: Clock>(&mut self, sup: &mut dyn Supervisor<R>, clock: &mut C) {
        let mut op = Operator(sup);
        let mut io = Io { source: &mut self.source, sink: &mut self.sink, log: &mut self.log, supervisor: &mut op, shutdown: self.shutdown };
        runner::run_paced(&mut self.ex, clock, &mut io, &mut self.stats);
    }

    /// The robot link's figures, for the run summary ([`Process::finish`]).
    pub fn set_robot_link(&mut self, link: RobotLink) {
        self.robot_link = Some(link);
    }

    /// Lockstep with `--policy-lost exit`: the policy was lost and the run ends (run no more
    /// episodes; [`Process::finish`] exits with [`EXIT_POLICY_LOST`]).
    pub fn policy_lost(&self) -> bool {
        self.policy_lost
    }

    /// Record and print an episode's outcome.
    pub fn report_episode(&mut self, r: EpisodeResult) -> Result<(), AppError> {
        match self.args.output {
            Output::Human => println!("{r}"),
            Output::Jsonl => println!("{}", serde_json::to_string(&RunEvent::Episode(r.clone())).map_err(ProcessError::from)?),
        }
        self.episodes.push(r);
        Ok(())
    }

    /// Stop the logger, print the summary, write `--summary-json`; the summary and the exit
    /// code (0; 130 after SIGINT/SIGTERM; [`EXIT_POLICY_LOST`] when a lockstep run ended
    /// because its policy was lost).
    pub fn finish(mut self, task: &str) -> Result<(RunSummary, std::process::ExitCode), AppError> {
        LIVENESS_STOP.store(true, Ordering::Relaxed);
        if let Some(h) = self.liveness_thread.take() {
            let _ = h.join();
        }
        LOG_STOP.store(true, Ordering::Relaxed);
        if let Some(h) = self.log_thread.take() {
            let _ = h.join();
        }
        let episodes = std::mem::take(&mut self.episodes);
        let mut s = RunSummary::new(
            task,
            self.args.clock.name(),
            episodes,
            self.ex.chunks_accepted(),
            self.ex.faults(),
            self.ex.transitions(),
            Timing { lateness: &self.stats.lateness, compute: &self.stats.compute, overruns: self.stats.overruns },
            self.source.errors + self.sink.2 + self.sink.0.wake_errors(),
            self.log.dropped + self.ex.events_dropped(),
        );
        if self.args.clock == ClockKind::Wall {
            let c = self.wall_clock.late_counts();
            s.late_ticks = Some(LateTicks { woke_late: c.woke_late, lost_cpu_spinning: c.lost_cpu_spinning });
        }
        s.robot_link = self.robot_link.take();
        match self.args.output {
            Output::Human => println!("{}", s.human()),
            Output::Jsonl => println!("{}", serde_json::to_string(&RunEvent::Summary(Box::new(s.clone()))).map_err(ProcessError::from)?),
        }
        if let Some(path) = &self.args.summary_json {
            corridor_process::write_json(path, &s, false)?;
        }
        let code = if shutdown_requested() {
            std::process::ExitCode::from(130)
        } else if self.policy_lost {
            std::process::ExitCode::from(EXIT_POLICY_LOST)
        } else {
            std::process::ExitCode::SUCCESS
        };
        Ok((s, code))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use corridor::{MonitorConfig, SelectionMode};

    fn args(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn monitor_overrides_set_fields_in_order() {
        let mut m = MonitorConfig::default();
        apply_monitor_overrides(&mut m, &args(&["delta_min=0.02", "alpha=3", "sustain_checks=4", "selection=uniform", "alpha = 2.5"])).expect("valid overrides");
        assert_eq!(m.delta_min, 0.02);
        assert_eq!(m.alpha, 2.5, "the last override of a key wins; an integer is taken for a float key");
        assert_eq!(m.sustain_checks, 4);
        assert_eq!(m.selection, SelectionMode::Uniform);
        let d = MonitorConfig::default();
        assert_eq!((m.drift_min, m.drift_frac, m.sigma), (d.drift_min, d.drift_frac, d.sigma), "other keys untouched");
    }

    #[test]
    fn bad_monitor_overrides_are_one_line_errors() {
        for (bad, needle) in [("nope=1", "unknown key 'nope'"), ("delta_min", "expected KEY=VALUE"), ("delta_min=abc", "is not a float"), ("delta_min=\"x\"", "is a string"), ("sustain_checks=1.5", "is a float"), ("selection=zigzag", "zigzag"), ("sustain_checks=-1", "")] {
            let mut m = MonitorConfig::default();
            let e = apply_monitor_overrides(&mut m, &args(&[bad])).expect_err(bad).to_string();
            assert!(e.starts_with(&format!("--monitor {bad}: ")) && e.contains(needle) && !e.contains('\n'), "{bad}: {e}");
            assert_eq!(m, MonitorConfig::default(), "a refused override changes nothing");
        }
    }
}
