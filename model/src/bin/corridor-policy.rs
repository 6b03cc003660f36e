//! `corridor-policy`: the policy process. See `corridor-policy --help` and `model/README.md`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::{Args, Parser, Subcommand, ValueEnum};
use corridor_ipc::{flags, IpcError, Services};
use corridor_process::ProcessError;
use corridor_model::bench::{run_bench, BenchError};
use corridor_model::chunk_faults::{FaultConfig, FaultKind, PerturbConfig, PerturbError, Perturbed};
use corridor_model::chunking::{GuideMethod, RtcGuide};
use corridor_model::{BundleError, Chunking, FrameGate, Idle, Latency, OnnxOptions, OnnxPolicy, Policy, Runner, RunnerConfig, ScriptedExpert, StepOutcome, WAKE_TIMEOUT};
use corridor_tasks::ChunkConfig;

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
Latency (docs/method.md, \"Latency and real-time chunking\"): `--latency-ms D` makes every chunk take \
effect D ms after its observation (in lockstep stamped in simulated time, so the run stays reproducible); \
`--chunking rtc` freezes the steps of the plan in force that run before the chunk arrives and guides the \
sampler toward it (real-time chunking), `aggregate` averages the overlap (LeRobot's async inference), \
`drop` (default) leaves the passed steps to the executor. The executor's telemetry is read back: its \
state changes and every fault counter that rises are logged, and summed in the closing line.\n\n\
Evaluation perturbations (off by default; see model/src/chunk_faults.rs): `--obs-noise M` adds \
Gaussian noise to the observed positions, `--fault KIND` corrupts every chunk from `--fault-at-s` \
on; the counts are logged at exit (`perturbation stopped`).\n\n\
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
    /// Intra-op threads per ONNX session [range: 1 <= x <= 256]
    #[arg(long, default_value_t = 1, value_parser = flags::int::<usize>(1, 256))]
    threads: usize,
    /// Seed of the sampler's noise [range: 0 <= x <= 2^64-1]
    #[arg(long, default_value_t = 0, value_parser = flags::int::<u64>(0, u64::MAX))]
    seed: u64,
    /// Chunk length T of the scripted expert [range: 1 <= x <= 64]
    #[arg(long, default_value_t = 50, value_parser = flags::int::<u32>(1, corridor::T_MAX as u32))]
    expert_t: u32,
    /// Anchors K of the scripted expert (at most T) [range: 1 <= x <= 8]
    #[arg(long, default_value_t = 3, value_parser = flags::int::<u32>(1, corridor::K_MAX as u32))]
    expert_k: u32,
    /// What a chunk does about the plan that keeps running while it is computed (the
    /// observation reports that plan and the executor's measured delay): `drop` sends it as
    /// computed (the executor drops the steps that passed); `aggregate` averages the overlap
    /// with the old plan (LeRobot's async inference); `rtc` freezes the steps that run before
    /// it arrives and, for a bundle, guides the sampler toward the old plan (real-time chunking;
    /// with no delay measured, as in lockstep without --latency-ms, it is `drop` exactly). The
    /// README's latency table says what each gains and costs
    #[arg(long, value_enum, default_value_t = ChunkingArg::Drop)]
    chunking: ChunkingArg,
    /// `--chunking aggregate`: weight of the old plan's action [range: 0 <= x <= 1]
    #[arg(long, default_value_t = f64::from(Chunking::LEROBOT_OLD_WEIGHT), value_parser = flags::real(0.0, 1.0))]
    aggregate_old_weight: f64,
    /// `--chunking rtc`, a bundle: how the sampler is steered toward the old plan: `none`
    /// samples as without one (the frozen rows are replaced after); `inpaint` sets the guided
    /// rows on the flow path to it after every step; `pull` is the RTC paper's guidance term
    /// (clipped at --rtc-beta), with the identity for the network's Jacobian
    #[arg(long, value_enum, default_value_t = GuideArg::None)]
    rtc_guidance: GuideArg,
    /// `--chunking rtc --rtc-guidance pull`: the guidance clip β [range: 0 <= x <= 100]
    #[arg(long, default_value_t = f64::from(Chunking::RTC_BETA), value_parser = flags::real(0.0, 100.0))]
    rtc_beta: f64,
    /// `--chunking rtc`: steps after the frozen ones that are guided too, with weights
    /// decaying to 0 (the paper's soft mask); 0 guides the frozen rows only [range: 0 <= x <= 64]
    #[arg(long, default_value_t = Chunking::RTC_HORIZON as u32, value_parser = flags::int::<u32>(0, corridor::T_MAX as u32))]
    rtc_horizon: u32,
    /// `--chunking rtc`: add what the policy's own rows would have moved during the frozen
    /// steps back over this many steps after them (0: off), so the chunk rejoins the path it
    /// planned [range: 0 <= x <= 64]
    #[arg(long, default_value_t = Chunking::RTC_CATCH_UP as u32, value_parser = flags::int::<u32>(0, corridor::T_MAX as u32))]
    rtc_catch_up: u32,
}

