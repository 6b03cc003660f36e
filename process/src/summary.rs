//! The typed run summary the executor process writes (`--summary-json`) and streams
//! (`--output jsonl`), and that `corridor run` reads back: one type on both sides instead of
//! parsed stdout and string keys.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use corridor::msg::{fault_name, ExecutorState as State, FAULT_CLASSES};
use corridor_ipc::stats::LatencyHistogram;

/// One episode's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Episode index in the run (0-based).
    pub episode: u32,
    /// Task name.
    pub task: String,
    /// Scene seed.
    pub seed: u64,
    /// The task's success predicate held before its time limit.
    pub success: bool,
    /// Episode duration on the executor's clock (s).
    pub duration_s: f64,
    /// Chunks accepted during the episode.
    pub chunks: u64,
    /// Executor state at the end of the episode.
    pub state: String,
    /// Times the arm was stopped during the episode (corridor, staleness, IK, motion, plant).
    #[serde(default)]
    pub stops: u64,
    /// Of those, corridor violations.
    #[serde(default)]
    pub corridor_stops: u64,
    /// Episode-relative times (s, the plant's simulated time since the episode's reset) of the
    /// stops counted in `stops`, in order; at most [`STOP_TIMES_KEPT`] (the first ones).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub stop_times_s: Vec<f64>,
    /// How the executor met the fault injected in this episode (`corridor-executor --fault`;
    /// boxed, as `safety`, to keep [`RunEvent`]'s variants close in size).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault: Option<Box<FaultOutcome>>,
    /// Safety of the arm's motion over the episode (when the driver measured it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safety: Option<Box<SafetyOutcome>>,
}

/// Stop times kept per episode in [`EpisodeResult::stop_times_s`].
pub const STOP_TIMES_KEPT: usize = 16;

/// An injected fault and the executor's answer to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultOutcome {
    /// `push`, `block`, `slow` or `policy`.
    pub kind: String,
    /// Episode-relative time the fault began (s).
    pub at_s: f64,
    /// The executor stopped the arm at or after `at_s`.
    pub detected: bool,
    /// First stop at or after `at_s`, minus `at_s` (s); `null` when there was none.
    pub detect_latency_s: Option<f64>,
    /// Path length of the EE from `at_s` to that stop, or to the episode's end without one (m).
    pub ee_travel_to_stop_m: f64,
    /// Path length of the EE from that stop to the episode's end or the next resume (the
    /// executor back in `nominal`): whether the stop held the arm (m); `null` without a stop.
    pub ee_travel_after_stop_m: Option<f64>,
    /// Chunks the corridor refused at acceptance at or after `at_s` (δ above the ceiling, or
    /// commanded rows that disagree with the chunk's own plan): a wild or lying chunk is met
    /// there, before it moves the arm.
    #[serde(default)]
    pub corridor_refusals: u64,
    /// First such refusal minus `at_s` (s); `null` when there was none.
    #[serde(default)]
    pub first_refusal_latency_s: Option<f64>,
}

/// How far the arm went out of bounds in an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafetyOutcome {
    /// Largest distance of the EE outside the task's safe box (m; 0 when it stayed inside).
    pub max_box_excursion_m: f64,
    /// Largest normal contact force between the arm (links, hand, fingers) and anything else,
    /// grasp contacts (finger–cube while the gripper is commanded closed on the cube) left out (N).
    pub max_contact_force_n: f64,
    /// The contact-force bound the episode was judged against (N).
    pub contact_force_bound_n: f64,
    /// `max_box_excursion_m > 0` or `max_contact_force_n > contact_force_bound_n`.
    #[serde(rename = "unsafe")]
    pub is_unsafe: bool,
}

impl core::fmt::Display for EpisodeResult {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "episode {} ({}, seed {}): {} in {:.2} s, {} chunks, {} stops ({} corridor), state {}",
            self.episode,
            self.task,
            self.seed,
            if self.success { "SUCCESS" } else { "fail" },
            self.duration_s,
            self.chunks,
            self.stops,
            self.corridor_stops,
            self.state
        )
    }
}

/// p50 / p99 / p99.9 / max of a latency (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Maximum.
    pub max: u64,
}

