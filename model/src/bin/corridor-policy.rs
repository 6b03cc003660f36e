//! `corridor-policy`: the policy process. See `corridor-policy --help` and `model/README.md`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::{Args, Parser, Subcommand, ValueEnum};
use corridor_ipc::Services;
use corridor_model::bench::run_bench;
use corridor_model::{OnnxOptions, OnnxPolicy, Policy, Runner, RunnerConfig, ScriptedExpert};
use corridor_tasks::ChunkConfig;

/// Set by the SIGINT/SIGTERM handler; polled by the loop.
static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_sig: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP.store(true, Ordering::Relaxed);
}

fn install_signal_handlers() -> Result<(), String> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: `on_signal` is an `extern "C" fn(c_int)` that only performs an atomic store,
        // which is async-signal-safe; `sa` is fully initialised (zeroed, then the handler and
        // an empty mask set) before `sigaction` reads it.
        let rc = unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            sa.sa_flags = libc::SA_RESTART;
            libc::sigaction(sig, &sa, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(format!("cannot install the handler for signal {sig}"));
        }
    }
    Ok(())
}

#[derive(Parser, Debug)]
#[command(
    name = "corridor-policy",
    version,
    about = "CorridorVLA policy process: observations in, action chunks with anchors out (iceoryx2)",
    long_about = "CorridorVLA policy process.\n\n\
Subscribes `{prefix}/observation` and publishes `{prefix}/chunk` (iceoryx2 shared memory). \
A chunk is T extended actions [Δpos, Δrot, gripper, planned Δp] plus K anchor increments, \
stamped with the observation's seq/time and the send time. It is computed\n\
  * at once when an observation carries OBS_FLAG_EPISODE_START or OBS_FLAG_REQUEST_CHUNK (lockstep),\n\
  * otherwise when at most --threshold × T steps of the last chunk remain (one observation per chunk step).\n\
A chunk that is not finite or fails ActionChunk::validate is never sent, only counted.\n\n\
Modes: `--mode onnx --bundle DIR` runs a policy bundle (encoder.onnx, expert.onnx, manifest.toml; \
see model/README.md) with the flow-matching Euler sampler; `--mode expert` runs the built-in scripted \
reach/push/pick-place expert.\n\n\
`corridor-policy bench --bundle DIR` prints chunk latency p50/p99 as one JSON line.\n\n\
Stops cleanly on SIGINT/SIGTERM. Logs go to stderr (RUST_LOG=debug for more).",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Measure chunk latency (encoder + N expert steps + IPC send); prints one JSON line.
    Bench(BenchArgs),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Mode {
    /// An ONNX policy bundle (needs --bundle).
    Onnx,
    /// The built-in scripted expert.
    Expert,
}

#[derive(Args, Debug, Clone)]
struct PolicyArgs {
    /// Which policy.
    #[arg(long, value_enum, default_value_t = Mode::Onnx)]
    mode: Mode,
    /// Policy bundle folder (mode onnx).
    #[arg(long, value_name = "DIR")]
    bundle: Option<PathBuf>,
    /// ONNX Runtime library (default: $ORT_DYLIB_PATH, else the one `make setup` installed).
    #[arg(long, value_name = "FILE")]
    ort_lib: Option<PathBuf>,
    /// Intra-op threads per ONNX session.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Seed of the sampler's noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Chunk length T of the scripted expert.
    #[arg(long, default_value_t = 50)]
    expert_t: usize,
    /// Anchors K of the scripted expert.
    #[arg(long, default_value_t = 3)]
    expert_k: usize,
}

#[derive(Args, Debug)]
struct RunArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// iceoryx2 service-name prefix ({prefix}/chunk, {prefix}/observation).
    #[arg(long, default_value = corridor_ipc::DEFAULT_PREFIX)]
    prefix: String,
    /// Infer when at most this fraction of the last chunk's T steps remains (0..=1), like
    /// LeRobot's chunk_size_threshold.
    #[arg(long, default_value_t = 0.5)]
    threshold: f64,
    /// Only infer on OBS_FLAG_REQUEST_CHUNK / OBS_FLAG_EPISODE_START (and before the first chunk).
    #[arg(long)]
    lockstep: bool,
    /// Sleep between polls when no observation is pending (µs).
    #[arg(long, default_value_t = 500)]
    poll_us: u64,
    /// Sequence number of the first chunk (default: the monotonic clock in ns, so a restarted
    /// policy always numbers above its predecessor).
    #[arg(long)]
    first_seq: Option<u64>,
}