/// `--rtc-guidance` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum GuideArg {
    /// None: sampled as without a plan, the frozen rows replaced after.
    None,
    /// Inpainting on the flow path.
    Inpaint,
    /// The RTC paper's guidance term.
    Pull,
}

/// `--chunking` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ChunkingArg {
    /// As computed.
    Drop,
    /// LeRobot's weighted average over the overlap.
    Aggregate,
    /// Real-time chunking: frozen prefix, guided sampling.
    Rtc,
}

impl PolicyArgs {
    fn chunking(&self) -> Chunking {
        match self.chunking {
            ChunkingArg::Drop => Chunking::Drop,
            ChunkingArg::Aggregate => Chunking::Aggregate { old_weight: self.aggregate_old_weight as f32 },
            ChunkingArg::Rtc => {
                let method = match self.rtc_guidance {
                    GuideArg::None => GuideMethod::None,
                    GuideArg::Inpaint => GuideMethod::Inpaint,
                    GuideArg::Pull => GuideMethod::Pull { beta: self.rtc_beta as f32 },
                };
                Chunking::Rtc(RtcGuide { method, horizon: self.rtc_horizon as usize, catch_up: self.rtc_catch_up as usize })
            }
        }
    }
}

#[derive(Args, Debug)]
struct RunArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    #[command(flatten)]
    services: corridor_process::PrefixArgs,
    /// Infer when at most this fraction of the last chunk's T steps remains, like LeRobot's
    /// chunk_size_threshold [range: 0 <= x <= 1]
    #[arg(long, default_value_t = 0.5, value_parser = flags::real(0.0, 1.0))]
    threshold: f64,
    /// Only infer on OBS_FLAG_REQUEST_CHUNK / OBS_FLAG_EPISODE_START (and before the first chunk).
    #[arg(long)]
    lockstep: bool,
    /// Sleep between polls when no observation is pending and the executor's wake-up event
    /// (`{prefix}/wake`) cannot be had; with it the policy blocks until the next observation
    /// (µs) [range: 1 <= x <= 1000000]
    #[arg(long, default_value_t = 500, value_parser = flags::int::<u64>(1, 1_000_000))]
    poll_us: u64,
    /// Sequence number of the first chunk (default: the monotonic clock in ns, so a restarted
    /// policy always numbers above its predecessor; 0 is no sequence number)
    /// [range: 1 <= x <= 2^64-1]
    #[arg(long, value_parser = flags::int::<u64>(1, u64::MAX))]
    first_seq: Option<u64>,
    /// A vision bundle: how long an inference waits for a usable frame from `{prefix}/image`
    /// (the camera node, `corridor-camera serve`) before it gives up and sends no chunk (ms).
    /// In lockstep only the observation's own frame is used; on the wall clock the newest one
    /// within the bundle's `[image] max_age_ms` [range: 0 <= x <= 3600000]
    #[arg(long, default_value_t = 2000, value_parser = flags::int::<u64>(0, 3_600_000))]
    frame_wait_ms: u64,
    /// Simulated inference latency (ms): every chunk takes effect this long after the
    /// observation it answers. In lockstep (`corridor-executor --clock sim`) the chunk is stamped
    /// to arrive then in simulated time and the arm executes on meanwhile (reproducible,
    /// independent of load); on the wall clock the policy waits that long before sending
    /// [range: 0 <= x <= 60000]
    #[arg(long, default_value_t = 0.0, value_parser = flags::real(0.0, 60_000.0))]
    latency_ms: f64,
    /// Uniform jitter of the latency, ± this many ms per chunk (seeded) [range: 0 <= x <= 60000]
    #[arg(long, default_value_t = 0.0, value_parser = flags::real(0.0, 60_000.0))]
    latency_jitter_ms: f64,
    /// Seed of the latency jitter [range: 0 <= x <= 2^64-1]
    #[arg(long, default_value_t = 0, value_parser = flags::int::<u64>(0, u64::MAX))]
    latency_seed: u64,
    #[command(flatten)]
    perturb: PerturbArgs,
}

