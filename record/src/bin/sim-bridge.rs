//! `sim-bridge`: record expert demonstrations, evaluate the experts, inspect the model.
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand, ValueEnum};
use corridor_ipc::flags;
use indicatif::{ProgressBar, ProgressStyle};
use corridor_process::ProcessError;
use corridor_record::dataset::DatasetWriter;
use corridor_record::recorder::{calibrate, CheckSample};
use corridor_record::{ExecutorRecorder, RecordConfig, RecordError, RecordedEpisode};
use corridor_sim::episode::{episode_seed, EpisodeConfig, Frame, Runner};
use corridor_sim::{ArmConfig, KinematicPlant, MujocoPlant, Plant, Robot, SimError, Task};

/// What ends a `sim-bridge` run, one line on stderr.
#[derive(Debug, thiserror::Error)]
enum CliError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Process(#[from] ProcessError),
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    ExecutorConfig(#[from] corridor_executor::config::ConfigError),
    #[error("unknown task {0:?} (reach, push, pick_place)")]
    UnknownTask(String),
    #[error("{flag} {path}: {source}")]
    Bundle {
        flag: &'static str,
        path: PathBuf,
        #[source]
        source: corridor_model::BundleError,
    },
    #[error("--with {path}: {source}")]
    ReadCalibration {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("--with {path}: {source}")]
    ParseCalibration {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("--settle-s must be a non-negative number of seconds, got {0}")]
    SettleS(f64),
    #[error("--takeover-until must be in (0.1, 1], got {0}")]
    TakeoverUntil(f64),
    /// An option that only `--via executor` has.
    #[error("{0} needs --via executor")]
    NeedsExecutor(&'static str),
    #[error("the policy succeeded in no episode ({0}): nothing to calibrate on")]
    NothingToCalibrate(String),
    #[error("progress bar template: {0}")]
    Template(#[from] indicatif::style::TemplateError),
    #[error(transparent)]
    Eyes(#[from] EyesError),
    #[error("vision bundle: observation {seq}: {error}")]
    Frame { seq: u64, error: EyesError },
}

/// A vision bundle's camera child in an in-process run.
#[derive(Debug, thiserror::Error)]
enum EyesError {
    #[error("cannot locate myself: {0}")]
    CurrentExe(#[source] std::io::Error),
    #[error("a vision bundle needs the camera node {} (cargo build --release -p corridor-camera)", .0.display())]
    NoCamera(PathBuf),
    #[error("camera services on {prefix}: {source}")]
    Services {
        prefix: String,
        #[source]
        source: corridor_ipc::IpcError,
    },
    #[error("cannot start {}: {source}", .bin.display())]
    Spawn {
        bin: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("corridor-camera exited ({0}) at start-up; its error is above")]
    ExitedAtStart(std::process::ExitStatus),
    #[error("corridor-camera did not connect within {0:?}")]
    NotConnected(std::time::Duration),
    #[error("the plant gave no scene state to render (the camera needs the MuJoCo plant)")]
    NoSceneState,
    #[error("cannot publish the scene state: {0}")]
    Publish(#[source] corridor_ipc::IpcError),
    #[error("{0}")]
    Receive(#[source] corridor_ipc::IpcError),
    #[error("the camera's frame is refused: {0}")]
    Refused(#[source] corridor::msg::FrameError),
    #[error("corridor-camera exited ({0})")]
    Exited(std::process::ExitStatus),
    #[error("no frame from the camera within {0:?}")]
    NoFrame(std::time::Duration),
    #[error(transparent)]
    Infer(#[from] corridor_model::InferError),
}

/// How the expert's actions reach the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Via {
    /// The per-chunk expert as the policy of the real executor (lockstep): acceptance, Δpos
    /// integrated from the commanded pose, IK, jerk-limited Ruckig, the corridor monitor. The
    /// recorded actions are the executed chunk rows; what a trained policy must send.
    Executor,
    /// The per-step expert through a velocity-clamped Cartesian tracker, each action relative
    /// to the measured pose (LIBERO-style; not what the executor does with a chunk).
    Step,
}

#[derive(Parser, Debug)]
#[command(name = "sim-bridge", about = "Headless MuJoCo arm: expert demonstrations and task checks")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args, Debug, Clone)]
struct Common {
    /// Episodes per task [range: 0 <= x <= 1000000]
    #[arg(short = 'n', long, default_value_t = 100, value_parser = flags::int::<u64>(0, 1_000_000))]
    episodes: u64,
    /// Tasks (comma separated): reach, push, pick_place.
    #[arg(long, value_delimiter = ',', default_value = "reach,push,pick_place")]
    tasks: Vec<String>,
    /// Base seed; episode seeds derive from it, the task and the episode number
    /// [range: 0 <= x <= 2^64-1]
    #[arg(long, default_value_t = 0, value_parser = flags::int::<u64>(0, u64::MAX))]
    seed: u64,
    /// Std of the expert's translation noise per action axis (m) [range: 0 <= x <= 0.05]
    #[arg(long, default_value_t = 0.001, value_parser = flags::real(0.0, 0.05))]
    noise_pos: f64,
    /// Std of the expert's rotation noise per action axis (rad) [range: 0 <= x <= 1]
    #[arg(long, default_value_t = 0.005, value_parser = flags::real(0.0, 1.0))]
    noise_rot: f64,
    /// Std of a per-chunk constant velocity bias on the chunk's Δpos (m/step; `--via
    /// executor` only): smooth excursions the expert recovers from at the next splice
    /// [range: 0 <= x <= 0.05]
    #[arg(long, default_value_t = 0.0, value_parser = flags::real(0.0, 0.05))]
    noise_drift: f64,
    /// Seconds an episode goes on after it first succeeds (`--via executor` only): the expert
    /// keeps converging, so frames near the success radius are labelled with motion that crosses
    /// it rather than a stop at its edge. 0 ends each episode on success [range: 0 <= x <= 60]
    #[arg(long, default_value_t = 0.0, value_name = "S", value_parser = flags::real(0.0, 60.0))]
    settle_s: f64,
    /// Takeover episodes (DAgger-style): this policy bundle drives the first part of each of
    /// `--takeover-episodes` more episodes per task, the expert the rest; only the expert's
    /// rows are labels, so the data covers the states the policy gets itself into and how the
    /// expert recovers from them (docs/method.md, "Takeover demonstrations").
    #[arg(long, value_name = "DIR", requires = "takeover_episodes")]
    takeover_bundle: Option<PathBuf>,
    /// Takeover episodes per task (after the `-n` plain ones, with seeds of their own)
    /// [range: 0 <= x <= 1000000]
    #[arg(long, value_name = "N", default_value_t = 0, requires = "takeover_bundle", value_parser = flags::int::<u64>(0, 1_000_000))]
    takeover_episodes: u64,
    /// The hand-over time of a takeover episode, drawn uniformly in [0.1, this] × the task's
    /// time limit (seeded by the episode) [range: 0.1 < x <= 1]
    #[arg(long, value_name = "FRACTION", default_value_t = 0.6, value_parser = flags::above(0.1, 1.0))]
    takeover_until: f64,
    /// Executor configuration (TOML, as `corridor-executor --config`) for `--via executor`.
    #[arg(long)]
    executor_config: Option<PathBuf>,
    /// Factor on the q0.99 of the per-episode worst corridor checks of the expert that sets the calibrated
    /// tolerance floors written to `<out>/corridor_calibration.json` [range: 0 < x <= 100]
    #[arg(long, default_value_t = 1.25, value_parser = flags::above(0.0, 100.0))]
    calibration_margin: f64,
    /// How the expert drives the arm (see `--help`).
    #[arg(long, value_enum, default_value = "executor")]
    via: Via,
    /// Use the kinematic mock plant instead of MuJoCo.
    #[arg(long)]
    mock: bool,
    /// Load this MJCF instead of the bundled scene.
    #[arg(long)]
    mjcf: Option<PathBuf>,
    /// TOML arm configuration (joint/actuator/site names) for --mjcf.
    #[arg(long)]
    arm_config: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run N expert episodes per task and write <out>/data.parquet + <out>/meta.json.
    Record {
        #[command(flatten)]
        common: Common,
        /// Output directory.
        #[arg(short, long, default_value = "data/demos")]
        out: PathBuf,
    },
    /// Run N expert episodes per task and print the success rate per task.
    Eval {
        #[command(flatten)]
        common: Common,
    },
    /// Run a policy bundle on the scenes of `--seed` (use one that is neither the training base
    /// seed nor a held-out one) with the corridor observing only (floors far out
    /// of reach) and write the tolerance floors its successful episodes need:
    /// `<out>/corridor_calibration.json`, as `record` writes for the expert (docs/method.md,
    /// "Calibrating the run-time corridor").
    Calibrate {
        #[command(flatten)]
        common: Common,
        /// The policy bundle to calibrate the corridor for.
        #[arg(long, value_name = "DIR")]
        bundle: PathBuf,
        /// An expert calibration (`record`'s corridor_calibration.json) to combine with: the
        /// written floors are then the larger of the two, so neither the expert nor the policy
        /// is stopped.
        #[arg(long, value_name = "FILE")]
        with: Option<PathBuf>,
        /// Output directory.
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Print the bundled model's summary.
    Info,
}

/// Quantile of the expert's corridor checks the calibrated floors are set from
/// (docs/method.md, "Calibrating the run-time corridor").
const CALIBRATION_QUANTILE: f64 = 0.99;

/// Stream of a takeover episode's hand-over time (apart from the scene's and the noise's).
const TAKEOVER_STREAM: u64 = 0x7461_6B65_6F76;

fn parse_tasks(names: &[String]) -> Result<Vec<Task>, CliError> {
    names.iter().map(|n| Task::from_name(n.trim()).ok_or_else(|| CliError::UnknownTask(n.clone()))).collect()
}

/// Runs one episode: task, seed, the hand-over time of a takeover episode (None: the expert
/// throughout), the frames to fill.
type EpisodeFn = Box<dyn FnMut(Task, u64, Option<f64>, Option<&mut Vec<Frame>>) -> Result<(RecordedEpisode, Vec<CheckSample>), CliError>>;

/// A policy bundle's answer to a chunk request in the recorder: a chunk only when it infers one
/// and it passes the wire checks (otherwise the executor holds, as with a silent policy).
fn answer(p: &mut corridor_model::OnnxPolicy, o: &corridor::Observation, out: &mut corridor::ActionChunk) -> bool {
    use corridor_model::Policy;
    match p.infer(o, out) {
        Ok(()) => out.validate(&corridor::ChunkLimits::default()).is_ok(),
        Err(e) => {
            tracing::warn!(error = %e, "policy produced no chunk");
            false
        }
    }
}

/// A vision bundle's eyes in an in-process run (`calibrate`, takeover recording): a
/// `corridor-camera serve` child on a private iceoryx2 prefix renders the recorder's scene state
/// at each chunk request, and the policy gets that observation's own frame, as in a lockstep
/// `corridor run` (docs/vision.md, "In-process runs").
struct Eyes {
    scene: std::rc::Rc<std::cell::Cell<corridor::msg::SceneState>>,
    publisher: corridor_ipc::Publisher<corridor::msg::SceneState>,
    frames: corridor_ipc::Subscriber<corridor::msg::ImageFrame>,
    spec: corridor::msg::FrameSpec,
    camera: std::process::Child,
    /// The first failure (no scene state, no frame, a refused frame) and the observation it
    /// was for: ends the run.
    error: Option<(u64, EyesError)>,
    /// Frames given to the policy.
    seen: u64,
    /// The camera services (their subscriber counts at start-up; kept open for the ports).
    cameras: corridor_ipc::CameraServices,
    // Kept open for the ports' lifetime.
    _services: corridor_ipc::Services,
}

/// How long a chunk request waits for the camera's frame.
const FRAME_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

impl Eyes {
    /// `None` for a bundle without `[image]`; otherwise the camera child, started and connected.
    fn open<P: Plant>(policy: &corridor_model::OnnxPolicy, r: &mut ExecutorRecorder<P>) -> Result<Option<Eyes>, EyesError> {
        use corridor_model::Policy;
        let (Some(spec), Some(image)) = (policy.image_spec(), policy.manifest().image.as_ref()) else { return Ok(None) };
        let exe = std::env::current_exe().map_err(EyesError::CurrentExe)?;
        let bin = exe.with_file_name("corridor-camera");
        if !bin.exists() {
            return Err(EyesError::NoCamera(bin));
        }
        let prefix = format!("sim_bridge_eyes_{}", std::process::id());
        let ipc = |source| EyesError::Services { prefix: prefix.clone(), source };
        let services = corridor_ipc::Services::builder().prefix(prefix.clone()).node_name("sim-bridge-eyes").open().map_err(ipc)?;
        let cameras = services.camera_services().map_err(ipc)?;
        let publisher = cameras.scene_publisher().map_err(ipc)?;
        let frames = cameras.image_subscriber().map_err(ipc)?;
        let camera = std::process::Command::new(&bin)
            .args(["serve", "--prefix", &prefix, "--cameras", &image.cameras.join(","), "--width", &spec.width.to_string(), "--height", &spec.height.to_string()])
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .spawn()
            .map_err(|source| EyesError::Spawn { bin: bin.clone(), source })?;
        let mut eyes = Eyes { scene: r.share_scene_states(), publisher, frames, spec: corridor::msg::FrameSpec { max_age_ns: 0, ..spec }, camera, error: None, seen: 0, cameras, _services: services };
        let until = std::time::Instant::now() + FRAME_WAIT;
        while eyes.cameras.scene_subscribers() == 0 || eyes.cameras.image_publishers() == 0 {
            if let Ok(Some(st)) = eyes.camera.try_wait() {
                return Err(EyesError::ExitedAtStart(st));
            }
            if std::time::Instant::now() > until {
                return Err(EyesError::NotConnected(FRAME_WAIT));
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        tracing::info!(cameras = ?image.cameras, width = spec.width, height = spec.height, "vision bundle: the camera node renders each chunk request's scene");
        Ok(Some(eyes))
    }

    /// Give `p` the frame of observation `o` (rendered now); false (and the run's error) if
    /// there is none.
    fn see(&mut self, p: &mut corridor_model::OnnxPolicy, o: &corridor::Observation) -> bool {
        use corridor_model::Policy;
        if self.error.is_some() {
            return false;
        }
        let r = self.frame_for(o).and_then(|f| Ok(p.set_image(&f)?));
        if let Err(e) = r {
            self.error = Some((o.seq, e));
            return false;
        }
        self.seen += 1;
        true
    }

    fn frame_for(&mut self, o: &corridor::Observation) -> Result<corridor::msg::ImageFrame, EyesError> {
        let s = self.scene.get();
        if s.seq != o.seq || s.nq == 0 {
            return Err(EyesError::NoSceneState);
        }
        self.publisher.send_copy(&s).map_err(EyesError::Publish)?;
        let until = std::time::Instant::now() + FRAME_WAIT;
        loop {
            while let Some(f) = self.frames.try_receive().map_err(EyesError::Receive)? {
                if f.obs_seq == o.seq {
                    f.check_for(o, &self.spec).map_err(EyesError::Refused)?;
                    return Ok(*f);
                }
            }
            if let Ok(Some(st)) = self.camera.try_wait() {
                return Err(EyesError::Exited(st));
            }
            if std::time::Instant::now() > until {
                return Err(EyesError::NoFrame(FRAME_WAIT));
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    }

    /// The run's error, if a request found no frame.
    fn check(&mut self) -> Result<(), CliError> {
        self.error.take().map_or(Ok(()), |(seq, error)| Err(CliError::Frame { seq, error }))
    }
}

impl Drop for Eyes {
    fn drop(&mut self) {
        tracing::info!(frames = self.seen, "vision bundle: frames rendered for the policy");
        let _ = self.camera.kill();
        let _ = self.camera.wait();
    }
}

/// [`answer`], first giving a vision bundle its frame.
fn answer_seeing(p: &mut corridor_model::OnnxPolicy, eyes: Option<&mut Eyes>, o: &corridor::Observation, out: &mut corridor::ActionChunk) -> bool {
    if let Some(e) = eyes {
        if !e.see(p, o) {
            return false;
        }
    }
    answer(p, o, out)
}

/// The takeover policy (`--takeover-bundle`), loaded once.
fn takeover_policy(c: &Common) -> Result<Option<corridor_model::OnnxPolicy>, CliError> {
    let Some(dir) = &c.takeover_bundle else { return Ok(None) };
    let opts = corridor_model::OnnxOptions { seed: c.seed ^ 0x7A6B_E0FF, ..Default::default() };
    corridor_model::OnnxPolicy::load(dir, &opts).map(Some).map_err(|source| CliError::Bundle { flag: "--takeover-bundle", path: dir.clone(), source })
}

fn episodes_on<P: Plant + 'static>(c: &Common, plant: P) -> Result<EpisodeFn, CliError> {
    match c.via {
        Via::Step => {
            let cfg = EpisodeConfig {
                expert: corridor_sim::StepConfig { noise_pos: c.noise_pos, noise_rot: c.noise_rot, ..Default::default() },
                ..Default::default()
            };
            let mut r = Runner::new(plant, cfg);
            Ok(Box::new(move |t, s, _, f| {
                let summary = r.run(t, s, f)?;
                Ok((RecordedEpisode { summary, chunks: 0, rejected: 0, corridor_violations: 0, stops: 0 }, Vec::new()))
            }))
        }
        Via::Executor => {
            let executor = match &c.executor_config {
                Some(p) => corridor_executor::ExecutorConfig::from_file(p)?,
                None => corridor_executor::ExecutorConfig::default(),
            };
            let cfg = RecordConfig { executor, noise_pos: c.noise_pos, noise_rot: c.noise_rot, noise_drift: c.noise_drift, settle_s: c.settle_s, ..Default::default() };
            let mut r = ExecutorRecorder::new(plant, cfg)?;
            let mut policy = takeover_policy(c)?;
            let mut eyes = match &policy {
                Some(p) => Eyes::open(p, &mut r)?,
                None => None,
            };
            Ok(Box::new(move |t, s, switch, f| {
                let rec = match (switch, policy.as_mut()) {
                    (Some(at), Some(p)) => {
                        use corridor_model::Policy;
                        p.reset();
                        let rec = r.run_takeover(t, s, f, &mut |o, out| answer_seeing(p, eyes.as_mut(), o, out), at)?;
                        eyes.as_mut().map_or(Ok(()), Eyes::check)?;
                        rec
                    }
                    _ => r.run(t, s, f)?,
                };
                // Calibration takes the expert's own episodes only.
                let checks = r.take_checks();
                Ok((rec, if switch.is_some() { Vec::new() } else { checks }))
            }))
        }
    }
}

fn plant_from(c: &Common) -> Result<EpisodeFn, CliError> {
    if c.mock {
        // The mock steps at 1 ms so that it divides the executor's control period.
        return episodes_on(c, KinematicPlant::new(0.001));
    }
    let plant = match &c.mjcf {
        Some(p) => {
            let arm = match &c.arm_config {
                Some(cp) => ArmConfig::from_toml_str(&std::fs::read_to_string(cp)?)?,
                None => ArmConfig::default(),
            };
            MujocoPlant::from_path(p, arm)?
        }
        None => MujocoPlant::bundled()?,
    };
    episodes_on(c, plant)
}

struct Tally {
    task: Task,
    episodes: u64,
    successes: u64,
    frames: usize,
    rejected: u64,
    corridor_violations: u64,
    stops: u64,
}

fn run(common: &Common, out: Option<&PathBuf>) -> Result<(), CliError> {
    let tasks = parse_tasks(&common.tasks)?;
    if !(common.settle_s.is_finite() && common.settle_s >= 0.0) {
        return Err(CliError::SettleS(common.settle_s));
    }
    if common.settle_s > 0.0 && common.via != Via::Executor {
        return Err(CliError::NeedsExecutor("--settle-s"));
    }
    if common.takeover_episodes > 0 && common.via != Via::Executor {
        return Err(CliError::NeedsExecutor("--takeover-episodes"));
    }
    if !(common.takeover_until > 0.1 && common.takeover_until <= 1.0) {
        return Err(CliError::TakeoverUntil(common.takeover_until));
    }
    let mut run_episode = plant_from(common)?;
    let mut writer = match out {
        Some(dir) => Some(DatasetWriter::create(dir)?),
        None => None,
    };
    let total = (common.episodes + common.takeover_episodes) * tasks.len() as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} episodes ({eta} left) {msg}")
?,
    );
    let start = Instant::now();
    let mut tallies: Vec<Tally> = Vec::new();
    let mut frames: Vec<Frame> = Vec::with_capacity(400);
    let mut episode_index = 0usize;
    let mut checks: Vec<Vec<CheckSample>> = Vec::new();
    for &task in &tasks {
        let mut t = Tally { task, episodes: 0, successes: 0, frames: 0, rejected: 0, corridor_violations: 0, stops: 0 };
        for i in 0..common.episodes + common.takeover_episodes {
            let seed = episode_seed(common.seed, task, i);
            // Takeover episodes follow the plain ones; the hand-over time is drawn from the
            // episode's seed (a stream of its own).
            let switch = (i >= common.episodes).then(|| {
                let u = corridor_tasks::rng::Rng::new(seed, TAKEOVER_STREAM).uniform(0.1, common.takeover_until);
                u * task.time_limit()
            });
            frames.clear();
            let (rec, c) = run_episode(task, seed, switch, Some(&mut frames))?;
            if rec.summary.success {
                checks.push(c);
            }
            let summary = rec.summary;
            t.rejected += rec.rejected;
            t.corridor_violations += rec.corridor_violations;
            t.stops += rec.stops;
            t.episodes += 1;
            t.successes += u64::from(summary.success);
            t.frames += frames.len();
            if let Some(w) = writer.as_mut() {
                w.add_episode(episode_index, &summary, &frames)?;
            }
            episode_index += 1;
            bar.set_message(format!("{task}: {}/{} ok", t.successes, t.episodes));
            bar.inc(1);
        }
        tallies.push(t);
    }
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    let per_task: Vec<String> = tallies
        .iter()
        .map(|t| {
            let mut s = format!("{} {}/{} ({:.1}%)", t.task, t.successes, t.episodes, 100.0 * t.successes as f64 / t.episodes.max(1) as f64);
            if common.via == Via::Executor {
                s += &format!(" stops {} (corridor {}), rejected chunks {}", t.stops, t.corridor_violations, t.rejected);
            }
            s
        })
        .collect();
    let eps: u64 = tallies.iter().map(|t| t.episodes).sum();
    let ok: u64 = tallies.iter().map(|t| t.successes).sum();
    let nframes: usize = tallies.iter().map(|t| t.frames).sum();
    let m = match &common.executor_config {
        Some(p) => corridor_executor::ExecutorConfig::from_file(p)?.monitor,
        None => corridor_executor::ExecutorConfig::default().monitor,
    };
    let (drift_frac, sustain) = (m.drift_frac, m.sustain_checks as usize);
    let cal = calibrate(&checks, CALIBRATION_QUANTILE, common.calibration_margin, drift_frac, sustain);
    if let Some(c) = &cal {
        println!(
            "corridor checks of {} successful episodes: {} ({} drift); per-episode max, q{}: increment (held {} checks) {:.2} mm (max {:.2}), drift excess {:.2} mm (max {:.2}) -> delta_min {:.1} mm, drift_min {:.1} mm (x{})",
            c.episodes, c.checks, c.drift_checks, c.quantile, c.sustain, c.increment_quantile_m * 1e3, c.increment_max_m * 1e3, c.drift_excess_quantile_m * 1e3, c.drift_excess_max_m * 1e3, c.delta_min * 1e3, c.drift_min * 1e3, c.margin
        );
    }
    for q in [0.5, 0.9] {
        if let Some(c) = calibrate(&checks, q, 1.0, drift_frac, sustain) {
            println!("  q{q}: increment {:.2} mm, drift excess {:.2} mm", c.increment_quantile_m * 1e3, c.drift_excess_quantile_m * 1e3);
        }
    }
    if let (Some(c), Some(dir)) = (&cal, out) {
        std::fs::create_dir_all(dir)?;
        corridor_process::write_json(&dir.join("corridor_calibration.json"), c, false)?;
    }
    if let (Some(w), Some(dir)) = (writer, out) {
        let path = w.finish()?;
        let meta = serde_json::json!({
            "format": "sim_bridge demonstrations v1 (LeRobot-style columns)",
            "data": "data.parquet",
            "fps": corridor_sim::CHUNK_STEP_HZ,
            "plant": if common.mock { "kinematic mock" } else { "MuJoCo 3.17.0, bundled Panda-like scene" },
            "recorded_via": match common.via { Via::Executor => "executor", Via::Step => "step" },
            "action": match common.via {
                Via::Executor => "the executed chunk row: [dx, dy, dz] world-frame waypoint increment [m] (integrated by the executor from the commanded pose), [rx, ry, rz] world-frame axis-angle increment [rad], gripper in [-1 open, +1 closed]",
                Via::Step => "[dx, dy, dz] world-frame EE displacement [m], [rx, ry, rz] world-frame axis-angle increment [rad], gripper in [-1 open, +1 closed]; deltas relative to the measured EE pose at the frame",
            },
            "observation.state": "EE pos (3), EE axis-angle (3), finger positions (2)",
            "observation.environment_state": "cube pos (3), cube quat wxyz (4), goal (3): reach target / push goal / bin centre",
            "base_seed": common.seed,
            "noise_pos": common.noise_pos,
            "noise_rot": common.noise_rot,
            "noise_drift": common.noise_drift,
            "settle_s": common.settle_s,
            "takeover_bundle": common.takeover_bundle.as_ref().map(|p| p.display().to_string()),
            "takeover_episodes": common.takeover_episodes,
            "takeover_until": common.takeover_until,
            "episodes": eps,
            "frames": nframes,
            "success_rate": ok as f64 / eps.max(1) as f64,
            "tasks": tallies.iter().map(|t| serde_json::json!({
                "task_index": t.task.id(), "name": t.task.name(), "task": t.task.instruction(),
                "episodes": t.episodes, "successes": t.successes, "frames": t.frames,
                "stops": t.stops, "corridor_violations": t.corridor_violations, "rejected_chunks": t.rejected,
            })).collect::<Vec<_>>(),
        });
        corridor_process::write_json(&dir.join("meta.json"), &meta, false)?;
        println!("wrote {}", path.display());
    }
    println!(
        "episodes {eps}, success {ok}/{eps} ({:.1}%) [{}], frames {nframes}, wall {wall:.1} s",
        100.0 * ok as f64 / eps.max(1) as f64,
        per_task.join(", ")
    );
    Ok(())
}

/// Tolerance floors while calibrating on a policy: far beyond anything an episode produces, so
/// the monitor checks (and the checks are recorded) but never stops the arm.
const OBSERVE_ONLY_FLOOR_M: f64 = 1.0;

fn calibrate_on_policy(c: &Common, bundle: &std::path::Path, with: Option<&std::path::Path>, out: &std::path::Path) -> Result<(), CliError> {
    use corridor_model::Policy;
    let tasks = parse_tasks(&c.tasks)?;
    let mut executor = match &c.executor_config {
        Some(p) => corridor_executor::ExecutorConfig::from_file(p)?,
        None => corridor_executor::ExecutorConfig::default(),
    };
    let (drift_frac, sustain) = (executor.monitor.drift_frac, executor.monitor.sustain_checks as usize);
    executor.monitor.delta_min = OBSERVE_ONLY_FLOOR_M;
    executor.monitor.drift_min = OBSERVE_ONLY_FLOOR_M;
    let cfg = RecordConfig { executor, noise_pos: 0.0, noise_rot: 0.0, noise_drift: 0.0, ..Default::default() };
    let mut r = ExecutorRecorder::new(MujocoPlant::bundled()?, cfg)?;
    let opts = corridor_model::OnnxOptions { seed: c.seed ^ 0xCA1B, ..Default::default() };
    let mut policy = corridor_model::OnnxPolicy::load(bundle, &opts).map_err(|source| CliError::Bundle { flag: "--bundle", path: bundle.to_path_buf(), source })?;
    let mut eyes = Eyes::open(&policy, &mut r)?;
    let bar = ProgressBar::new(c.episodes * tasks.len() as u64);
    let mut checks: Vec<Vec<CheckSample>> = Vec::new();
    let mut per_task = Vec::new();
    for &task in &tasks {
        let mut ok = 0u64;
        for i in 0..c.episodes {
            let seed = episode_seed(c.seed, task, i);
            policy.reset();
            // The policy throughout: a hand-over later than any episode.
            let rec = r.run_takeover(task, seed, None, &mut |o, out| answer_seeing(&mut policy, eyes.as_mut(), o, out), POLICY_THROUGHOUT_S)?;
            eyes.as_mut().map_or(Ok(()), Eyes::check)?;
            let cs = r.take_checks();
            if rec.summary.success {
                ok += 1;
                checks.push(cs);
            }
            bar.inc(1);
        }
        per_task.push(format!("{task} {ok}/{}", c.episodes));
    }
    bar.finish_and_clear();
    let mut cal = calibrate(&checks, CALIBRATION_QUANTILE, c.calibration_margin, drift_frac, sustain)
        .ok_or_else(|| CliError::NothingToCalibrate(per_task.join(", ")))?;
    cal.source = format!("successful episodes of the policy {} on the scenes of base seed {}, corridor observing only", bundle.display(), c.seed);
    println!(
        "policy {} on the scenes of base seed {}: {}; corridor checks of {} successful episodes: {}; per-episode max, q{}: increment (held {} checks) {:.2} mm (max {:.2}), drift excess {:.2} mm (max {:.2}) -> delta_min {:.1} mm, drift_min {:.1} mm (x{})",
        bundle.display(), c.seed, per_task.join(", "), cal.episodes, cal.checks, cal.quantile, cal.sustain, cal.increment_quantile_m * 1e3, cal.increment_max_m * 1e3, cal.drift_excess_quantile_m * 1e3, cal.drift_excess_max_m * 1e3, cal.delta_min * 1e3, cal.drift_min * 1e3, cal.margin
    );
    std::fs::create_dir_all(out)?;
    corridor_process::write_json(&out.join("policy_calibration.json"), &cal, false)?;
    if let Some(p) = with {
        let read = std::fs::read_to_string(p).map_err(|source| CliError::ReadCalibration { path: p.to_path_buf(), source })?;
        let expert: corridor_record::recorder::Calibration = serde_json::from_str(&read).map_err(|source| CliError::ParseCalibration { path: p.to_path_buf(), source })?;
        cal = cal.or_looser(&expert);
        println!("combined with {}: delta_min {:.1} mm, drift_min {:.1} mm", p.display(), cal.delta_min * 1e3, cal.drift_min * 1e3);
    }
    corridor_process::write_json(&out.join("corridor_calibration.json"), &cal, false)?;
    println!("wrote {}", out.join("corridor_calibration.json").display());
    Ok(())
}

/// A takeover time no episode reaches [s].
const POLICY_THROUGHOUT_S: f64 = 1.0e6;

fn info() -> Result<(), CliError> {
    let p = MujocoPlant::bundled()?;
    let m = p.model().ffi();
    println!("bundled model: nq {} nv {} nu {} nbody {} ngeom {} timestep {} s", m.nq, m.nv, m.nu, m.nbody, m.ngeom, p.timestep());
    let mut s = corridor_sim::PlantState::default();
    p.read_world(&mut s);
    println!("home q {:?}", s.arm.q);
    println!("home EE pos {:?}", s.arm.ee.pos.as_slice());
    println!("limits {:?}", p.limits());
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Warnings (a policy that produced no chunk, a refused frame) on stderr; RUST_LOG for more.
    corridor_process::init_logging("warn");
    let r = match &cli.cmd {
        Cmd::Record { common, out } => run(common, Some(out)),
        Cmd::Eval { common } => run(common, None),
        Cmd::Calibrate { common, bundle, with, out } => calibrate_on_policy(common, bundle, with.as_deref(), out),
        Cmd::Info => info(),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_numeric_flag_has_a_domain() {
        corridor_testkit::flags::check::<super::Cli>();
    }
}
