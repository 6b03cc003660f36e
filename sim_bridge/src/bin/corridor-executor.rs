//! `corridor-executor`: the executor process on the headless MuJoCo arm (or the kinematic
//! mock), running episodes of a task. The executor itself (corridor-executor, the library) is
//! arm-agnostic; this binary adds the simulated arm and the episodes around it.
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use corridor_executor::app::{self, AppError, Process, ProcessArgs};
use corridor_executor::ExecutorConfig;
use sim_bridge::drive::{begin_episode, episode_result, LatchAtEpisode};
use sim_bridge::{ArmConfig, KinematicPlant, MujocoPlant, Plant, Task};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PlantKind {
    /// The bundled headless MuJoCo arm (or `--mjcf`).
    Mujoco,
    /// The kinematic mock (no physics; for quick checks).
    Mock,
}

/// The CorridorVLA real-time executor on the simulated arm.
///
/// Subscribes to action chunks (`{prefix}/chunk`) from a policy process (`corridor-policy`, or
/// your own), stitches them into one smooth joint-space motion with Ruckig within the arm's
/// position/velocity/acceleration/jerk limits, checks the realized end-effector motion against
/// the anchor corridor, and falls back (Nominal → Stopping → Holding, Latched after repeated
/// faults) when it leaves it or the policy goes stale. Publishes observations
/// (`{prefix}/observation`) at the chunk-step rate and telemetry (`{prefix}/telemetry`). Runs
/// episodes of a task on the headless MuJoCo arm: the scene's ground truth (cube, goal) goes
/// into the observation; success ends an episode.
///
/// SIGINT/SIGTERM stop cleanly (summary printed, exit 130); SIGUSR1 resets a latched executor.
#[derive(Debug, Parser)]
#[command(name = "corridor-executor", version, about, long_about)]
struct Cli {
    #[command(flatten)]
    process: ProcessArgs,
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
    /// Reset a latch at each new episode, acting as the operator (for evaluation, so episodes
    /// are independent). Without it a latch outlives episodes until SIGUSR1, as on an arm.
    #[arg(long)]
    reset_latch_each_episode: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    app::init_logging();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("corridor-executor: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode, AppError> {
    let Some(cfg) = cli.process.load_config()? else { return Ok(ExitCode::SUCCESS) };
    let task = Task::from_name(&cli.task).ok_or_else(|| AppError::Other(format!("unknown task '{}' (reach, push, pick_place)", cli.task)))?;
    match cli.plant {
        PlantKind::Mock => episodes(&cli, cfg, task, KinematicPlant::new(0.001)),
        PlantKind::Mujoco => {
            let plant = match &cli.mjcf {
                Some(path) => {
                    let arm_path = cli.arm_config.as_ref().ok_or_else(|| AppError::Other("--mjcf needs --arm-config".into()))?;
                    let text = std::fs::read_to_string(arm_path).map_err(|source| AppError::Io { what: "cannot read", path: arm_path.display().to_string(), source })?;
                    let arm = ArmConfig::from_toml_str(&text).map_err(|e| AppError::Other(e.to_string()))?;
                    MujocoPlant::from_path(path, arm).map_err(|e| AppError::Other(e.to_string()))?
                }
                None => MujocoPlant::bundled().map_err(|e| AppError::Other(e.to_string()))?,
            };
            episodes(&cli, cfg, task, plant)
        }
    }
}

fn episodes<P: Plant>(cli: &Cli, cfg: ExecutorConfig, task: Task, plant: P) -> Result<ExitCode, AppError> {
    let mut p = Process::start(&cli.process, cfg, plant, "corridor-executor")?;
    tracing::info!(task = %task, episodes = cli.episodes, "running episodes; waiting for chunks from the policy");
    for ep in 0..cli.episodes {
        if app::shutdown_requested() {
            break;
        }
        let seed = cli.seed + u64::from(ep);
        let now = p.now();
        let accepted_before = p.executor().chunks_accepted();
        let faults_before = *p.executor().faults();
        let latch = if cli.reset_latch_each_episode { LatchAtEpisode::OperatorReset } else { LatchAtEpisode::Keep };
        let mut sup = begin_episode(p.executor(), task, seed, now, latch).map_err(|e| AppError::Other(format!("episode {ep}: {e}")))?;
        p.run(&mut sup);
        let end = p.now();
        let chunks = p.executor().chunks_accepted() - accepted_before;
        let r = episode_result(p.executor(), &sup, ep, seed, end, chunks, &faults_before);
        p.report_episode(r)?;
    }
    let (_, code) = p.finish(task.name())?;
    Ok(code)
}
