//! The fallback state machine as a plain algorithm struct: which state the executor is in,
//! what moves it, when repeated faults latch. It owns no motion and no robot; the executor
//! acts on the transitions it returns (brake, hold, resume).
//!
//! ```text
//!   Idle ──chunk──▶ Nominal ──fault──▶ Stopping ──at rest──▶ Holding ──chunk──▶ Nominal
//!                      │                   │  (latch pending)
//!                      └──plan ran dry──▶ Holding             └──at rest──▶ Latched ──operator reset──▶ Holding
//! ```
//! A fault latches when it is the `latch_after`-th stopping fault within `latch_window`; a
//! failure of the brake itself latches at once. Only [`Fallback::reset_latch`] (the operator)
//! leaves Latched: [`Fallback::restart`] (a new episode) does not.

use corridor::msg::EXECUTOR_STATES;

use crate::config::FallbackSettings;

/// Executor states (the `Telemetry::state` values): the wire contract's list.
pub use corridor::msg::ExecutorState as State;

/// A state change: (from, to).
pub type Transition = (State, State);

/// The state machine. Sized at construction (the fault-time ring holds `latch_after` entries);
/// no method allocates.
#[derive(Debug, Clone)]
pub struct Fallback {
    state: State,
    transitions: [u64; EXECUTOR_STATES],
    window_ns: u64,
    latch_after: usize,
    /// Times of the most recent stopping faults (a ring of `latch_after` entries; `None` = empty).
    fault_times: Vec<Option<u64>>,
    next_slot: usize,
    latch_pending: bool,
}

impl Fallback {
    /// Idle, no fault history.
    pub fn new(cfg: &FallbackSettings) -> Self {
        let latch_after = cfg.latch_after.max(1) as usize;
        Self {
            state: State::Idle,
            transitions: [0; EXECUTOR_STATES],
            window_ns: (cfg.latch_window_s * 1e9) as u64,
            latch_after,
            fault_times: vec![None; latch_after],
            next_slot: 0,
            latch_pending: false,
        }
    }

    /// Current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Transitions into each state so far (indexed by `State as usize`).
    pub fn transitions(&self) -> &[u64; EXECUTOR_STATES] {
        &self.transitions
    }

    /// Whether the stop in progress will end Latched.
    pub fn latch_pending(&self) -> bool {
        self.latch_pending
    }

    /// A chunk may be accepted now (not while braking or latched).
    pub fn accepts_chunks(&self) -> bool {
        !matches!(self.state, State::Stopping | State::Latched)
    }

    fn go(&mut self, to: State) -> Option<Transition> {
        if to == self.state {
            return None;
        }
        let from = self.state;
        self.state = to;
        self.transitions[to as usize] += 1;
        Some((from, to))
    }

    /// A chunk was accepted: execute it.
    pub fn accepted(&mut self) -> Option<Transition> {
        self.go(State::Nominal)
    }

    /// The plan ran dry and the arm is at rest on its last waypoint.
    pub fn ran_dry(&mut self) -> Option<Transition> {
        self.go(State::Holding)
    }

    /// A stopping fault at `now_ns`: brake. Latches at rest when this is the `latch_after`-th
    /// fault within the window.
    pub fn fault(&mut self, now_ns: u64) -> Option<Transition> {
        let recent = 1 + self.fault_times.iter().flatten().filter(|&&t| now_ns.saturating_sub(t) <= self.window_ns).count();
        self.fault_times[self.next_slot] = Some(now_ns);
        self.next_slot = (self.next_slot + 1) % self.latch_after;
        self.latch_pending = recent >= self.latch_after;
        self.go(State::Stopping)
    }

    /// The stop in progress must end Latched whatever the count (the motion generator failed).
    pub fn escalate(&mut self) {
        self.latch_pending = true;
    }

    /// Even the brake failed: latch now.
    pub fn latch_now(&mut self) -> Option<Transition> {
        self.go(State::Latched)
    }

