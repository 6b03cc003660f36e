//! `corridor-executor`: the fixed-rate action-chunk executor process.
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Parser, ValueEnum};
use corridor::{ActionChunk, Observation, Telemetry};
use corridor_executor::clock::{SimClock, WallClock};
use corridor_executor::runner::{self, ChunkSource, Sink, Stop};
use corridor_executor::{Executor, ExecutorConfig, Fault, State};
use corridor_ipc::{Publisher, Services, Subscriber};
use sim_bridge::{ArmConfig, KinematicPlant, MujocoPlant, Plant, Task};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PlantKind {
    /// The bundled headless MuJoCo arm (or `--mjcf`).
    Mujoco,
    /// The kinematic mock (no physics; for quick checks).
    Mock,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum ClockKind {
    /// Real time at the configured rate (absolute deadlines).
    Wall,
    /// Simulated time in lockstep with the policy: each chunk request waits for its answer.
    Sim,
}

/// The CorridorVLA real-time executor.
///
/// Subscribes to action chunks (`{prefix}/chunk`) from `corridor-policy`, stitches them into one
/// smooth joint-space motion with Ruckig within the arm's position/velocity/acceleration/jerk
/// limits, checks the realized end-effector motion against the anchor corridor, and falls back
/// (Nominal → Stopping → Holding, Latched after repeated faults) when it leaves it or the policy
/// goes stale. Publishes observations (`{prefix}/observation`) at the chunk-step rate and
/// telemetry (`{prefix}/telemetry`). Runs episodes of a task on the headless MuJoCo arm.
///
/// SIGINT/SIGTERM stop cleanly (summary printed); SIGUSR1 resets a latched executor.
#[derive(Debug, Parser)]
#[command(version, about, long_about)]
struct Cli {
    /// TOML configuration (see `--print-config` for every key and its default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Plant to drive.
    #[arg(long, value_enum, default_value = "mujoco")]
    plant: PlantKind,
    /// Another MJCF arm instead of the bundled one (needs `--arm-config`).
    #[arg(long, requires = "arm_config")]
    mjcf: Option<PathBuf>,
    /// Joint/actuator/site names of `--mjcf`, as TOML (see sim_bridge/assets/panda_arm.toml).
    #[arg(long)]
    arm_config: Option<PathBuf>,
    /// Task: reach, push or pick_place.
    #[arg(long, default_value = "pick_place")]
    task: String,
    /// Episodes to run (each ends on success or at the task's time limit).
    #[arg(long, default_value_t = 1)]
    episodes: u32,
    /// Seed of the first episode's scene (episode i uses seed + i).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Clock: real time, or lockstep simulated time.
    #[arg(long, value_enum, default_value = "wall")]
    clock: ClockKind,
    /// iceoryx2 service-name prefix (overrides the config).
    #[arg(long)]
    prefix: Option<String>,
    /// Lockstep: wall time to wait for a requested chunk before moving on (ms).
    #[arg(long, default_value_t = 2000)]
    chunk_wait_ms: u64,
    /// Write a JSON summary of the run here.
    #[arg(long)]
    summary_json: Option<PathBuf>,
}

static SHUTDOWN: AtomicBool = AtomicBool::new(false);
static LOG_STOP: AtomicBool = AtomicBool::new(false);
static RESET: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(sig: libc::c_int) {
    if sig == libc::SIGUSR1 {
        RESET.store(true, Ordering::Relaxed);
    } else {
        SHUTDOWN.store(true, Ordering::Relaxed);
    }
}

fn install_signals() {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGUSR1] {
        // SAFETY: the handler only stores to atomics (async-signal-safe); the cast is the
        // sighandler_t representation of a C function pointer.
        unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
    }
}