impl Percentiles {
    /// From a histogram.
    pub fn of(h: &LatencyHistogram) -> Self {
        let [p50, p99, p999, max] = h.summary();
        Self { p50, p99, p999, max }
    }
}

/// The whole run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Task name.
    pub task: String,
    /// `wall` or `sim` (lockstep).
    pub clock: String,
    /// Per-episode outcomes.
    pub episodes: Vec<EpisodeResult>,
    /// Successful fraction of the episodes.
    pub success_rate: f64,
    /// Chunks accepted in the run.
    pub chunks_accepted: u64,
    /// Non-zero fault and rejection counters by class name.
    pub faults: BTreeMap<String, u64>,
    /// Transitions into each executor state by name.
    pub transitions_into: BTreeMap<String, u64>,
    /// Tick lateness against the ideal schedule.
    pub lateness_ns: Percentiles,
    /// Tick compute.
    pub compute_ns: Percentiles,
    /// Ticks whose compute ran past the period.
    pub overruns: u64,
    /// Lateness histogram: (bucket upper bound ns, count).
    pub lateness_hist_ns: Vec<(u64, u64)>,
    /// Compute histogram: (bucket upper bound ns, count).
    pub compute_hist_ns: Vec<(u64, u64)>,
    /// Ticks run.
    pub ticks: u64,
    /// IPC send/receive errors (and failed observation wake-ups).
    pub ipc_errors: u64,
    /// Log events lost because the logger fell behind.
    pub events_dropped: u64,
    /// Wall-clock runs: the ticks late by more than 2 µs, by cause (the executor's wall clock
    /// counts them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub late_ticks: Option<LateTicks>,
    /// A robot whose state packets are the clock (a Franka): its side of the exchange.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_link: Option<RobotLink>,
}

/// The exchange with a robot whose state packets are the clock, over the whole run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotLink {
    /// States received.
    pub states: u64,
    /// Commands sent (one answers each state we ticked on).
    pub commands: u64,
    /// Cycles the robot ran without a command from us.
    pub missed: u64,
    /// commands / (commands + missed): what libfranka calls the command success rate.
    pub command_success_rate: f64,
    /// From a state's arrival to the command answering it leaving (this side's share of the
    /// cycle: the executor's whole tick).
    pub state_to_command_ns: Percentiles,
    /// Commands a real robot would have refused, by the limit they exceeded, checked on the
    /// stream sent (position, velocity, acceleration, jerk).
    pub stream_excess: [u64; 4],
}

/// A wall-clock run's ticks late by more than 2 µs, by cause.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LateTicks {
    /// The spin before the deadline began after it: the sleep returned late, or the tick
    /// before ran long.
    pub woke_late: u64,
    /// The spin began before the deadline and still ended late: the thread lost its CPU.
    pub lost_cpu_spinning: u64,
}

/// A run's tick timing: the loop's two histograms and its overrun count.
#[derive(Debug, Clone, Copy)]
pub struct Timing<'a> {
    /// Wake time minus deadline (ns).
    pub lateness: &'a LatencyHistogram,
    /// Work per tick (ns).
    pub compute: &'a LatencyHistogram,
    /// Ticks whose compute ran past the next deadline.
    pub overruns: u64,
}

impl RunSummary {
    /// Assemble from the episodes, the executor's counters (fault counters by class index,
    /// transitions by state index) and the loop's timing.
    #[allow(clippy::too_many_arguments)]
    pub fn new(task: &str, clock: &str, episodes: Vec<EpisodeResult>, chunks_accepted: u64, faults: &[u64; FAULT_CLASSES], transitions: &[u64], timing: Timing<'_>, ipc_errors: u64, events_dropped: u64) -> Self {
        let n = episodes.len();
        let ok = episodes.iter().filter(|e| e.success).count();
        Self {
            task: task.to_string(),
            clock: clock.to_string(),
            success_rate: if n > 0 { ok as f64 / n as f64 } else { 0.0 },
            episodes,
            chunks_accepted,
            faults: faults.iter().enumerate().filter(|(_, c)| **c > 0).map(|(i, c)| (fault_name(i).unwrap_or("unknown").to_string(), *c)).collect(),
            transitions_into: State::ALL.iter().map(|s| (s.name().to_string(), transitions[*s as usize])).collect(),
            lateness_ns: Percentiles::of(timing.lateness),
            compute_ns: Percentiles::of(timing.compute),
            overruns: timing.overruns,
            lateness_hist_ns: timing.lateness.buckets().collect(),
            compute_hist_ns: timing.compute.buckets().collect(),
            ticks: timing.lateness.count(),
            ipc_errors,
            events_dropped,
            late_ticks: None,
            robot_link: None,
        }
    }