/// `--fault` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum FaultArg {
    /// Δpos rows replaced by a straight motion of --fault-magnitude m per step in a seeded random
    /// direction (one per chunk); planned Δp and anchors kept as predicted.
    Wild,
    /// Δpos rows rotated about world z by --fault-angle-deg (180: horizontal motion reversed,
    /// vertical kept); planned Δp and anchors kept as predicted.
    Lying,
    /// Δpos rows and planned Δp rotated as `lying`; only the anchors keep the prediction.
    #[value(name = "lying_with_plan", alias = "lying-with-plan")]
    LyingWithPlan,
    /// As `wild`, with planned Δp = the rows and anchors re-selected on them: no corridor check
    /// can see it (the control case).
    #[value(name = "wild_consistent", alias = "wild-consistent")]
    WildConsistent,
}

impl From<FaultArg> for FaultKind {
    fn from(f: FaultArg) -> Self {
        match f {
            FaultArg::Wild => FaultKind::Wild,
            FaultArg::Lying => FaultKind::Lying,
            FaultArg::LyingWithPlan => FaultKind::LyingWithPlan,
            FaultArg::WildConsistent => FaultKind::WildConsistent,
        }
    }
}

/// Policy-side perturbations for evaluations (model/src/chunk_faults.rs). None given: the policy
/// runs unwrapped, exactly as without these flags.
#[derive(Args, Debug)]
struct PerturbArgs {
    /// Observation noise: std in metres (per coordinate) of Gaussian noise added to the EE
    /// position, object and goal the policy reads, before inference (both modes; the joint
    /// state and the commanded pose are left exact). Default: off [range: 0 <= x <= 1]
    #[arg(long, value_name = "M", value_parser = flags::real(0.0, 1.0))]
    obs_noise: Option<f64>,
    /// Base seed of the perturbation streams; each episode's noise and fault streams are seeded
    /// from it and the observation's episode counter (reproducible in lockstep, independent of
    /// earlier episodes' draws) [range: 0 <= x <= 2^64-1]
    #[arg(long, value_name = "SEED", default_value_t = 0, value_parser = flags::int::<u64>(0, u64::MAX))]
    perturb_seed: u64,
    /// Inject a faulty policy: from --fault-at-s on, corrupt every chunk after inference. The
    /// corridor compares a chunk's commanded Δpos rows, its planned Δp and its anchors with each
    /// other and with the realized motion; `wild` and `lying` make the actions leave what the
    /// chunk declares (plan and anchors kept), which the corridor exists to catch, while
    /// `wild_consistent` makes all three agree (the control: undetectable by design). Note: the
    /// executor refuses `wild`/`lying` chunks at acceptance (`plan_mismatch`: rows against their
    /// own planned Δp, with the monitor's tolerances capped at `monitor.plan_max`) before the run-time monitor sees them.
    /// Δrot and the gripper are never changed. Default: no fault.
    #[arg(long, value_enum, value_name = "KIND")]
    fault: Option<FaultArg>,
    /// Fault onset, seconds after the episode's first answered observation (observation time
    /// stamps: simulated time in lockstep) [range: 0 <= x <= 86400]
    #[arg(long, value_name = "S", default_value_t = 1.0, requires = "fault", value_parser = flags::real(0.0, 86_400.0))]
    fault_at_s: f64,
    /// `wild*`: ‖Δpos‖ of every corrupted row, metres per chunk step, at most the executor's
    /// default [chunk] max_step_translation, so the chunk passes acceptance bounds
    /// [range: 0 < x <= 0.05]
    #[arg(long, value_name = "X", default_value_t = 0.01, requires = "fault", value_parser = flags::above(0.0, 0.05))]
    fault_magnitude: f64,
    /// `lying*`: rotation of the horizontal motion about world z, degrees [range: -360 <= x <= 360]
    #[arg(long, value_name = "DEG", default_value_t = 180.0, allow_negative_numbers = true, requires = "fault", value_parser = flags::real(-360.0, 360.0))]
    fault_angle_deg: f64,
}

