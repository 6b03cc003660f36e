//! When to compute a new chunk.
//!
//! * `OBS_FLAG_EPISODE_START`: immediately (and the policy state is reset).
//! * `OBS_FLAG_REQUEST_CHUNK`: immediately — lockstep mode; the answer carries that
//!   observation's `seq` as `obs_seq`.
//! * Otherwise (unless lockstep-only): when the steps left of the last chunk sent are at most
//!   `threshold × T`, like LeRobot's `chunk_size_threshold`. The executor publishes one
//!   observation per chunk step, so the steps consumed since that chunk are
//!   `obs.seq − chunk.obs_seq` (sequence numbers, so a dropped observation still counts).
//! * No chunk sent yet, or the observation sequence went backwards (executor restarted):
//!   immediately.

use corridor::msg::{OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK};

/// Why a chunk is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reason {
    /// `OBS_FLAG_EPISODE_START`.
    EpisodeStart,
    /// `OBS_FLAG_REQUEST_CHUNK`.
    Requested,
    /// Nothing sent yet.
    NoChunk,
    /// Observation sequence went backwards.
    SequenceReset,
    /// Remaining steps ≤ threshold × T.
    Threshold,
}

/// The trigger state.
#[derive(Clone, Debug)]
pub struct Trigger {
    t: usize,
    threshold: f64,
    lockstep_only: bool,
    last_obs_seq: Option<u64>,
}

impl Trigger {
    /// `threshold` is clamped to [0, 1]; `lockstep_only` disables the threshold trigger (chunks
    /// only on request, episode start and cold start).
    pub fn new(t: usize, threshold: f64, lockstep_only: bool) -> Self {
        let threshold = if threshold.is_finite() { threshold.clamp(0.0, 1.0) } else { 0.5 };
        Self { t, threshold, lockstep_only, last_obs_seq: None }
    }

    /// Steps of the last chunk not yet consumed at observation `obs_seq` (`None`: no chunk).
    pub fn remaining(&self, obs_seq: u64) -> Option<usize> {
        let last = self.last_obs_seq?;
        let used = obs_seq.checked_sub(last)?;
        Some(self.t.saturating_sub(usize::try_from(used).unwrap_or(usize::MAX)))
    }

    /// Decide for the observation `obs_seq` carrying `flags` (OR of the flags of every
    /// observation received since the last decision).
    pub fn decide(&self, obs_seq: u64, flags: u32) -> Option<Reason> {
        if flags & OBS_FLAG_EPISODE_START != 0 {
            return Some(Reason::EpisodeStart);
        }
        if flags & OBS_FLAG_REQUEST_CHUNK != 0 {
            return Some(Reason::Requested);
        }
        let Some(last) = self.last_obs_seq else {
            return Some(Reason::NoChunk);
        };
        if obs_seq < last {
            return Some(Reason::SequenceReset);
        }
        if self.lockstep_only {
            return None;
        }
        let remaining = self.remaining(obs_seq)?;
        (remaining as f64 <= self.threshold * self.t as f64).then_some(Reason::Threshold)
    }

    /// A chunk computed from observation `obs_seq` was sent.
    pub fn sent(&mut self, obs_seq: u64) {
        self.last_obs_seq = Some(obs_seq);
    }

    /// Forget the last chunk (new episode).
    pub fn reset(&mut self) {
        self.last_obs_seq = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threshold_fires_at_half_the_chunk() {
        let mut tr = Trigger::new(50, 0.5, false);
        assert_eq!(tr.decide(1, 0), Some(Reason::NoChunk));
        tr.sent(1);
        for seq in 1..26 {
            assert_eq!(tr.decide(seq, 0), None, "seq {seq}: {} steps left", 50 - (seq - 1));
        }
        assert_eq!(tr.remaining(26), Some(25));
        assert_eq!(tr.decide(26, 0), Some(Reason::Threshold));
        assert_eq!(tr.decide(3, OBS_FLAG_REQUEST_CHUNK), Some(Reason::Requested));
        assert_eq!(tr.decide(3, OBS_FLAG_EPISODE_START | OBS_FLAG_REQUEST_CHUNK), Some(Reason::EpisodeStart));
        assert_eq!(tr.decide(0, 0), Some(Reason::SequenceReset));
    }

    #[test]
    fn threshold_zero_waits_for_exhaustion_and_lockstep_never_fires_alone() {
        let mut tr = Trigger::new(10, 0.0, false);
        tr.sent(100);
        assert_eq!(tr.decide(109, 0), None);
        assert_eq!(tr.decide(110, 0), Some(Reason::Threshold));
        let mut ls = Trigger::new(10, 0.5, true);
        assert_eq!(ls.decide(5, 0), Some(Reason::NoChunk));
        ls.sent(5);
        assert_eq!(ls.decide(1000, 0), None);
        assert_eq!(ls.decide(1000, OBS_FLAG_REQUEST_CHUNK), Some(Reason::Requested));
        ls.reset();
        assert_eq!(ls.decide(1001, 0), Some(Reason::NoChunk));
    }
}