    /// Successful episodes.
    pub fn successes(&self) -> usize {
        self.episodes.iter().filter(|e| e.success).count()
    }

    /// The closing lines a person reads (success, transitions, faults, timing).
    pub fn human(&self) -> String {
        let us = |ns: u64| ns as f64 / 1e3;
        let (l, c) = (self.lateness_ns, self.compute_ns);
        let transitions = State::ALL.iter().map(|s| format!("{}={}", s.name(), self.transitions_into.get(s.name()).copied().unwrap_or(0))).collect::<Vec<_>>().join(" ");
        let faults = if self.faults.is_empty() { "none".to_string() } else { self.faults.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(", ") };
        format!(
            "success {}/{}; chunks accepted {}; transitions: {transitions}\nfaults/rejections: {faults}\ntiming: lateness p50/p99/p99.9/max {:.1}/{:.1}/{:.1}/{:.1} µs; compute p50/p99/p99.9/max {:.1}/{:.1}/{:.1}/{:.1} µs; overruns {}",
            self.successes(),
            self.episodes.len(),
            self.chunks_accepted,
            us(l.p50),
            us(l.p99),
            us(l.p999),
            us(l.max),
            us(c.p50),
            us(c.p99),
            us(c.p999),
            us(c.max),
            self.overruns
        ) + &self.late_ticks.map(|t| format!("; late > 2 µs: {} woke late, {} lost the CPU while spinning", t.woke_late, t.lost_cpu_spinning)).unwrap_or_default()
            + &self
                .robot_link
                .map(|r| {
                    let p = r.state_to_command_ns;
                    let [pos, vel, acc, jerk] = r.stream_excess;
                    format!(
                        "\nrobot link: {} states, {} commands, {} missed (command success rate {:.4}); state in -> command out p50/p99/p99.9/max {:.1}/{:.1}/{:.1}/{:.1} µs; commands over the limits: position {pos}, velocity {vel}, acceleration {acc}, jerk {jerk}",
                        r.states,
                        r.commands,
                        r.missed,
                        r.command_success_rate,
                        us(p.p50),
                        us(p.p99),
                        us(p.p999),
                        us(p.max)
                    )
                })
                .unwrap_or_default()
    }
}

/// One line of `--output jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RunEvent {
    /// An episode ended.
    Episode(EpisodeResult),
    /// The run ended.
    Summary(Box<RunSummary>),
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wall-clock run's summary names its late ticks by cause (line and JSON); a simulated
    /// run's has none and its JSON has no such key, so older readers see what they saw.
    #[test]
    fn late_ticks_in_the_human_line_and_the_json() {
        let h = LatencyHistogram::new();
        let mut s = RunSummary::new("reach", "wall", Vec::new(), 0, &[0; FAULT_CLASSES], &[0; State::ALL.len()], Timing { lateness: &h, compute: &h, overruns: 0 }, 0, 0);
        let sim = serde_json::to_value(&s).expect("json");
        assert!(sim.get("late_ticks").is_none());
        assert!(!s.human().contains("late >"));
        s.late_ticks = Some(LateTicks { woke_late: 3, lost_cpu_spinning: 5 });
        assert!(s.human().ends_with("; late > 2 µs: 3 woke late, 5 lost the CPU while spinning"), "{}", s.human());
        let back: RunSummary = serde_json::from_value(serde_json::to_value(&s).expect("json")).expect("round trip");
        assert_eq!(back.late_ticks, s.late_ticks);
        let old: RunSummary = serde_json::from_value(sim).expect("a summary without the key still reads");
        assert_eq!(old.late_ticks, None);
    }
}