struct IpcSource(Subscriber<ActionChunk>, u64);
impl ChunkSource for IpcSource {
    fn poll(&mut self, f: &mut dyn FnMut(&ActionChunk)) {
        match self.0.try_receive() {
            Ok(Some(c)) => f(&c),
            Ok(None) => {}
            Err(_) => self.1 += 1,
        }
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_target(false)
        .with_writer(std::io::stderr)
        .init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("corridor-executor: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode, String> {
    let mut cfg = match &cli.config {
        Some(p) => ExecutorConfig::from_file(p).map_err(|e| e.to_string())?,
        None => ExecutorConfig::default(),
    };
    if let Some(p) = &cli.prefix {
        cfg.services.prefix = p.clone();
    }
    cfg.check().map_err(|e| e.to_string())?;
    if cli.print_config {
        print!("{}", toml::to_string_pretty(&cfg).map_err(|e| e.to_string())?);
        return Ok(ExitCode::SUCCESS);
    }
    let task = Task::from_name(&cli.task).ok_or_else(|| format!("unknown task '{}' (reach, push, pick_place)", cli.task))?;
    match cli.plant {
        PlantKind::Mock => drive(&cli, cfg, task, KinematicPlant::new(0.001)),
        PlantKind::Mujoco => {
            let plant = match &cli.mjcf {
                Some(path) => {
                    let arm_path = cli.arm_config.as_ref().ok_or("--mjcf needs --arm-config")?;
                    let text = std::fs::read_to_string(arm_path).map_err(|e| format!("cannot read {}: {e}", arm_path.display()))?;
                    let arm = ArmConfig::from_toml_str(&text).map_err(|e| e.to_string())?;
                    MujocoPlant::from_path(path, arm).map_err(|e| e.to_string())?
                }
                None => MujocoPlant::bundled().map_err(|e| e.to_string())?,
            };
            drive(&cli, cfg, task, plant)
        }
    }
}

fn drive<P: Plant>(cli: &Cli, cfg: ExecutorConfig, task: Task, plant: P) -> Result<ExitCode, String> {
    install_signals();
    let services = Services::builder().prefix(cfg.services.prefix.clone()).node_name("corridor-executor").open().map_err(|e| e.to_string())?;
    let mut source = IpcSource(services.chunk_subscriber().map_err(|e| e.to_string())?, 0);
    let mut sink = IpcSink(services.observation_publisher().map_err(|e| e.to_string())?, services.telemetry_publisher().map_err(|e| e.to_string())?, 0);
    let (mut log, log_thread) = runner::spawn_logger(&LOG_STOP).map_err(|e| e.to_string())?;
    let rt = cfg.rt;
    let wall = matches!(cli.clock, ClockKind::Wall);
    let mut sim_clock = SimClock::new(1_000_000_000);
    let mut wall_clock = WallClock::default();
    let now0 = if wall { corridor_executor::clock::monotonic_ns() } else { 1_000_000_000 };
    let mut ex = Executor::new(cfg, plant, now0).map_err(|e| e.to_string())?;
    if wall {
        let applied = corridor_executor::rt::apply(&rt);
        tracing::info!(?applied, "real-time settings");
    }
    tracing::info!(prefix = %services.config().prefix, task = %task, episodes = cli.episodes, clock = ?cli.clock, "executor up; waiting for chunks from corridor-policy");

    let mut results = Vec::new();
    for ep in 0..cli.episodes {
        if SHUTDOWN.load(Ordering::Relaxed) {
            break;
        }
        let seed = cli.seed + ep as u64;
        let now = if wall { wall_clock_now() } else { sim_clock_now(&sim_clock) };
        ex.reset_episode(task, seed, now).map_err(|e| e.to_string())?;
        let limit_ns = (task.time_limit() * 1e9) as u64;
        let t_start = now;
        let mut success = false;
        let mut until = |ex: &mut Executor<P>, t: u64| {
            if RESET.swap(false, Ordering::Relaxed) {
                tracing::info!("SIGUSR1: resetting the latch");
                ex.reset_latch(t);
            }
            if task.is_success(ex.plant_state()) {
                success = true;
                return Stop::Stop;
            }
            if t.saturating_sub(t_start) >= limit_ns {
                return Stop::Stop;
            }
            Stop::Continue
        };
        let accepted_before = ex.chunks_accepted();
        if wall {
            runner::run(&mut ex, &mut wall_clock, &mut source, &mut sink, &mut log, &SHUTDOWN, &mut until);
        } else {
            runner::run_lockstep(&mut ex, &mut sim_clock, &mut source, &mut sink, &mut log, &SHUTDOWN, std::time::Duration::from_millis(cli.chunk_wait_ms), &mut until);
        }
        let t_end = if wall { wall_clock_now() } else { sim_clock_now(&sim_clock) };
        let dur = (t_end - t_start) as f64 * 1e-9;
        let chunks = ex.chunks_accepted() - accepted_before;
        println!("episode {ep} ({task}, seed {seed}): {} in {dur:.2} s, {chunks} chunks, state {}", if success { "SUCCESS" } else { "fail" }, ex.state().name());
        results.push((ep, seed, success, dur, chunks));
    }
    LOG_STOP.store(true, Ordering::Relaxed);
    let _ = log_thread.join();

    let n = results.len();
    let ok = results.iter().filter(|r| r.2).count();
    let lat = ex.lateness.summary();
    let comp = ex.compute.summary();
    println!("success {ok}/{n}; chunks accepted {}; transitions: {}", ex.chunks_accepted(), transitions(&ex));
    let faults: Vec<(String, u64)> = ex.faults().iter().enumerate().filter(|(_, c)| **c > 0).map(|(i, c)| (Fault::name_of(i).to_string(), *c)).collect();
    println!("faults/rejections: {}", if faults.is_empty() { "none".into() } else { faults.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(", ") });
    println!(
        "timing: lateness p50/p99/p99.9/max {:.1}/{:.1}/{:.1}/{:.1} µs; compute p50/p99/p99.9/max {:.1}/{:.1}/{:.1}/{:.1} µs; overruns {}",
        lat[0] as f64 / 1e3, lat[1] as f64 / 1e3, lat[2] as f64 / 1e3, lat[3] as f64 / 1e3,
        comp[0] as f64 / 1e3, comp[1] as f64 / 1e3, comp[2] as f64 / 1e3, comp[3] as f64 / 1e3, ex.overruns
    );
    if let Some(path) = &cli.summary_json {
        let js = serde_json::json!({
            "task": task.to_string(),
            "episodes": results.iter().map(|r| serde_json::json!({"episode": r.0, "seed": r.1, "success": r.2, "duration_s": r.3, "chunks": r.4})).collect::<Vec<_>>(),
            "success_rate": if n > 0 { ok as f64 / n as f64 } else { 0.0 },
            "chunks_accepted": ex.chunks_accepted(),
            "faults": faults.iter().map(|(k, v)| (k.clone(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
            "transitions_into": State::ALL.iter().map(|s| (s.name().to_string(), serde_json::json!(ex.transitions()[*s as usize]))).collect::<serde_json::Map<_, _>>(),
            "lateness_ns": {"p50": lat[0], "p99": lat[1], "p999": lat[2], "max": lat[3]},
            "compute_ns": {"p50": comp[0], "p99": comp[1], "p999": comp[2], "max": comp[3]},
            "overruns": ex.overruns,
            "lateness_hist_ns": ex.lateness.buckets().collect::<Vec<_>>(),
            "compute_hist_ns": ex.compute.buckets().collect::<Vec<_>>(),
            "clock": if wall { "wall" } else { "sim" },
            "ticks": ex.lateness.count(),
            "ipc_errors": source.1 + sink.2,
            "events_dropped": log.dropped + ex.events_dropped(),
        });
        std::fs::write(path, serde_json::to_string_pretty(&js).map_err(|e| e.to_string())?).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    Ok(if SHUTDOWN.load(Ordering::Relaxed) { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

fn wall_clock_now() -> u64 {
    corridor_executor::clock::monotonic_ns()
}
fn sim_clock_now(c: &SimClock) -> u64 {
    use corridor_executor::clock::Clock;
    c.now_ns()
}

fn transitions<P: Plant>(ex: &Executor<P>) -> String {
    State::ALL.iter().map(|s| format!("{}={}", s.name(), ex.transitions()[*s as usize])).collect::<Vec<_>>().join(" ")
}