impl PerturbArgs {
    fn config(&self) -> PerturbConfig {
        let fault = self.fault.map(|k| FaultConfig {
            at_s: self.fault_at_s,
            magnitude_m: self.fault_magnitude,
            angle_rad: self.fault_angle_deg.to_radians(),
            ..FaultConfig::new(k.into())
        });
        PerturbConfig { obs_noise_m: self.obs_noise, fault, seed: self.perturb_seed }
    }
}

#[derive(Args, Debug)]
struct BenchArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// Measured chunks [range: 1 <= x <= 10000000]
    #[arg(long, default_value_t = 1000, value_parser = flags::int::<usize>(1, 10_000_000))]
    iters: usize,
    /// Unmeasured chunks first [range: 0 <= x <= 10000000]
    #[arg(long, default_value_t = 20, value_parser = flags::int::<usize>(0, 10_000_000))]
    warmup: usize,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    corridor_process::logging::init_logging_with_targets("info");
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

/// What stops the policy process, one line for the operator.
#[derive(Debug, thiserror::Error)]
enum CliError {
    #[error("--mode onnx needs --bundle DIR")]
    NoBundle,
    #[error(transparent)]
    Perturb(#[from] PerturbError),
    #[error(transparent)]
    Bundle(#[from] BundleError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Bench(#[from] BenchError),
    #[error(transparent)]
    Process(#[from] ProcessError),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
}

fn onnx_policy(p: &PolicyArgs) -> Result<OnnxPolicy, CliError> {
    let dir = p.bundle.as_ref().ok_or(CliError::NoBundle)?;
    let rtc = match p.chunking() {
        Chunking::Rtc(g) => Some(g),
        _ => None,
    };
    let opts = OnnxOptions { ort_lib: p.ort_lib.clone(), intra_threads: p.threads, seed: p.seed, rtc };
    Ok(OnnxPolicy::load(dir, &opts)?)
}

fn expert_policy(p: &PolicyArgs) -> ScriptedExpert {
    // In range by the value parsers (K ≤ T is the one cross-check left; the expert clamps it
    // and says so).
    let (t, k) = (p.expert_t as usize, p.expert_k as usize);
    if k > t {
        tracing::warn!(k, t, "--expert-k exceeds --expert-t: using K = T");
    }
    ScriptedExpert::new(ChunkConfig { t, k: k.min(t), ..ChunkConfig::default() })
}

fn run(args: RunArgs) -> Result<(), CliError> {
    // Refuse bad perturbation settings before anything is opened or loaded.
    let perturb = args.perturb.config();
    perturb.validate()?;
    let stop = corridor_process::install_stop_handlers()?;
    match args.policy.mode {
        Mode::Onnx => serve_loaded(onnx_policy(&args.policy)?, &args, &perturb, stop),
        Mode::Expert => serve_loaded(expert_policy(&args.policy), &args, &perturb, stop),
    }
}

/// Open the services and serve `policy`. Only now, with the model loaded: a connected chunk
/// publisher then means a policy able to answer, which a lockstep executor waits for before
/// its first episode (a cold ONNX Runtime start can take longer than its wait for a chunk).
fn serve_loaded<P: Policy>(policy: P, args: &RunArgs, perturb: &PerturbConfig, stop: &'static AtomicBool) -> Result<(), CliError> {
    let services = Services::builder().prefix(&args.services.prefix).node_name("corridor-policy").open()?;
    let observations = services.observation_subscriber()?;
    let chunks = services.chunk_publisher()?;
    let first_seq = args.first_seq.unwrap_or_else(corridor_model::clock::monotonic_ns).max(1);
    let latency = Latency { ms: args.latency_ms, jitter_ms: args.latency_jitter_ms, seed: args.latency_seed };
    let cfg = RunnerConfig { threshold: args.threshold, lockstep_only: args.lockstep, first_seq, latency, chunking: args.policy.chunking(), ..RunnerConfig::default() };
    let waits = Waits { poll: Duration::from_micros(args.poll_us.max(1)), frame: Duration::from_millis(args.frame_wait_ms), stop };
    if !perturb.is_active() {
        // Also when only `--obs-noise 0` was given: the unperturbed path, unchanged.
        return serve(policy, &cfg, &services, &observations, &chunks, waits);
    }
    serve_perturbed(policy, perturb, &cfg, &services, &observations, &chunks, waits)
}

/// How the serving loop waits: between polls when idle, and for a vision policy's frame.
#[derive(Clone, Copy, Debug)]
struct Waits {
    poll: Duration,
    frame: Duration,
    /// SIGINT/SIGTERM's flag: the loop ends when it is set.
    stop: &'static AtomicBool,
}

/// A vision policy's frames (`None` for a state policy).
fn frame_gate<P: Policy>(policy: &P, cfg: &RunnerConfig, services: &Services, wait: Duration) -> Result<Option<FrameGate>, CliError> {
    let Some(spec) = policy.image_spec() else { return Ok(None) };
    let cam = services.camera_services()?;
    let sub = cam.image_subscriber()?;
    tracing::info!(
        image = %format!("{}/image", services.config().prefix),
        views = spec.views, width = spec.width, height = spec.height,
        max_age_ms = spec.max_age_ns as f64 / 1e6, own_frame_only = cfg.lockstep_only,
        "vision policy: frames from the camera node"
    );
    Ok(Some(FrameGate::new(sub, wait, cfg.lockstep_only)))
}

fn log_ready<P: Policy>(policy: &P, cfg: &RunnerConfig, services: &Services) {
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
}

fn serve<P: Policy>(
    policy: P,
    cfg: &RunnerConfig,
    services: &Services,
    observations: &corridor_ipc::Subscriber<corridor_ipc::Observation>,
    chunks: &corridor_ipc::Publisher<corridor_ipc::ActionChunk>,
    waits: Waits,
) -> Result<(), CliError> {
    let Waits { poll, frame: frame_wait, stop } = waits;
    log_ready(&policy, cfg, services);
    let frames = frame_gate(&policy, cfg, services, frame_wait)?;
    let mut runner = Runner::new(policy, cfg).with_feedback(services.telemetry_subscriber()?);
    if let Some(g) = frames {
        runner = runner.with_frames(g);
    }
    runner.run(observations, chunks, stop, &idle(services, poll))?;
    log_stopped(&runner);
    Ok(())
}

/// Block on the executor's wake-up between observations; poll every `poll` without it.
fn idle(services: &Services, poll: Duration) -> Idle {
    match services.wake_listener() {
        Ok(w) => Idle::new(Some(w), WAKE_TIMEOUT, poll),
        Err(e) => {
            tracing::warn!(error = %e, poll_us = poll.as_micros() as u64, "no wake-up listener: polling for observations");
            Idle::polling(poll)
        }
    }
}

/// The closing lines: what the policy did, and what the executor said back.
fn log_stopped<P: Policy>(runner: &Runner<P>) {
    let c = runner.counters();
    let f = runner.feedback();
    tracing::info!(counters = %serde_json::to_string(c).unwrap_or_default(), feedback = %serde_json::to_string(f).unwrap_or_default(), "policy stopped");
    if let Some(line) = f.summary_line() {
        tracing::warn!("{line}");
    }
}

/// [`serve`] with the policy wrapped in [`Perturbed`]: the loop of `Runner::run`, plus telling
/// the wrapper what became of each chunk (so it counts sequence numbers of corrupted chunks).
fn serve_perturbed<P: Policy>(
    policy: P,
    perturb: &PerturbConfig,
    cfg: &RunnerConfig,
    services: &Services,
    observations: &corridor_ipc::Subscriber<corridor_ipc::Observation>,
    chunks: &corridor_ipc::Publisher<corridor_ipc::ActionChunk>,
    waits: Waits,
) -> Result<(), CliError> {
    let Waits { poll, frame: frame_wait, stop } = waits;
    let policy = Perturbed::new(policy, perturb)?;
    let f = perturb.fault.as_ref();
    log_ready(&policy, cfg, services);
    let frames = frame_gate(&policy, cfg, services, frame_wait)?;
    tracing::warn!(
        obs_noise_m = perturb.obs_noise_m.unwrap_or(0.0),
        fault = f.map(|f| f.kind.name()).unwrap_or("none"),
        fault_at_s = f.map(|f| f.at_s),
        fault_magnitude_m = f.map(|f| f.magnitude_m),
        fault_angle_deg = f.map(|f| f.angle_rad.to_degrees()),
        perturb_seed = perturb.seed,
        "perturbation on: this policy is deliberately degraded"
    );
    let mut runner = Runner::new(policy, cfg).with_feedback(services.telemetry_subscriber()?);
    if let Some(g) = frames {
        runner = runner.with_frames(g);
    }
    tracing::info!(session = format_args!("{:016x}", runner.session()), first_seq = cfg.first_seq, "policy session");
    let idle = idle(services, poll);
    let mut last_report = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let outcome = runner.step(observations, chunks)?;
        let corrupted = runner.policy().last_corrupted();
        runner.policy_mut().note(&outcome);
        match outcome {
            StepOutcome::Sent { seq, obs_seq, .. } if corrupted => tracing::debug!(seq, obs_seq, "chunk sent corrupted"),
            StepOutcome::Idle | StepOutcome::Waiting => idle.wait(),
            StepOutcome::Sent { .. } | StepOutcome::Dropped { .. } => {}
        }
        if last_report.elapsed() >= Duration::from_secs(10) {
            last_report = Instant::now();
            tracing::info!(counters = ?runner.counters(), perturbation = ?runner.policy().counters(), "policy running");
        }
    }
    log_stopped(&runner);
    let p = runner.policy().counters();
    // Warn, like the start line: `corridor run` logs its processes at warn, and a degraded run's
    // counts belong in its log.
    tracing::warn!(
        chunks_corrupted = p.chunks_corrupted,
        first_corrupted_seq = p.first_corrupted_seq,
        counters = %serde_json::to_string(p).unwrap_or_default(),
        "perturbation stopped"
    );
    Ok(())
}

fn bench(args: BenchArgs) -> Result<(), CliError> {
    let report = match args.policy.mode {
        Mode::Onnx => run_bench(onnx_policy(&args.policy)?, args.iters, args.warmup),
        Mode::Expert => run_bench(expert_policy(&args.policy), args.iters, args.warmup),
    }?;
    let line = serde_json::to_string(&report)?;
    println!("{line}");
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
