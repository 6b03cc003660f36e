//! What the executor says back to the policy: its telemetry (state, fault counters) and, in
//! each observation, its measured delay. A policy whose chunks are refused, or whose arm the
//! executor stopped, sees why at once in its log and its summary, instead of only through the
//! arm not moving.
//!
//! Counts are differences from the first telemetry record seen, so a policy attached to a
//! running executor does not inherit what happened before it.

use std::collections::BTreeMap;

use corridor::msg::{fault_name, ExecutorState, Observation, Telemetry, FAULT_COUNTERS};
use serde::Serialize;

/// The executor's feedback so far.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Feedback {
    /// Telemetry records read.
    pub telemetry_records: u64,
    /// Executor state changes seen, by the state entered.
    pub executor_states: BTreeMap<&'static str, u64>,
    /// Executor fault counters that rose while the policy ran, by name (refusals of its chunks
    /// and stops of the arm alike).
    pub executor_faults: BTreeMap<&'static str, u64>,
    /// The executor's delay estimate (`Observation::delay_steps`), largest and last seen, in
    /// chunk steps.
    pub delay_steps_max: u32,
    /// The last one.
    pub delay_steps_last: u32,
    #[serde(skip)]
    base: Option<[u64; FAULT_COUNTERS]>,
    #[serde(skip)]
    last: [u64; FAULT_COUNTERS],
    #[serde(skip)]
    state: Option<u32>,
}

impl Feedback {
    /// A telemetry record arrived: log and count what changed.
    pub fn telemetry(&mut self, t: &Telemetry) {
        self.telemetry_records += 1;
        let base = *self.base.get_or_insert(t.faults);
        for (i, (&now, &before)) in t.faults.iter().zip(&self.last).enumerate() {
            if now > before && self.state.is_some() {
                let name = fault_name(i).unwrap_or("unassigned");
                let total = now.saturating_sub(base[i]);
                tracing::warn!(fault = name, rose_by = now - before, total, chunk_seq = t.chunk_seq, "executor: {name} +{} (total {total} while this policy runs)", now - before);
            }
        }
        for (i, &now) in t.faults.iter().enumerate() {
            let d = now.saturating_sub(base[i]);
            if d > 0 {
                self.executor_faults.insert(fault_name(i).unwrap_or("unassigned"), d);
            }
        }
        self.last = t.faults;
        if self.state != Some(t.state) {
            let name = ExecutorState::from_u32(t.state).map_or("unknown", ExecutorState::name);
            if let Some(prev) = self.state {
                let from = ExecutorState::from_u32(prev).map_or("unknown", ExecutorState::name);
                *self.executor_states.entry(name).or_insert(0) += 1;
                match ExecutorState::from_u32(t.state) {
                    Some(ExecutorState::Stopping | ExecutorState::Latched) => tracing::warn!(from, to = name, "executor state: {from} -> {name}"),
                    _ => tracing::info!(from, to = name, "executor state: {from} -> {name}"),
                }
            }
            self.state = Some(t.state);
        }
    }

    /// An observation arrived: note the executor's delay estimate.
    pub fn observation(&mut self, o: &Observation) {
        self.delay_steps_last = o.delay_steps;
        self.delay_steps_max = self.delay_steps_max.max(o.delay_steps);
    }

    /// One line naming the refusals and stops, if there were any.
    pub fn summary_line(&self) -> Option<String> {
        if self.executor_faults.is_empty() {
            return None;
        }
        let parts: Vec<String> = self.executor_faults.iter().map(|(k, v)| format!("{k} {v}")).collect();
        Some(format!("the executor counted {} while this policy ran", parts.join(", ")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use corridor::FaultClass;

    #[test]
    fn counts_are_differences_from_the_first_record_and_state_changes_are_counted() {
        let mut f = Feedback::default();
        let mut t = Telemetry::zeroed();
        t.faults[FaultClass::ObsTooOld.index()] = 5; // before this policy
        t.state = ExecutorState::Nominal as u32;
        f.telemetry(&t);
        assert!(f.executor_faults.is_empty() && f.executor_states.is_empty());
        t.faults[FaultClass::ObsTooOld.index()] = 8;
        t.state = ExecutorState::Stopping as u32;
        f.telemetry(&t);
        t.state = ExecutorState::Holding as u32;
        f.telemetry(&t);
        f.telemetry(&t);
        assert_eq!(f.executor_faults.get("obs_too_old"), Some(&3));
        assert_eq!(f.executor_states.get("stopping"), Some(&1));
        assert_eq!(f.executor_states.get("holding"), Some(&1));
        assert_eq!(f.telemetry_records, 4);
        assert_eq!(f.summary_line().as_deref(), Some("the executor counted obs_too_old 3 while this policy ran"));
        let mut o = Observation::zeroed();
        o.delay_steps = 6;
        f.observation(&o);
        o.delay_steps = 2;
        f.observation(&o);
        assert_eq!((f.delay_steps_max, f.delay_steps_last), (6, 2));
    }
}
