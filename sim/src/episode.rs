//! Running expert episodes on any [`Plant`] and collecting LeRobot-style frames: the task
//! library's per-step expert ([`StepExpert`]) acts on the plant's ground truth every 50 ms
//! step, the [`CartesianTracker`] carries each action out over the step's physics ticks.
use corridor_tasks::{StepConfig, StepExpert, Task};
use nalgebra::Vector3;

use crate::action::{action_to_ee_target, ActionLimits};
use crate::control::{CartesianTracker, TrackerConfig};
use crate::error::SimError;
use crate::ik::{Ik, IkConfig};
use crate::limits::ARM_DOF;
use crate::plant::{Plant, PlantState};
use crate::CHUNK_STEP_HZ;

/// One recorded chunk step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Index of the frame in its episode.
    pub frame_index: usize,
    /// `frame_index / hz` [s].
    pub timestamp: f64,
    /// Plant state observed before the action.
    pub state: PlantState,
    /// The (noisy) action that was executed.
    pub action: [f64; 7],
    /// EE position change since the previous frame (zero for frame 0) [m].
    pub ee_delta: Vector3<f64>,
    /// EE position change this action produced (next frame's position − this one's) [m].
    pub realized_delta: Vector3<f64>,
    /// The EE displacement the action planned for this step [m]: the executed chunk row's
    /// planned Δp (recorded through the executor), or the action's clipped Δpos (per step).
    pub planned_delta: Vector3<f64>,
    /// The commanded EE position at the frame (forward kinematics of the joint command) [m].
    pub ee_cmd: Vector3<f64>,
    /// Recorded through the executor: the chunk (sequence number) and row being executed. A
    /// row can span several frames (the executor's speed ramp from standstill stretches the
    /// first rows), never fewer than one; the chunk's rows in execution order, each once, are
    /// what a policy must send (see `corridor_vla.data`).
    pub chunk_row: Option<(u64, usize)>,
    /// The row is the expert's, a label to learn from. `false` only in a takeover episode's
    /// policy part (`ExecutorRecorder::run_takeover`): the state is recorded, the row is not a
    /// demonstration.
    pub expert_label: bool,
}

/// Outcome of one episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    /// Task.
    pub task: Task,
    /// Seed.
    pub seed: u64,
    /// Whether the success predicate held before the time limit.
    pub success: bool,
    /// Chunk steps executed (= frames recorded).
    pub steps: usize,
    /// Simulated time [s].
    pub sim_time: f64,
}

/// Episode parameters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EpisodeConfig {
    /// Expert parameters (noise included).
    pub expert: StepConfig,
    /// Action clipping.
    pub action_limits: ActionLimits,
    /// IK parameters.
    pub ik: IkConfig,
}

/// Owns a plant and the tracker that drives it; runs episodes.
#[derive(Debug)]
pub struct Runner<P: Plant> {
    plant: P,
    tracker: CartesianTracker,
    cfg: EpisodeConfig,
    ticks_per_step: usize,
}

impl<P: Plant> Runner<P> {
    /// Runner for `plant`.
    pub fn new(plant: P, cfg: EpisodeConfig) -> Self {
        let dt = plant.timestep();
        let ticks_per_step = ((1.0 / (CHUNK_STEP_HZ * dt)).round() as usize).max(1);
        let ik = Ik::new(cfg.ik, *plant.limits(), plant.home());
        let tcfg = TrackerConfig { ticks_per_step, ..TrackerConfig::default() };
        let tracker = CartesianTracker::new(plant.make_kinematics(), ik, tcfg, dt, &plant.home());
        Self { plant, tracker, cfg, ticks_per_step }
    }

    /// The plant.
    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// Physics ticks per chunk step.
    pub fn ticks_per_step(&self) -> usize {
        self.ticks_per_step
    }

    /// Runs one expert episode of `task` from `seed`; pushes frames into `frames` when given.
    pub fn run(&mut self, task: Task, seed: u64, mut frames: Option<&mut Vec<Frame>>) -> Result<EpisodeSummary, SimError> {
        let scene = self.plant.reset(task, seed)?;
        self.tracker.reset(&scene.q0);
        let mut expert = StepExpert::new(task, self.cfg.expert, seed);
        let mut state = PlantState::default();
        self.plant.read_world(&mut state);
        let hz = CHUNK_STEP_HZ;
        let max_steps = (task.time_limit() * hz).ceil() as usize;
        let mut prev = state.arm.ee.pos;
        let mut success = false;
        let mut steps = 0;
        let first = frames.as_ref().map_or(0, |f| f.len());
        while steps < max_steps {
            if task.is_success(&state.view()) {
                success = true;
                break;
            }
            let action = expert.act(&state.view());
            let target = action_to_ee_target(&state.arm.ee, &action, &self.cfg.action_limits)?;
            if let Some(f) = frames.as_deref_mut() {
                f.push(Frame {
                    frame_index: steps,
                    timestamp: steps as f64 / hz,
                    state,
                    action,
                    ee_delta: state.arm.ee.pos - prev,
                    realized_delta: Vector3::zeros(),
                    planned_delta: target.pose.pos - state.arm.ee.pos,
                    ee_cmd: self.tracker.command_pose().pos,
                    chunk_row: None,
                    expert_label: true,
                });
            }
            prev = state.arm.ee.pos;
            self.plant.write_gripper(target.gripper)?;
            self.tracker.set_target(&target.pose);
            for _ in 0..self.ticks_per_step {
                let q: [f64; ARM_DOF] = *self.tracker.tick();
                self.plant.write_joint_targets(&q)?;
                self.plant.step();
            }
            self.plant.read_world(&mut state);
            if let Some(f) = frames.as_deref_mut() {
                if let Some(last) = f.last_mut() {
                    last.realized_delta = state.arm.ee.pos - prev;
                }
            }
            steps += 1;
        }
        if !success && task.is_success(&state.view()) {
            success = true;
        }
        debug_assert!(frames.as_ref().is_none_or(|f| f.len() - first == steps));
        Ok(EpisodeSummary { task, seed, success, steps, sim_time: state.arm.time })
    }
}

/// Seed of episode `i` of `task` for base seed `base` (distinct streams per task).
pub fn episode_seed(base: u64, task: Task, i: u64) -> u64 {
    base.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (u64::from(task.id()) << 48) ^ i
}
