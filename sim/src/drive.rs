//! Episodes on the simulated arm, driving the executor through its public API: the scene is
//! reset between episodes, the observation's task fields come from the simulator's ground
//! truth, and the task's success predicate and time limit end each episode. This is what the
//! executor core does not know about.

use corridor::Observation;
use corridor_executor::runner::{Stop, Supervisor};
use corridor_executor::fault::FAULT_CLASSES;
use corridor_executor::{Executor, Fault};
use corridor_process::EpisodeResult;
use corridor_arm::Robot;
use corridor_tasks::Task;
use corridor::FaultClass;

use crate::plant::{Plant, PlantState};

/// Ends an episode on success (or a settle period after it) or at the task's time limit; fills
/// the observation's task fields from the plant's world.
#[derive(Debug, Clone)]
pub struct EpisodeSupervisor {
    task: Task,
    start_ns: u64,
    limit_ns: u64,
    settle_ns: u64,
    success_ns: Option<u64>,
    /// The success predicate held (at least once: it stays set through the settle period).
    pub success: bool,
    world: PlantState,
}

impl EpisodeSupervisor {
    /// An episode of `task` starting at `start_ns` on the executor's clock.
    pub fn new(task: Task, start_ns: u64) -> Self {
        Self { task, start_ns, limit_ns: (task.time_limit() * 1e9) as u64, settle_ns: 0, success_ns: None, success: false, world: PlantState::default() }
    }

    /// Keep the episode running `settle_ns` past the first tick the success predicate holds
    /// (recording demonstrations: a demonstration cut at the success radius teaches a policy to
    /// stop at its edge; docs/method.md, "Demonstrations"). 0 (the default) ends on success.
    pub fn settle_after_success(mut self, settle_ns: u64) -> Self {
        self.settle_ns = settle_ns;
        self
    }
}

impl<P: Plant> Supervisor<P> for EpisodeSupervisor {
    fn observe(&mut self, plant: &P, obs: &mut Observation) {
        plant.read_world(&mut self.world);
        let w = &self.world;
        obs.task_id = u32::from(w.task.id());
        obs.goal = [w.goal.x, w.goal.y, w.goal.z];
        obs.object = [w.object.pos.x, w.object.pos.y, w.object.pos.z];
    }

    fn after_tick(&mut self, ex: &mut Executor<P>, now_ns: u64) -> Stop {
        ex.robot().read_world(&mut self.world);
        if let Some(t) = self.success_ns {
            return if now_ns.saturating_sub(t) >= self.settle_ns { Stop::Stop } else { Stop::Continue };
        }
        if self.task.is_success(&self.world.view()) {
            self.success = true;
            self.success_ns = Some(now_ns);
            return if self.settle_ns == 0 { Stop::Stop } else { Stop::Continue };
        }
        if now_ns.saturating_sub(self.start_ns) >= self.limit_ns {
            return Stop::Stop;
        }
        Stop::Continue
    }
}

/// Whether a new episode clears a latch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatchAtEpisode {
    /// Latched stays latched across episodes until the operator resets it (SIGUSR1): what an
    /// arm does. The episodes after a latch then fail.
    Keep,
    /// The harness acts as the operator at each new scene (evaluation: each episode starts
    /// from a clean executor, so one episode's faults do not decide the next one's result).
    OperatorReset,
}

/// Start an episode of `task` from `seed`: reset the scene, then the executor
/// (`Executor::restart`, which keeps a latch); `latch` says whether the harness resets a latch
/// as the operator would.
pub fn begin_episode<P: Plant>(ex: &mut Executor<P>, task: Task, seed: u64, now_ns: u64, latch: LatchAtEpisode) -> Result<EpisodeSupervisor, crate::error::SceneError> {
    ex.robot_mut().reset(task, seed)?;
    if latch == LatchAtEpisode::OperatorReset {
        ex.reset_latch(now_ns);
    }
    ex.restart(now_ns);
    Ok(EpisodeSupervisor::new(task, now_ns))
}

/// Faults that stop the arm (as opposed to refusing a chunk).
pub const STOPPING_FAULTS: [Fault; 5] = [Fault::Class(FaultClass::CorridorViolation), Fault::Class(FaultClass::StaleChunk), Fault::Class(FaultClass::IkFailure), Fault::Class(FaultClass::MotionError), Fault::Class(FaultClass::PlantError)];

/// The outcome of a finished episode; `faults_before`: the executor's counters at its start.
pub fn episode_result<P: Plant>(ex: &Executor<P>, sup: &EpisodeSupervisor, episode: u32, seed: u64, end_ns: u64, chunks: u64, faults_before: &[u64; FAULT_CLASSES]) -> EpisodeResult {
    outcome(ex, EpisodeOutcome { task: sup.task, success: sup.success, start_ns: sup.start_ns, end_ns, episode, seed, chunks }, faults_before)
}

/// What an episode on any arm came to, for [`outcome`] (a real arm's episode has no
/// [`EpisodeSupervisor`]).
#[derive(Debug, Clone, Copy)]
pub struct EpisodeOutcome {
    /// The episode's task.
    pub task: Task,
    /// Whether its success predicate held.
    pub success: bool,
    /// Start (ns, the run's clock).
    pub start_ns: u64,
    /// End (ns).
    pub end_ns: u64,
    /// Episode number.
    pub episode: u32,
    /// Scene seed.
    pub seed: u64,
    /// Chunks accepted during it.
    pub chunks: u64,
}

/// The episode's record on any arm: the stopping faults counted since `faults_before`, the
/// corridor's among them, and the executor's state at its end.
pub fn outcome<R: Robot>(ex: &Executor<R>, o: EpisodeOutcome, faults_before: &[u64; FAULT_CLASSES]) -> EpisodeResult {
    let f = ex.faults();
    let diff = |x: Fault| f[x.index()] - faults_before[x.index()];
    EpisodeResult {
        stops: STOPPING_FAULTS.iter().map(|&x| diff(x)).sum(),
        corridor_stops: diff(Fault::Class(FaultClass::CorridorViolation)),
        episode: o.episode,
        task: o.task.name().to_string(),
        seed: o.seed,
        success: o.success,
        duration_s: o.end_ns.saturating_sub(o.start_ns) as f64 * 1e-9,
        chunks: o.chunks,
        state: ex.state().name().to_string(),
        stop_times_s: Vec::new(),
        fault: None,
        safety: None,
    }
}
