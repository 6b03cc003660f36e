//! Acceptance, the first step of taking a chunk: the stateless checks, the sequence, and the
//! observation it was computed from. Nothing here moves the arm or touches the plan; a chunk
//! that passes is resolved to the commanded pose it must be integrated from.
//!
//! ## Sequence numbers are scoped to the policy's session
//! Every policy run stamps its chunks with a random session id (`ActionChunk::session`). Within
//! a session, a chunk must carry a larger `seq` than the last one accepted from it (else
//! `seq_duplicate` / `seq_regression`). A chunk from a session not seen before starts a fresh
//! sequence: a restarted policy is taken at once, and no chunk — not even one with
//! `seq = u64::MAX` — can lock a later session out. The last [`SESSIONS`] sessions keep their
//! high-water mark, so a superseded session's late or replayed chunks are still refused as
//! regressions. Session 0 ("none", a policy that does not stamp one) is a session like any
//! other: its restart needs [`Acceptance::forget_sequence`] (a new episode, or the stale-chunk
//! fallback), as before sessions existed.
//!
//! ## A chunk names the content it answers
//! `obs_seq` and `obs_time_ns` only name an observation: any reader learns them, and a process
//! that put other content under the same names (the scene changed, the request flag set) would
//! get chunks that pass every check by name. So a chunk also carries the
//! [`Observation::digest`](corridor::Observation::digest) of the observation it was computed
//! from, and the one the executor published under that `obs_seq`/`obs_time_ns` must have that
//! digest (else `obs_digest`). The executor fills in an observation's task fields after it is
//! recorded here, so the latest observation's digest is not known when it is recorded: it is
//! [sealed](Acceptance::seal) when the next one replaces it, and until then the caller supplies
//! it.

use corridor::{ActionChunk, ChunkError, ChunkLimits};
use corridor_arm::Pose;

use crate::fault::Fault;
use corridor::FaultClass;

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
    /// [`Observation::digest`](corridor::Observation::digest) of what was published, once
    /// [sealed](Acceptance::seal); `None` while its content may still be filled in.
    pub digest: Option<u64>,
    /// The plan the observation reported (`Observation::plan_seq`, `plan_steps`).
    pub plan: PlanRef,
}

/// The plan an observation reported: which chunk, from which of its steps, how many steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanRef {
    /// The chunk's sequence number (0: no plan).
    pub seq: u64,
    /// Its step in progress at the observation's time: `Observation::plan` row 0.
    pub first: usize,
    /// Rows reported.
    pub steps: usize,
}

impl PlanRef {
    /// No plan in force.
    pub const NONE: Self = Self { seq: 0, first: 0, steps: 0 };
}

/// The observation-age limit: a floor, following the measured delay up to a cap
/// (`ExecutorConfig::max_obs_age_ms`, `max_obs_age_follow`, `max_obs_age_cap_ms`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgeLimit {
    /// Never below (ns).
    pub floor_ns: u64,
    /// Times the largest recent delay (0: fixed at the floor).
    pub follow: f64,
    /// Never above (ns).
    pub cap_ns: u64,
}

/// Delays kept for the estimate (the largest of them counts).
pub const DELAYS_KEPT: usize = 4;

/// The delay between an observation and the chunk answering it reaching the executor, measured
/// on every chunk that names a published observation: the largest of the last [`DELAYS_KEPT`],
/// so a policy whose latency jitters is planned for at its slow end.
#[derive(Debug, Clone, Copy, Default)]
pub struct DelayEstimate {
    ns: [u64; DELAYS_KEPT],
    steps: [u32; DELAYS_KEPT],
    next: usize,
}

impl DelayEstimate {
    /// A chunk with steps of `step_ns` arrived `delay_ns` after its observation.
    pub fn record(&mut self, delay_ns: u64, step_ns: u64) {
        self.ns[self.next] = delay_ns;
        self.steps[self.next] = u32::try_from(delay_ns.div_ceil(step_ns.max(1))).unwrap_or(u32::MAX);
        self.next = (self.next + 1) % DELAYS_KEPT;
    }

