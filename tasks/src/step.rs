//! The per-step adapter: a [`WorldView`] in, one 7-D LIBERO action `[Δpos 3, Δrot 3,
//! gripper]` out per 50 ms step — closed loop: every step plans the script afresh from the
//! measured world and takes the first step of its rollout, continuing the velocity of the
//! previous step. This is what records the demonstrations (`sim-bridge record`) and what
//! `sim-bridge eval` scores.
//!
//! It differs from a chunk's rollout in five places, all because it starts from the measured
//! pose every step instead of a predicted one:
//! * progress along the script is kept while the phase stays the same: a segment done is not
//!   started again because the measured TCP has strayed from its waypoint (the script's
//!   waypoints relative to the TCP — "straight up to the carry height from here" — would
//!   otherwise be re-planned every step, and the arrival test would brake the transit that
//!   follows them to a crawl);
//! * a move counts as arrived within [`StepConfig::arrive_tol`] of its waypoint (the measured
//!   TCP never lands on it to the micrometre, and noise keeps it a millimetre or two off);
//! * a hold, once started, is counted out before the world is read again, as a chunk executes
//!   it open-loop: a hold waits for the gripper, and re-reading the world while the fingers are
//!   half open would read a falling cube as a miss;
//! * a hold whose gripper command has already been in force for its length is done (after a
//!   grasp hold, the next plan may open with that hold again while the fingers settle);
//! * the previous step's shortfall — where its plan put the TCP minus where the TCP is — is
//!   added to the action, up to [`StepConfig::max_correction`]. The actions are relative to
//!   the measured pose, so an error left alone becomes the start of the next step: a TCP that
//!   overshot the end of a descent kept sinking a few millimetres a step into the table (push
//!   reached 80 % without noise before this). The chunk adapter has no such term because the
//!   executor integrates a chunk from the commanded pose, not the measured one.
//!
//! Optional Gaussian noise on every motion axis (the demonstrations' variety) is added to the
//! action after planning; the velocity carried to the next step is the planned one.
use nalgebra::Vector3;

use crate::rng::Rng;
use crate::script::{plan, rot_servo, Arrival, Phase, Rollout, ScriptConfig};
use crate::task::Task;
use crate::view::WorldView;

/// Per-step adapter parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepConfig {
    /// The script (the same as the chunk adapter's by default).
    pub script: ScriptConfig,
    /// A move counts as arrived within this distance of its waypoint [m].
    pub arrive_tol: f64,
    /// Largest correction of the previous step's shortfall added to an action [m].
    pub max_correction: f64,
    /// Standard deviation of the noise added to each translation axis [m].
    pub noise_pos: f64,
    /// Standard deviation of the noise added to each rotation axis [rad].
    pub noise_rot: f64,
}

impl Default for StepConfig {
    fn default() -> Self {
        Self { script: ScriptConfig::default(), arrive_tol: 0.004, max_correction: 0.005, noise_pos: 0.001, noise_rot: 0.005 }
    }
}

impl StepConfig {
    /// The same script without noise.
    pub fn noiseless() -> Self {
        Self { noise_pos: 0.0, noise_rot: 0.0, ..Self::default() }
    }
}

/// The scripted expert, one action per step, for one episode.
#[derive(Debug, Clone)]
pub struct StepExpert {
    task: Task,
    cfg: StepConfig,
    rng: Rng,
    /// Planned displacement of the last step (the velocity to continue) [m/step].
    v: Vector3<f64>,
    /// Where the last step's plan put the TCP (its start plus the planned step) [m].
    planned: Option<Vector3<f64>>,
    /// Gripper command of the last step, and for how many steps it has been in force; None
    /// before the first step.
    grip: Option<(f64, usize)>,
    /// Steps left of a hold in progress.
    hold_left: usize,
    /// The phase of the last plan, and how many of its segments were left (the active one
    /// included) after its step.
    progress: Option<(Phase, usize)>,
}

impl StepExpert {
    /// Expert for `task`; `seed` drives its noise (use the episode seed).
    pub fn new(task: Task, cfg: StepConfig, seed: u64) -> Self {
        Self { task, cfg, rng: Rng::new(seed, 0x00E4_BE27), v: Vector3::zeros(), planned: None, grip: None, hold_left: 0, progress: None }
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The configuration in force.
    pub fn config(&self) -> &StepConfig {
        &self.cfg
    }

    /// The phase of the last plan (a hold being counted out keeps the phase that started it).
    pub fn last_phase(&self) -> Option<Phase> {
        self.progress.map(|(p, _)| p)
    }

    /// The next action `[dpos 3, drot 3, gripper 1]` for the world `w`.
    pub fn act(&mut self, w: &WorldView) -> [f64; 7] {
        let c = &self.cfg.script;
        let (dpos, drot, grip) = if self.hold_left > 0 {
            // Counting out a hold: stand still, keep servoing the orientation.
            self.hold_left -= 1;
            let (g, _) = self.grip.unwrap_or((w.gripper_cmd, 0));
            (Vector3::zeros(), rot_servo(&w.ee.rot, c), g)
        } else {
            let (script, phase) = plan(self.task, w, c);
            // Same phase: resume where the last plan left off, counted from the end (the
            // scripts of a phase share their tail; an optional first move may come and go).
            let first = match self.progress {
                Some((p, left)) if p == phase => script.len().saturating_sub(left),
                _ => 0,
            };
            // Unknown age before the first step: the hold is held in full, as a chunk would.
            let age = self.grip.unwrap_or((w.gripper_cmd, 0));
            let arrival = Arrival { tol: self.cfg.arrive_tol, grip_age: Some(age) };
            let mut roll = Rollout::new(script, c, arrival, &w.ee, self.v, age.0).starting_at(first);
            let s = roll.next_step();
            self.progress = Some((phase, roll.remaining()));
            if let Some((held, steps)) = s.hold {
                self.hold_left = steps - held;
            }
            (s.dpos, s.drot, s.grip)
        };
        self.v = dpos;
        // The previous step's shortfall (the arm lagging, sagging or overshooting), made up in
        // this one: actions are relative to the measured pose, so an uncorrected error
        // becomes the next step's start and builds up (a TCP that overshoots a stop keeps
        // sinking, step after step).
        let mut correction = self.planned.map_or(Vector3::zeros(), |p| p - w.ee.pos);
        let n = correction.norm();
        if n > self.cfg.max_correction {
            correction *= self.cfg.max_correction / n;
        }
        self.planned = Some(w.ee.pos + dpos);
        let dpos = dpos + correction;
        self.grip = Some(match self.grip {
            Some((g, age)) if g == grip => (g, age.saturating_add(1)),
            _ => (grip, 1),
        });
        let mut a = [dpos.x, dpos.y, dpos.z, drot.x, drot.y, drot.z, grip];
        for v in a.iter_mut().take(3) {
            *v += self.cfg.noise_pos * self.rng.normal();
        }
        for v in a.iter_mut().skip(3).take(3) {
            *v += self.cfg.noise_rot * self.rng.normal();
        }
        a
    }
}
