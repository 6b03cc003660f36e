//! The typed run summary the executor process writes (`--summary-json`) and streams
//! (`--output jsonl`), and that `corridor run` reads back: one type on both sides instead of
//! parsed stdout and string keys.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::events::{Fault, State, FAULT_CLASSES};
use crate::runner::LoopStats;
use crate::stats::Histogram;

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
    pub fn of(h: &Histogram) -> Self {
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
    /// IPC send/receive errors.
    pub ipc_errors: u64,
    /// Log events lost because the logger fell behind.
    pub events_dropped: u64,
}

impl RunSummary {
    /// Assemble from the episodes, the executor's counters and the loop's statistics.
    #[allow(clippy::too_many_arguments)]
    pub fn new(task: &str, clock: &str, episodes: Vec<EpisodeResult>, chunks_accepted: u64, faults: &[u64; FAULT_CLASSES], transitions: &[u64], stats: &LoopStats, ipc_errors: u64, events_dropped: u64) -> Self {
        let n = episodes.len();
        let ok = episodes.iter().filter(|e| e.success).count();
        Self {
            task: task.to_string(),
            clock: clock.to_string(),
            success_rate: if n > 0 { ok as f64 / n as f64 } else { 0.0 },
            episodes,
            chunks_accepted,
            faults: faults.iter().enumerate().filter(|(_, c)| **c > 0).map(|(i, c)| (Fault::name_of(i).to_string(), *c)).collect(),
            transitions_into: State::ALL.iter().map(|s| (s.name().to_string(), transitions[*s as usize])).collect(),
            lateness_ns: Percentiles::of(&stats.lateness),
            compute_ns: Percentiles::of(&stats.compute),
            overruns: stats.overruns,
            lateness_hist_ns: stats.lateness.buckets().collect(),
            compute_hist_ns: stats.compute.buckets().collect(),
            ticks: stats.lateness.count(),
            ipc_errors,
            events_dropped,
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
        )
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