    /// The estimate in chunk steps, rounded up (0 before any measurement).
    pub fn steps(&self) -> u32 {
        self.steps.iter().copied().max().unwrap_or(0)
    }

    /// The estimate (ns).
    pub fn ns(&self) -> u64 {
        self.ns.iter().copied().max().unwrap_or(0)
    }
}

/// Why a chunk was refused: its counter class and, for the stateless checks, the detail.
pub type Rejection = (Fault, Option<ChunkError>);

/// Sessions whose last accepted sequence number is remembered (most recent first). A policy
/// restart is one new session; 4 covers a few restarts in quick succession.
pub const SESSIONS: usize = 4;

/// The last chunk accepted from one session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionSeq {
    /// `ActionChunk::session`.
    pub session: u64,
    /// Its last accepted `seq`.
    pub seq: u64,
}

/// The acceptance state: bounds, the last accepted sequence number per session, the
/// observation history.
#[derive(Debug, Clone)]
pub struct Acceptance {
    limits: ChunkLimits,
    age: AgeLimit,
    delay: DelayEstimate,
    /// `sessions[0]` is the session of the last accepted chunk; `None` entries are unused and
    /// always after the used ones.
    sessions: [Option<SessionSeq>; SESSIONS],
    published: u64,
    history: [ObsRecord; OBS_HISTORY],
}

impl Acceptance {
    /// No observation published yet; any first sequence number accepted. A fixed age limit
    /// (`AgeLimit { floor_ns: max_obs_age_ns, follow: 0.0, .. }`) is [`Acceptance::with_age`].
    pub fn new(limits: ChunkLimits, max_obs_age_ns: u64) -> Self {
        Self::with_age(limits, AgeLimit { floor_ns: max_obs_age_ns, follow: 0.0, cap_ns: max_obs_age_ns })
    }

    /// [`Acceptance::new`] with an age limit that follows the measured delay.
    pub fn with_age(limits: ChunkLimits, age: AgeLimit) -> Self {
        let empty = ObsRecord { seq: u64::MAX, time_ns: 0, pose: Pose::identity(), digest: None, plan: PlanRef::NONE };
        Self { limits, age, delay: DelayEstimate::default(), sessions: [None; SESSIONS], published: 0, history: [empty; OBS_HISTORY] }
    }

    /// Record a published observation that reported `plan`; returns its sequence number. Its
    /// digest is not known yet ([`Acceptance::seal`]).
    pub fn publish(&mut self, time_ns: u64, pose: Pose, plan: PlanRef) -> u64 {
        let seq = self.published;
        self.history[(seq % OBS_HISTORY as u64) as usize] = ObsRecord { seq, time_ns, pose, digest: None, plan };
        self.published += 1;
        seq
    }

    /// The measured delay.
    pub fn delay(&self) -> &DelayEstimate {
        &self.delay
    }

    /// The age limit in force (ns): the floor, or the followed delay, within the cap.
    pub fn max_obs_age_ns(&self) -> u64 {
        let followed = (self.delay.ns() as f64 * self.age.follow).min(self.age.cap_ns as f64) as u64;
        self.age.floor_ns.max(followed)
    }

    /// The observation `seq` was published with content of digest `digest`: from now on only
    /// chunks echoing it answer it. Does nothing for an observation no longer remembered.
    pub fn seal(&mut self, seq: u64, digest: u64) {
        let rec = &mut self.history[(seq % OBS_HISTORY as u64) as usize];
        if rec.seq == seq {
            rec.digest = Some(digest);
        }
    }

    /// Sequence number the next published observation gets.
    pub fn next_obs_seq(&self) -> u64 {
        self.published
    }

    /// Forget the chunk sequence of every session: the next chunk may start anywhere (a new
    /// episode, or a policy that went stale and may restart its numbering).
    pub fn forget_sequence(&mut self) {
        self.sessions = [None; SESSIONS];
    }

