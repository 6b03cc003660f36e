//! Acceptance, the first step of taking a chunk: the stateless checks, the sequence, and the
//! observation it was computed from. Nothing here moves the arm or touches the plan; a chunk
//! that passes is resolved to the commanded pose it must be integrated from.

use corridor::{ActionChunk, ChunkError, ChunkLimits};
use corridor_arm::Pose;

use crate::events::Fault;

/// Published observations remembered for resolving chunks (at 20 Hz: 6.4 s of history).
pub const OBS_HISTORY: usize = 128;

/// What the executor remembers of a published observation.
#[derive(Debug, Clone, Copy)]
pub struct ObsRecord {
    /// Its sequence number.
    pub seq: u64,
    /// Its time stamp (ns).
    pub time_ns: u64,
    /// The *commanded* EE pose at that time (FK of the joint command), not the measured one:
    /// a chunk's deltas are integrated from it, so a splice continues the reference the arm is
    /// tracking instead of jumping back by the tracking lag.
    pub pose: Pose,
}

/// Why a chunk was refused: its counter class and, for the stateless checks, the detail.
pub type Rejection = (Fault, Option<ChunkError>);

/// The acceptance state: bounds, the last accepted sequence number, the observation history.
#[derive(Debug, Clone)]
pub struct Acceptance {
    limits: ChunkLimits,
    max_obs_age_ns: u64,
    last_seq: Option<u64>,
    published: u64,
    history: [ObsRecord; OBS_HISTORY],
}

impl Acceptance {
    /// No observation published yet; any first sequence number accepted.
    pub fn new(limits: ChunkLimits, max_obs_age_ns: u64) -> Self {
        Self { limits, max_obs_age_ns, last_seq: None, published: 0, history: [ObsRecord { seq: u64::MAX, time_ns: 0, pose: Pose::identity() }; OBS_HISTORY] }
    }

    /// Record a published observation; returns its sequence number.
    pub fn publish(&mut self, time_ns: u64, pose: Pose) -> u64 {
        let seq = self.published;
        self.history[(seq % OBS_HISTORY as u64) as usize] = ObsRecord { seq, time_ns, pose };
        self.published += 1;
        seq
    }

    /// Sequence number the next published observation gets.
    pub fn next_obs_seq(&self) -> u64 {
        self.published
    }

    /// Forget the chunk sequence: the next chunk may start anywhere (a new episode, or a policy
    /// that went stale and may restart its numbering).
    pub fn forget_sequence(&mut self) {
        self.last_seq = None;
    }

    /// A chunk was executed: later ones must carry a larger sequence number.
    pub fn commit(&mut self, seq: u64) {
        self.last_seq = Some(seq);
    }

    /// Stateless bounds, sequence and observation checks at `now_ns`; on success, the
    /// observation record the chunk was computed from.
    pub fn check(&self, c: &ActionChunk, now_ns: u64) -> Result<ObsRecord, Rejection> {
        c.validate(&self.limits).map_err(|e| (Fault::Invalid(e.class() as u8), Some(e)))?;
        if let Some(last) = self.last_seq {
            if c.seq == last {
                return Err((Fault::SeqDuplicate, None));
            }
            if c.seq < last {
                return Err((Fault::SeqRegression, None));
            }
        }
        if c.obs_seq >= self.published {
            return Err((Fault::ObsFromFuture, None));
        }
        let rec = self.history[(c.obs_seq % OBS_HISTORY as u64) as usize];
        if rec.seq != c.obs_seq || rec.time_ns != c.obs_time_ns {
            return Err((Fault::ObsUnknown, None));
        }
        if now_ns.saturating_sub(rec.time_ns) > self.max_obs_age_ns {
            return Err((Fault::ObsTooOld, None));
        }
        Ok(rec)
    }
}

/// The commanded Δpos of `c` agrees with its declared planned Δp `dp`: per step within
/// `step_tol`, and accumulated within `drift_min + drift_frac·‖planned so far‖` at every step —
/// the tolerances the run-time monitor holds the realized motion to. A chunk that lies about
/// its plan (commands one motion, declares another) would otherwise run until the realized
/// motion left the corridor; this refuses it before the arm moves.
pub fn plan_agrees(c: &ActionChunk, dp: &[corridor::V3], step_tol: f64, drift_min: f64, drift_frac: f64) -> bool {
    let mut lie = [0.0f64; 3];
    let mut planned = [0.0f64; 3];
    for (i, d) in dp.iter().enumerate() {
        let a = c.dpos(i);
        let step = [a[0] - d[0], a[1] - d[1], a[2] - d[2]];
        if corridor::geom::norm(step) > step_tol {
            return false;
        }
        for j in 0..3 {
            lie[j] += step[j];
            planned[j] += d[j];
        }
        if corridor::geom::norm(lie) > drift_min + drift_frac * corridor::geom::norm(planned) {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(seq: u64, obs: &ObsRecord) -> ActionChunk {
        let mut c = ActionChunk::zeroed();
        c.seq = seq;
        c.obs_seq = obs.seq;
        c.obs_time_ns = obs.time_ns;
        c.step_period_ns = 50_000_000;
        c.t = 4;
        c.d = 10;
        c.k = 2;
        c
    }

    #[test]
    fn sequence_and_observation_rules() {
        let mut a = Acceptance::new(ChunkLimits::default(), 500_000_000);
        let s0 = a.publish(1_000, Pose::identity());
        let rec = ObsRecord { seq: s0, time_ns: 1_000, pose: Pose::identity() };
        assert!(a.check(&chunk(5, &rec), 2_000).is_ok());
        a.commit(5);
        assert_eq!(a.check(&chunk(5, &rec), 2_000).map(|_| ()), Err((Fault::SeqDuplicate, None)));
        assert_eq!(a.check(&chunk(4, &rec), 2_000).map(|_| ()), Err((Fault::SeqRegression, None)));
        a.forget_sequence();
        assert!(a.check(&chunk(1, &rec), 2_000).is_ok());
        // from the future, unknown (wrong time stamp), too old
        let future = ObsRecord { seq: 7, ..rec };
        assert_eq!(a.check(&chunk(6, &future), 2_000).map(|_| ()), Err((Fault::ObsFromFuture, None)));
        let wrong_time = ObsRecord { time_ns: 999, ..rec };
        assert_eq!(a.check(&chunk(6, &wrong_time), 2_000).map(|_| ()), Err((Fault::ObsUnknown, None)));
        assert_eq!(a.check(&chunk(6, &rec), 1_000 + 600_000_000).map(|_| ()), Err((Fault::ObsTooOld, None)));
    }

    #[test]
    fn evicted_observations_are_unknown() {
        let mut a = Acceptance::new(ChunkLimits::default(), u64::MAX);
        let first = ObsRecord { seq: a.publish(10, Pose::identity()), time_ns: 10, pose: Pose::identity() };
        for i in 0..OBS_HISTORY as u64 {
            a.publish(20 + i, Pose::identity());
        }
        assert_eq!(a.check(&chunk(1, &first), 1_000).map(|_| ()), Err((Fault::ObsUnknown, None)));
    }
}
