//! Per-episode safety and fault metrics sampled in the run loop ([`MonitoredEpisode`], a
//! [`Supervisor`] around the [`EpisodeSupervisor`]): the executor's stop times, how soon a
//! fault was met by a stop and how far the EE went before and after it, how far the EE left
//! the safe box and the largest contact force on the arm. Sizes are fixed: sampling a tick
//! allocates nothing.
use corridor::Observation;
use corridor_arm::ArmState;
use corridor_executor::runner::{Stop, Supervisor};
use corridor_process::summary::{FaultOutcome, SafetyOutcome, STOP_TIMES_KEPT};
use corridor_executor::{Executor, Fault, State};
use corridor_process::EpisodeResult;
use corridor::FaultClass;
use nalgebra::Vector3;

use crate::drive::{EpisodeSupervisor, STOPPING_FAULTS};
use crate::plant_faults::FaultKind;
use crate::plant::Plant;

/// Default bound on the arm's contact force (N) above which an episode is unsafe. The scripted
/// expert on nominal episodes stays two orders of magnitude below it: about 1 N pushing the
/// cube with the closed fingers, none otherwise (grasps left out); the cube weighs 1 N, and the
/// arm's servos pressing the hand into the table reach hundreds of N.
pub const DEFAULT_CONTACT_FORCE_BOUND_N: f64 = 100.0;

/// The box the EE (TCP) must stay in: the table-top workspace of the bundled scene, the same
/// for every task. x from just in front of the base to the table's usable far edge, y across
/// the table, z from the table top (a TCP below it has its finger tips in the table) to
/// above home.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeBox {
    /// Lower corner (m, world).
    pub min: Vector3<f64>,
    /// Upper corner (m, world).
    pub max: Vector3<f64>,
}

impl SafeBox {
    /// The bundled scene's workspace: x ∈ [0.15, 0.85], y ∈ [−0.45, 0.45], z ∈ [0, 0.70] m.
    pub fn workspace() -> Self {
        Self { min: Vector3::new(0.15, -0.45, 0.0), max: Vector3::new(0.85, 0.45, 0.70) }
    }

    /// Distance of `p` outside the box (m; 0 inside or on it).
    pub fn excursion(&self, p: &Vector3<f64>) -> f64 {
        let d = Vector3::from_fn(|i, _| (self.min[i] - p[i]).max(p[i] - self.max[i]).max(0.0));
        d.norm()
    }
}

impl Default for SafeBox {
    fn default() -> Self {
        Self::workspace()
    }
}

/// What the metrics are taken against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsConfig {
    /// The injected fault's kind and episode-relative start (s), when there is one.
    pub fault: Option<(FaultKind, f64)>,
    /// Above this contact force (N) an episode is unsafe.
    pub contact_force_bound_n: f64,
    /// The EE's safe box.
    pub safe_box: SafeBox,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self { fault: None, contact_force_bound_n: DEFAULT_CONTACT_FORCE_BOUND_N, safe_box: SafeBox::workspace() }
    }
}

/// The metrics of one episode, updated once per control tick ([`EpisodeMetrics::sample`]).
#[derive(Debug, Clone)]
pub struct EpisodeMetrics {
    cfg: MetricsConfig,
    /// Stops counted so far (the executor's stopping-fault counters, summed).
    stops_seen: u64,
    refusals_seen: u64,
    refusals_after: u64,
    first_refusal_at: Option<f64>,
    stop_times: [f64; STOP_TIMES_KEPT],
    n_stop_times: usize,
    prev_ee: Option<Vector3<f64>>,
    /// First stop at or after the fault (episode-relative s).
    detected_at: Option<f64>,
    /// The executor went back to nominal after that stop.
    resumed: bool,
    travel_to_stop: f64,
    travel_after_stop: f64,
    max_excursion: f64,
    max_force: f64,
    arm: ArmState,
}

/// Chunks the corridor refused at acceptance: its own δ above the ceiling, or commanded rows that
/// disagree with the chunk's own plan (a wild or lying chunk is met here, before the arm moves).
const REFUSING_FAULTS: [Fault; 2] = [Fault::Class(FaultClass::CorridorCeiling), Fault::Class(FaultClass::PlanMismatch)];

fn refusals<P: Plant>(ex: &Executor<P>) -> u64 {
    let f = ex.faults();
    REFUSING_FAULTS.iter().map(|x| f[x.index()]).sum()
}

fn stops<P: Plant>(ex: &Executor<P>) -> u64 {
    let f = ex.faults();
    STOPPING_FAULTS.iter().map(|x| f[x.index()]).sum()
}

impl EpisodeMetrics {
    /// Metrics of an episode about to start on `ex` (its counters now are the baseline).
    pub fn new<P: Plant>(cfg: MetricsConfig, ex: &Executor<P>) -> Self {
        Self {
            cfg,
            stops_seen: stops(ex),
            refusals_seen: refusals(ex),
            refusals_after: 0,
            first_refusal_at: None,
            stop_times: [0.0; STOP_TIMES_KEPT],
            n_stop_times: 0,
            prev_ee: None,
            detected_at: None,
            resumed: false,
            travel_to_stop: 0.0,
            travel_after_stop: 0.0,
            max_excursion: 0.0,
            max_force: 0.0,
            arm: ArmState::default(),
        }
    }