    /// A chunk was executed: later ones of its session must carry a larger sequence number.
    /// Its session becomes the current one; the least recent of [`SESSIONS`] is forgotten.
    pub fn commit(&mut self, c: &ActionChunk) {
        let entry = SessionSeq { session: c.session, seq: c.seq };
        // The slot to drop: this session's own, else the last (unused or least recent).
        let at = self.sessions.iter().position(|s| s.is_some_and(|s| s.session == c.session)).unwrap_or(SESSIONS - 1);
        self.sessions.copy_within(0..at, 1);
        self.sessions[0] = Some(entry);
    }

    /// The session of the last accepted chunk and its sequence number (`None` after
    /// [`Acceptance::forget_sequence`] or before the first).
    pub fn current_session(&self) -> Option<SessionSeq> {
        self.sessions[0]
    }

    /// The last accepted sequence number of `session`, if it is remembered.
    pub fn last_seq_of(&self, session: u64) -> Option<u64> {
        self.sessions.iter().flatten().find(|s| s.session == session).map(|s| s.seq)
    }

    /// Stateless bounds, sequence and observation checks at `now_ns`; on success, the
    /// observation record the chunk was computed from. `unsealed` gives the digest of the
    /// observation whose record is not sealed yet (the latest), and is called only when the
    /// chunk answers that one.
    /// A chunk that names a published observation (whatever happens to it after) is a delay
    /// measurement: the age limit follows it ([`AgeLimit`]).
    pub fn check(&mut self, c: &ActionChunk, now_ns: u64, unsealed: impl FnOnce() -> u64) -> Result<ObsRecord, Rejection> {
        c.validate(&self.limits).map_err(|e| (Fault::Invalid(e.class() as u8), Some(e)))?;
        // Only against its own session: another session's numbers say nothing about this one.
        if let Some(last) = self.last_seq_of(c.session) {
            if c.seq == last {
                return Err((Fault::Class(FaultClass::SeqDuplicate), None));
            }
            if c.seq < last {
                return Err((Fault::Class(FaultClass::SeqRegression), None));
            }
        }
        if c.obs_seq >= self.published {
            return Err((Fault::Class(FaultClass::ObsFromFuture), None));
        }
        let rec = self.history[(c.obs_seq % OBS_HISTORY as u64) as usize];
        if rec.seq != c.obs_seq || rec.time_ns != c.obs_time_ns {
            return Err((Fault::Class(FaultClass::ObsUnknown), None));
        }
        if c.obs_digest != rec.digest.unwrap_or_else(unsealed) {
            return Err((Fault::Class(FaultClass::ObsDigest), None));
        }
        // Judged by the limit before this measurement, which then counts for later chunks.
        let age = now_ns.saturating_sub(rec.time_ns);
        let limit = self.max_obs_age_ns();
        self.delay.record(age, c.step_period_ns);
        if age > limit {
            return Err((Fault::Class(FaultClass::ObsTooOld), None));
        }
        Ok(rec)
    }
}

/// How far a chunk's commanded Δpos may stray from its declared planned Δp (metres).
///
/// The run-time monitor's tolerances alone do not bound a lie: the accumulated one,
/// `drift_min + drift_frac·‖planned so far‖`, grows with the length of the declared path, so a
/// chunk declaring a long path could command a motion that ends centimetres off it and still
/// agree. `max` caps both comparisons absolutely, whatever the chunk's length: an accepted chunk's
/// commanded waypoints are within `max` of its declared ones, at every step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanBounds {
    /// Per step: this chunk's increment tolerance `max(δ_min, α·δ_chunk)`.
    pub step: f64,
    /// Accumulated: the monitor's drift-tolerance floor.
    pub drift_min: f64,
    /// Accumulated: the monitor's drift tolerance per metre of planned displacement.
    pub drift_frac: f64,
    /// The absolute cap of the per-step and the accumulated difference (`monitor.plan_max`).
    pub max: f64,
}