#[derive(Args, Debug)]
struct BenchArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// Measured chunks.
    #[arg(long, default_value_t = 1000)]
    iters: usize,
    /// Unmeasured chunks first.
    #[arg(long, default_value_t = 20)]
    warmup: usize,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")))
        .init();
    let result = match cli.command {
        Some(Command::Bench(b)) => bench(b),
        None => run(cli.run),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One clear line for the operator; details are in the message itself.
            eprintln!("corridor-policy: error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn onnx_policy(p: &PolicyArgs) -> Result<OnnxPolicy, String> {
    let dir = p.bundle.as_ref().ok_or("--mode onnx needs --bundle DIR")?;
    let opts = OnnxOptions { ort_lib: p.ort_lib.clone(), intra_threads: p.threads, seed: p.seed };
    OnnxPolicy::load(dir, &opts).map_err(|e| e.to_string())
}

fn expert_policy(p: &PolicyArgs) -> ScriptedExpert {
    ScriptedExpert::new(ChunkConfig { t: p.expert_t, k: p.expert_k, ..ChunkConfig::default() })
}

fn run(args: RunArgs) -> Result<(), String> {
    install_signal_handlers()?;
    let services = Services::builder().prefix(&args.prefix).node_name("corridor-policy").open().map_err(|e| e.to_string())?;
    let observations = services.observation_subscriber().map_err(|e| e.to_string())?;
    let chunks = services.chunk_publisher().map_err(|e| e.to_string())?;
    let first_seq = args.first_seq.unwrap_or_else(corridor_model::clock::monotonic_ns).max(1);
    let cfg = RunnerConfig { threshold: args.threshold, lockstep_only: args.lockstep, first_seq, ..RunnerConfig::default() };
    let poll = Duration::from_micros(args.poll_us.max(1));
    match args.policy.mode {
        Mode::Onnx => serve(onnx_policy(&args.policy)?, &cfg, &services, &observations, &chunks, poll),
        Mode::Expert => serve(expert_policy(&args.policy), &cfg, &services, &observations, &chunks, poll),
    }
}

fn serve<P: Policy>(
    policy: P,
    cfg: &RunnerConfig,
    services: &Services,
    observations: &corridor_ipc::Subscriber<corridor_ipc::Observation>,
    chunks: &corridor_ipc::Publisher<corridor_ipc::ActionChunk>,
    poll: Duration,
) -> Result<(), String> {
    let shape = policy.shape();
    tracing::info!(
        policy = %policy.name(),
        t = shape.t, d = shape.d, k = shape.k,
        step_period_ms = shape.step_period_ns as f64 / 1e6,
        observation = %services.service_name::<corridor_ipc::Observation>(),
        chunk = %services.service_name::<corridor_ipc::ActionChunk>(),
        threshold = cfg.threshold, lockstep = cfg.lockstep_only,
        "policy ready"
    );
    let mut runner = Runner::new(policy, cfg);
    runner.run(observations, chunks, &STOP, poll).map_err(|e| e.to_string())?;
    let c = runner.counters();
    tracing::info!(counters = %serde_json::to_string(c).unwrap_or_default(), "policy stopped");
    Ok(())
}

fn bench(args: BenchArgs) -> Result<(), String> {
    let report = match args.policy.mode {
        Mode::Onnx => run_bench(onnx_policy(&args.policy)?, args.iters, args.warmup),
        Mode::Expert => run_bench(expert_policy(&args.policy), args.iters, args.warmup),
    }
    .map_err(|e| e.to_string())?;
    let line = serde_json::to_string(&report).map_err(|e| e.to_string())?;
    println!("{line}");
    Ok(())
}