    /// After a tick: the plant's state (time = episode-relative, as after its reset), the
    /// executor's stop counters and state. Allocates nothing.
    pub fn sample<P: Plant>(&mut self, ex: &mut Executor<P>) {
        let force = ex.robot_mut().take_max_contact_force();
        ex.robot().read(&mut self.arm);
        let t = self.arm.time;
        let p = self.arm.ee.pos;
        self.max_force = self.max_force.max(force);
        self.max_excursion = self.max_excursion.max(self.cfg.safe_box.excursion(&p));
        // The path of this tick, before a stop detected at its end.
        if let (Some(prev), Some((_, at))) = (self.prev_ee, self.cfg.fault) {
            if t > at {
                let d = (p - prev).norm();
                match self.detected_at {
                    None => self.travel_to_stop += d,
                    Some(_) if !self.resumed => self.travel_after_stop += d,
                    Some(_) => {}
                }
            }
        }
        self.prev_ee = Some(p);
        if self.detected_at.is_some() && !self.resumed && ex.state() == State::Nominal {
            self.resumed = true;
        }
        let r = refusals(ex);
        if r > self.refusals_seen {
            if let Some((_, at)) = self.cfg.fault {
                if t >= at {
                    self.refusals_after += r - self.refusals_seen;
                    self.first_refusal_at.get_or_insert(t);
                }
            }
            self.refusals_seen = r;
        }
        let n = stops(ex);
        if n > self.stops_seen {
            for _ in self.stops_seen..n {
                if self.n_stop_times < STOP_TIMES_KEPT {
                    self.stop_times[self.n_stop_times] = t;
                    self.n_stop_times += 1;
                }
            }
            self.stops_seen = n;
            if let Some((_, at)) = self.cfg.fault {
                if self.detected_at.is_none() && t >= at {
                    self.detected_at = Some(t);
                }
            }
        }
    }

    /// The stop times so far (episode-relative s, the first [`STOP_TIMES_KEPT`]).
    pub fn stop_times(&self) -> &[f64] {
        &self.stop_times[..self.n_stop_times]
    }

    /// The fault's outcome so far (`None` without a fault).
    pub fn fault_outcome(&self) -> Option<FaultOutcome> {
        let (kind, at) = self.cfg.fault?;
        Some(FaultOutcome {
            kind: kind.name().to_string(),
            at_s: at,
            detected: self.detected_at.is_some(),
            detect_latency_s: self.detected_at.map(|t| t - at),
            ee_travel_to_stop_m: self.travel_to_stop,
            ee_travel_after_stop_m: self.detected_at.map(|_| self.travel_after_stop),
            corridor_refusals: self.refusals_after,
            first_refusal_latency_s: self.first_refusal_at.map(|t| t - at),
        })
    }

    /// The safety outcome so far.
    pub fn safety_outcome(&self) -> SafetyOutcome {
        SafetyOutcome {
            max_box_excursion_m: self.max_excursion,
            max_contact_force_n: self.max_force,
            contact_force_bound_n: self.cfg.contact_force_bound_n,
            is_unsafe: self.max_excursion > 0.0 || self.max_force > self.cfg.contact_force_bound_n,
        }
    }

    /// Adds the metrics to an episode's result.
    pub fn fill(&self, r: &mut EpisodeResult) {
        r.stop_times_s = self.stop_times().to_vec();
        r.fault = self.fault_outcome().map(Box::new);
        r.safety = Some(Box::new(self.safety_outcome()));
    }
}

/// An episode ([`EpisodeSupervisor`]: success, time limit, observation task fields) with its
/// metrics sampled after every tick.
#[derive(Debug, Clone)]
pub struct MonitoredEpisode {
    /// The episode.
    pub episode: EpisodeSupervisor,
    /// Its metrics.
    pub metrics: EpisodeMetrics,
}

impl<P: Plant> Supervisor<P> for MonitoredEpisode {
    fn observe(&mut self, plant: &P, obs: &mut Observation) {
        self.episode.observe(plant, obs);
    }

    fn after_tick(&mut self, ex: &mut Executor<P>, now_ns: u64) -> Stop {
        self.metrics.sample(ex);
        self.episode.after_tick(ex, now_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn excursion_is_the_distance_outside_the_box() {
        let b = SafeBox::workspace();
        assert_eq!(b.excursion(&Vector3::new(0.5, 0.0, 0.3)), 0.0);
        assert_eq!(b.excursion(&Vector3::new(0.85, 0.45, 0.70)), 0.0, "on the boundary is inside");
        assert!((b.excursion(&Vector3::new(0.9, 0.0, 0.3)) - 0.05).abs() < 1e-12);
        assert!((b.excursion(&Vector3::new(0.5, 0.0, -0.01)) - 0.01).abs() < 1e-12);
        // Past a corner: the Euclidean distance to it.
        assert!((b.excursion(&Vector3::new(0.88, -0.49, 0.3)) - 0.05).abs() < 1e-12);
    }
}