/// The commanded Δpos of `c` agrees with its declared planned Δp `dp`: per step within
/// `min(b.step, b.max)`, and accumulated within `min(b.drift_min + b.drift_frac·‖planned so
/// far‖, b.max)` at every step. A chunk that lies about its plan (commands one motion, declares
/// another) would otherwise run until the realized motion left the corridor; this refuses it
/// before the arm moves.
pub fn plan_agrees(c: &ActionChunk, dp: &[corridor::V3], b: &PlanBounds) -> bool {
    let step_tol = b.step.min(b.max);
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
        if corridor::geom::norm(lie) > (b.drift_min + b.drift_frac * corridor::geom::norm(planned)).min(b.max) {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The digest the tests' observations have: a stand-in, since acceptance only compares it.
    const DIGEST: u64 = 0x5eed;

    fn chunk(seq: u64, obs: &ObsRecord) -> ActionChunk {
        let mut c = ActionChunk::zeroed();
        c.seq = seq;
        c.obs_seq = obs.seq;
        c.obs_time_ns = obs.time_ns;
        c.obs_digest = DIGEST;
        c.step_period_ns = 50_000_000;
        c.t = 4;
        c.d = 10;
        c.k = 2;
        c
    }

    #[test]
    fn sequence_and_observation_rules() {
        let mut a = Acceptance::new(ChunkLimits::default(), 500_000_000);
        let s0 = a.publish(1_000, Pose::identity(), PlanRef::NONE);
        let rec = ObsRecord { seq: s0, time_ns: 1_000, pose: Pose::identity(), digest: None, plan: PlanRef::NONE };
        let c5 = chunk(5, &rec);
        assert!(a.check(&c5, 2_000, || DIGEST).is_ok());
        a.commit(&c5);
        assert_eq!(a.check(&chunk(5, &rec), 2_000, || DIGEST).map(|_| ()), Err((Fault::Class(FaultClass::SeqDuplicate), None)));
        assert_eq!(a.check(&chunk(4, &rec), 2_000, || DIGEST).map(|_| ()), Err((Fault::Class(FaultClass::SeqRegression), None)));
        a.forget_sequence();
        assert!(a.check(&chunk(1, &rec), 2_000, || DIGEST).is_ok());
        // from the future, unknown (wrong time stamp), too old
        let future = ObsRecord { seq: 7, ..rec };
        assert_eq!(a.check(&chunk(6, &future), 2_000, || DIGEST).map(|_| ()), Err((Fault::Class(FaultClass::ObsFromFuture), None)));
        let wrong_time = ObsRecord { time_ns: 999, ..rec };
        assert_eq!(a.check(&chunk(6, &wrong_time), 2_000, || DIGEST).map(|_| ()), Err((Fault::Class(FaultClass::ObsUnknown), None)));
        assert_eq!(a.check(&chunk(6, &rec), 1_000 + 600_000_000, || DIGEST).map(|_| ()), Err((Fault::Class(FaultClass::ObsTooOld), None)));
    }

    fn in_session(session: u64, seq: u64, obs: &ObsRecord) -> ActionChunk {
        ActionChunk { session, ..chunk(seq, obs) }
    }

    /// Check, and commit if accepted (what the executor does when the rest passes too).
    fn offer(a: &mut Acceptance, c: &ActionChunk) -> Result<(), Fault> {
        a.check(c, 2_000, || DIGEST).map_err(|(f, _)| f)?;
        a.commit(c);
        Ok(())
    }

    #[test]
    fn a_new_session_starts_a_fresh_sequence_so_no_chunk_locks_a_later_one_out() {
        let mut a = Acceptance::new(ChunkLimits::default(), 500_000_000);
        let rec = ObsRecord { seq: a.publish(1_000, Pose::identity(), PlanRef::NONE), time_ns: 1_000, pose: Pose::identity(), digest: None, plan: PlanRef::NONE };
        let (legit, rogue, successor) = (0x1111, 0x2222, 0x3333);
        assert_eq!(offer(&mut a, &in_session(legit, 10, &rec)), Ok(()));
        // A chunk from another session with the largest sequence number there is…
        assert_eq!(offer(&mut a, &in_session(rogue, u64::MAX, &rec)), Ok(()));
        assert_eq!(a.current_session(), Some(SessionSeq { session: rogue, seq: u64::MAX }));
        // …does not lock the legitimate session out: it continues its own numbering,
        assert_eq!(offer(&mut a, &in_session(legit, 11, &rec)), Ok(()));
        // nor a later session (a restarted policy, numbering from 1).
        assert_eq!(offer(&mut a, &in_session(successor, 1, &rec)), Ok(()));
        assert_eq!(a.current_session(), Some(SessionSeq { session: successor, seq: 1 }));
        // The rogue's own session is what its chunk locked.
        assert_eq!(offer(&mut a, &in_session(rogue, 5, &rec)), Err(Fault::Class(FaultClass::SeqRegression)));
    }

    #[test]
    fn within_a_session_duplicates_and_regressions_are_refused_as_before() {
        let mut a = Acceptance::new(ChunkLimits::default(), 500_000_000);
        let rec = ObsRecord { seq: a.publish(1_000, Pose::identity(), PlanRef::NONE), time_ns: 1_000, pose: Pose::identity(), digest: None, plan: PlanRef::NONE };
        for session in [0u64, 7] {
            assert_eq!(offer(&mut a, &in_session(session, 100, &rec)), Ok(()));
            assert_eq!(offer(&mut a, &in_session(session, 100, &rec)), Err(Fault::Class(FaultClass::SeqDuplicate)));
            assert_eq!(offer(&mut a, &in_session(session, 99, &rec)), Err(Fault::Class(FaultClass::SeqRegression)));
            assert_eq!(offer(&mut a, &in_session(session, 101, &rec)), Ok(()));
        }
        // A refused chunk changes nothing: session 7 is current, at 101.
        assert_eq!(a.current_session(), Some(SessionSeq { session: 7, seq: 101 }));
    }

    #[test]
    fn a_superseded_session_keeps_its_mark_until_forgotten() {
        let mut a = Acceptance::new(ChunkLimits::default(), 500_000_000);
        let rec = ObsRecord { seq: a.publish(1_000, Pose::identity(), PlanRef::NONE), time_ns: 1_000, pose: Pose::identity(), digest: None, plan: PlanRef::NONE };
        assert_eq!(offer(&mut a, &in_session(1, 50, &rec)), Ok(()));
        assert_eq!(offer(&mut a, &in_session(2, 1, &rec)), Ok(()));
        // A late (or replayed) chunk of the session that was taken over is still a regression.
        assert_eq!(offer(&mut a, &in_session(1, 49, &rec)), Err(Fault::Class(FaultClass::SeqRegression)));
        assert_eq!(offer(&mut a, &in_session(1, 50, &rec)), Err(Fault::Class(FaultClass::SeqDuplicate)));
        // SESSIONS newer sessions push it out; then it is unknown, hence fresh.
        for s in 10..10 + SESSIONS as u64 {
            assert_eq!(offer(&mut a, &in_session(s, 1, &rec)), Ok(()));
        }
        assert_eq!(a.last_seq_of(1), None);
        assert_eq!(a.last_seq_of(10), Some(1));
        assert_eq!(offer(&mut a, &in_session(1, 3, &rec)), Ok(()));
        // forget_sequence (new episode, stale policy): every session starts afresh.
        a.forget_sequence();
        assert_eq!(a.current_session(), None);
        for s in [1, 10, 11] {
            assert_eq!(a.last_seq_of(s), None);
            assert_eq!(offer(&mut a, &in_session(s, 1, &rec)), Ok(()));
        }
    }

    #[test]
    fn commit_keeps_the_most_recent_sessions_in_order() {
        let mut a = Acceptance::new(ChunkLimits::default(), u64::MAX);
        let rec = ObsRecord { seq: a.publish(1_000, Pose::identity(), PlanRef::NONE), time_ns: 1_000, pose: Pose::identity(), digest: None, plan: PlanRef::NONE };
        for (s, q) in [(1, 1), (2, 1), (3, 1), (2, 2), (4, 1), (5, 1)] {
            a.commit(&in_session(s, q, &rec));
        }
        let got: Vec<(u64, u64)> = a.sessions.iter().flatten().map(|s| (s.session, s.seq)).collect();
        // 1 was the least recent when 5 arrived; 2 moved to the front when it committed again.
        assert_eq!(got, vec![(5, 1), (4, 1), (2, 2), (3, 1)]);
    }

    /// A chunk of `t` steps declaring `plan` per step and commanding `plan + lie` per step.
    fn lying(t: usize, plan: f32, lie: f32) -> (ActionChunk, Vec<corridor::V3>) {
        let mut c = ActionChunk::zeroed();
        c.t = t as u32;
        for row in c.actions.iter_mut().take(t) {
            row[1] = plan;
            row[2] = lie;
            row[8] = plan;
        }
        (c, vec![[0.0, f64::from(plan), 0.0]; t])
    }

    #[test]
    fn the_cap_bounds_the_lie_whatever_the_planned_distance() {
        let b = PlanBounds { step: 0.01, drift_min: 0.02, drift_frac: 0.1, max: 0.02 };
        let loose = PlanBounds { max: 1.0, ..b };
        // 38 steps of 10.5 mm declared (0.40 m), 1.4 mm per step commanded upwards (54 mm):
        // within 0.02 + 0.1·planned, beyond the cap.
        let (c, dp) = lying(38, 0.0105, 0.0014);
        assert!(plan_agrees(&c, &dp, &loose));
        assert!(!plan_agrees(&c, &dp, &b));
        // 0.5 mm per step: 19 mm at the end, accepted either way.
        let (c, dp) = lying(38, 0.0105, 0.0005);
        assert!(plan_agrees(&c, &dp, &b) && plan_agrees(&c, &dp, &loose));
        // The cap also bounds a single step when the chunk's own step tolerance is wider.
        let (c, dp) = lying(1, 0.0, 0.025);
        assert!(plan_agrees(&c, &dp, &PlanBounds { step: 0.04, drift_min: 0.05, max: 1.0, ..b }));
        assert!(!plan_agrees(&c, &dp, &PlanBounds { step: 0.04, drift_min: 0.05, ..b }));
    }

    #[test]
    fn a_chunk_answering_other_content_under_a_real_seq_and_time_is_refused() {
        let mut a = Acceptance::new(ChunkLimits::default(), u64::MAX);
        let first = ObsRecord { seq: a.publish(1_000, Pose::identity(), PlanRef::NONE), time_ns: 1_000, pose: Pose::identity(), digest: None, plan: PlanRef::NONE };
        // The latest observation: its digest comes from the caller, only when it is needed.
        assert!(a.check(&chunk(1, &first), 2_000, || DIGEST).is_ok());
        let forged = ActionChunk { obs_digest: DIGEST ^ 1, ..chunk(1, &first) };
        assert_eq!(a.check(&forged, 2_000, || DIGEST).map(|_| ()), Err((Fault::Class(FaultClass::ObsDigest), None)));
        // Not asked for a chunk that fails by name first.
        let unknown = ObsRecord { time_ns: 999, ..first };
        assert_eq!(a.check(&chunk(1, &unknown), 2_000, || unreachable!()).map(|_| ()), Err((Fault::Class(FaultClass::ObsUnknown), None)));
        // Sealed when the next observation replaces it: the caller's digest is then the new one's.
        a.seal(first.seq, DIGEST);
        a.publish(1_050, Pose::identity(), PlanRef::NONE);
        assert!(a.check(&chunk(1, &first), 2_000, || unreachable!()).is_ok());
        assert_eq!(a.check(&forged, 2_000, || unreachable!()).map(|_| ()), Err((Fault::Class(FaultClass::ObsDigest), None)));
        // Sealing a forgotten observation changes nothing.
        a.seal(first.seq + OBS_HISTORY as u64, 7);
        assert!(a.check(&chunk(1, &first), 2_000, || unreachable!()).is_ok());
    }

    #[test]
    fn evicted_observations_are_unknown() {
        let mut a = Acceptance::new(ChunkLimits::default(), u64::MAX);
        let first = ObsRecord { seq: a.publish(10, Pose::identity(), PlanRef::NONE), time_ns: 10, pose: Pose::identity(), digest: None, plan: PlanRef::NONE };
        for i in 0..OBS_HISTORY as u64 {
            a.publish(20 + i, Pose::identity(), PlanRef::NONE);
        }
        assert_eq!(a.check(&chunk(1, &first), 1_000, || DIGEST).map(|_| ()), Err((Fault::Class(FaultClass::ObsUnknown), None)));
    }
}