    /// The brake brought the arm to rest: hold, or latch.
    pub fn at_rest(&mut self) -> Option<Transition> {
        if self.state != State::Stopping {
            return None;
        }
        let to = if self.latch_pending { State::Latched } else { State::Holding };
        self.go(to)
    }

    /// The operator's reset: out of Latched into Holding, fault history cleared. `None` (and
    /// nothing changes) in any other state.
    pub fn reset_latch(&mut self) -> Option<Transition> {
        if self.state != State::Latched {
            return None;
        }
        self.fault_times.fill(None);
        self.latch_pending = false;
        self.go(State::Holding)
    }

    /// A new episode (the robot was reset or moved externally): Idle, unless latched —
    /// a latch outlives episodes until the operator resets it.
    pub fn restart(&mut self) -> Option<Transition> {
        if self.state == State::Latched {
            return None;
        }
        self.latch_pending = false;
        self.go(State::Idle)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fsm(latch_after: u32) -> Fallback {
        Fallback::new(&FallbackSettings { latch_after, latch_window_s: 10.0, ..FallbackSettings::default() })
    }
    const S: u64 = 1_000_000_000;

    #[test]
    fn a_fault_stops_then_holds_and_a_chunk_resumes() {
        let mut f = fsm(3);
        assert_eq!(f.accepted(), Some((State::Idle, State::Nominal)));
        assert_eq!(f.fault(S), Some((State::Nominal, State::Stopping)));
        assert!(!f.accepts_chunks());
        assert_eq!(f.at_rest(), Some((State::Stopping, State::Holding)));
        assert!(f.accepts_chunks());
        assert_eq!(f.accepted(), Some((State::Holding, State::Nominal)));
        assert_eq!(f.transitions()[State::Stopping as usize], 1);
    }

    #[test]
    fn the_nth_fault_within_the_window_latches_and_only_the_operator_clears_it() {
        let mut f = fsm(3);
        for i in 0..3 {
            f.accepted();
            f.fault(S + i * S);
            f.at_rest();
        }
        assert_eq!(f.state(), State::Latched);
        assert!(!f.accepts_chunks());
        assert_eq!(f.restart(), None, "a new episode does not clear a latch");
        assert_eq!(f.state(), State::Latched);
        assert_eq!(f.reset_latch(), Some((State::Latched, State::Holding)));
        // history cleared: the next fault alone does not latch
        f.accepted();
        f.fault(4 * S);
        f.at_rest();
        assert_eq!(f.state(), State::Holding);
    }

    #[test]
    fn faults_outside_the_window_do_not_count() {
        let mut f = fsm(3);
        for i in 0..10 {
            f.accepted();
            f.fault(i * 6 * S); // 6 s apart: never three within 10 s
            assert_eq!(f.at_rest(), Some((State::Stopping, State::Holding)), "fault {i}");
        }
    }

    #[test]
    fn latch_after_larger_than_any_fixed_cap_works() {
        // The ring is sized by the configuration: no hidden cap below `latch_after`.
        let mut f = fsm(40);
        for i in 0..39 {
            f.accepted();
            f.fault(S + i * 1000);
            f.at_rest();
            assert_eq!(f.state(), State::Holding, "fault {i}");
        }
        f.accepted();
        f.fault(S + 40_000);
        f.at_rest();
        assert_eq!(f.state(), State::Latched);
    }

    #[test]
    fn escalation_and_brake_failure_latch() {
        let mut f = fsm(3);
        f.accepted();
        f.fault(S);
        f.escalate();
        assert_eq!(f.at_rest(), Some((State::Stopping, State::Latched)));
        let mut g = fsm(3);
        g.accepted();
        g.fault(S);
        assert_eq!(g.latch_now(), Some((State::Stopping, State::Latched)));
    }

    #[test]
    fn restart_returns_to_idle_from_any_unlatched_state() {
        let mut f = fsm(3);
        f.accepted();
        assert_eq!(f.restart(), Some((State::Nominal, State::Idle)));
        f.accepted();
        f.fault(S);
        assert_eq!(f.restart(), Some((State::Stopping, State::Idle)));
        assert!(!f.latch_pending());
    }
}
