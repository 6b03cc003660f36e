//! The policy process loop: receive observations, decide, infer into a loaned chunk, validate,
//! stamp, send. Counts every observation skipped and every chunk not sent.

use std::num::NonZeroU64;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use corridor::msg::{ActionChunk, ChunkError, ChunkLimits, FrameError, FrameSpec, ImageFrame, Observation, Telemetry, OBS_FLAG_EPISODE_START, OBS_FLAG_SIM_CLOCK};
use corridor_ipc::{IpcError, PublishError, Publisher, Subscriber, WakeListener};
use serde::Serialize;

use crate::chunking::Chunking;
use crate::clock::monotonic_ns;
use crate::feedback::Feedback;
use crate::latency::{Delays, Latency};
use crate::policy::{InferError, Policy};
use crate::trigger::{Reason, Trigger};

/// Runner settings.
#[derive(Clone, Debug)]
pub struct RunnerConfig {
    /// Infer when at most `threshold × T` steps of the last chunk remain (0..=1).
    pub threshold: f64,
    /// Only infer on request / episode start / cold start.
    pub lockstep_only: bool,
    /// Bounds every chunk must pass before it is sent.
    pub limits: ChunkLimits,
    /// Sequence number of the first chunk. The process uses the monotonic clock (ns), so a
    /// restarted policy numbers above anything its predecessor sent (the executor refuses
    /// regressions); 1 makes runs comparable in tests.
    pub first_seq: u64,
    /// The session id stamped on every chunk (`ActionChunk::session`). `None` (default): a
    /// random one drawn from the OS when the runner is made, so each policy run has its own —
    /// the executor scopes sequence numbers to it, so a restarted policy is taken at once and
    /// no earlier chunk can lock it out.
    pub session: Option<NonZeroU64>,
    /// Inference latency to simulate (an evaluation condition; default none).
    pub latency: Latency,
    /// What a chunk does about the plan that runs while it is computed.
    pub chunking: Chunking,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self { threshold: 0.5, lockstep_only: false, limits: ChunkLimits::default(), first_seq: 1, session: None, latency: Latency::default(), chunking: Chunking::Drop }
    }
}

/// What happened, counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Observations received.
    pub observations: u64,
    /// Observations skipped because they failed `Observation::validate` (NaN, joint count).
    pub bad_observations: u64,
    /// Valid observations superseded by a newer one before a decision.
    pub superseded_observations: u64,
    /// Chunks sent.
    pub chunks_sent: u64,
    /// Chunks sent that reached no subscriber.
    pub chunks_unheard: u64,
    /// Inferences refused by the policy because of the observation.
    pub infer_bad_observation: u64,
    /// Inferences whose model output was non-finite (chunk not sent).
    pub infer_non_finite: u64,
    /// Inferences that failed in ONNX Runtime or anchor selection.
    pub infer_failed: u64,
    /// Chunks computed but refused by `ActionChunk::validate` (not sent).
    pub invalid_chunks: u64,
    /// Loan/send failures.
    pub ipc_errors: u64,
    /// Chunks not computed because no usable frame arrived in time (a vision policy: the
    /// frames were stale, of another episode, or missing).
    pub frames_missing: u64,
    /// Frames refused because they are not the policy's cameras or resolution.
    pub frames_wrong_cameras: u64,
    /// Observations not answered because one with the same `seq` and digest was answered
    /// already (a replay: the executor publishes each observation once).
    pub replayed_observations: u64,
    /// Chunks sent with a frozen prefix (real-time chunking), and the steps frozen in all.
    pub chunks_frozen: u64,
    /// Steps frozen in all.
    pub frozen_steps: u64,
    /// Chunks sent averaged with the plan in force (aggregation).
    pub chunks_aggregated: u64,
    /// The largest simulated inference latency applied (ms, 0: none).
    pub latency_ms_max: u64,
}

/// Observations answered that a [`Runner`] remembers, to refuse replays of them.
pub const ANSWERED_KEPT: usize = 16;

/// A vision policy's frames: the image subscriber and the newest frame received, copied out of
/// shared memory so that the sample goes back to the camera at once (sized at start-up).
#[derive(Debug)]
pub struct FrameGate {
    sub: Subscriber<ImageFrame>,
    newest: Box<ImageFrame>,
    have: bool,
    wait: Duration,
    own_only: bool,
}

impl FrameGate {
    /// Frames from `sub`. `wait`: how long an inference waits for a usable frame. `own_only`
    /// (lockstep): use only the frame of the observation itself, whatever the bundle's age
    /// bound (simulated time stands still until the chunk arrives, so it always comes).
    pub fn new(sub: Subscriber<ImageFrame>, wait: Duration, own_only: bool) -> Self {
        Self { sub, newest: Box::new(ImageFrame::zeroed()), have: false, wait, own_only }
    }

    fn pull(&mut self) -> Result<(), IpcError> {
        while let Some(f) = self.sub.try_receive()? {
            *self.newest = *f;
            self.have = true;
        }
        Ok(())
    }

    /// The newest frame usable for `obs`, waiting up to the gate's bound for one.
    fn frame_for(&mut self, obs: &Observation, spec: &FrameSpec) -> Result<&ImageFrame, FrameError> {
        let spec = if self.own_only { FrameSpec { max_age_ns: 0, ..*spec } } else { *spec };
        let deadline = Instant::now() + self.wait;
        loop {
            // A receive error is a broken connection: no frame, like a timeout.
            let pulled = self.pull().is_ok();
            let verdict = if self.have { self.newest.check_for(obs, &spec) } else { Err(FrameError::NoFrame) };
            match verdict {
                Ok(()) => return Ok(&self.newest),
                Err(e @ (FrameError::WrongCameras { .. } | FrameError::BadShape { .. } | FrameError::FromTheFuture)) => return Err(e),
                Err(e) if !pulled || Instant::now() >= deadline => return Err(e),
                Err(_) => std::thread::sleep(Duration::from_micros(100)),
            }
        }
    }
}

/// The longest an idle policy blocks on the observation wake-up before it polls anyway: bounds
/// how late it sees an observation whose publisher notifies nobody (a stand-in for the
/// executor) and how late it reads its stop flag after a signal that did not interrupt the wait.
pub const WAKE_TIMEOUT: Duration = Duration::from_millis(10);

/// How the loop waits while no observation is pending: blocked on the executor's wake-up
/// (`{prefix}/wake`, [`corridor_ipc::wake`]) when it has a listener, else sleeping between polls.
#[derive(Debug)]
pub struct Idle {
    wake: Option<WakeListener>,
    timeout: Duration,
    poll: Duration,
}

impl Idle {
    /// Block on `wake` for at most `timeout`; without a listener (or when waiting fails), sleep
    /// `poll` instead.
    pub fn new(wake: Option<WakeListener>, timeout: Duration, poll: Duration) -> Self {
        Self { wake, timeout, poll }
    }

    /// Sleep `poll` between polls (no wake-up).
    pub fn polling(poll: Duration) -> Self {
        Self::new(None, Duration::ZERO, poll)
    }

    /// Whether the loop blocks on the wake-up.
    pub fn wakes(&self) -> bool {
        self.wake.is_some()
    }

    /// Wait until an observation may be pending.
    pub fn wait(&self) {
        match &self.wake {
            Some(w) => {
                if w.wait(self.timeout).is_err() {
                    std::thread::sleep(self.poll);
                }
            }
            None => std::thread::sleep(self.poll),
        }
    }
}

/// Outcome of one [`Runner::step`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepOutcome {
    /// No new valid observation.
    Idle,
    /// Observations consumed, no chunk due.
    Waiting,
    /// A chunk was sent.
    Sent {
        /// Its seq.
        seq: u64,
        /// The observation it answers.
        obs_seq: u64,
        /// Why it was computed.
        reason: Reason,
    },
    /// A chunk was due but not sent (see the counters).
    Dropped {
        /// Why it was due.
        reason: Reason,
    },
}

/// Why a vision policy's frame was not used.
#[derive(Debug, thiserror::Error)]
enum FrameRefusal {
    #[error("{0}")]
    Frame(FrameError),
    #[error("{0}")]
    Policy(InferError),
}

enum Refusal {
    Infer(InferError),
    Invalid(ChunkError),
}

/// The policy loop around a [`Policy`].
#[derive(Debug)]
pub struct Runner<P: Policy> {
    policy: P,
    trigger: Trigger,
    limits: ChunkLimits,
    seq: u64,
    session: u64,
    pending_flags: u32,
    counters: Counters,
    frames: Option<FrameGate>,
    /// `(seq, digest)` of the last [`ANSWERED_KEPT`] observations answered (ring).
    answered: [Option<(u64, u64)>; ANSWERED_KEPT],
    answered_next: usize,
    chunking: Chunking,
    delays: Delays,
    /// When the observation being answered was received (wall clock), for a simulated latency.
    received: Instant,
    telemetry: Option<Subscriber<Telemetry>>,
    feedback: Feedback,
}

impl<P: Policy> Runner<P> {
    /// Feed a vision policy its frames from `gate` (needed when [`Policy::image_spec`] is
    /// `Some`; without it every inference of such a policy is dropped as `frames_missing`).
    pub fn with_frames(mut self, gate: FrameGate) -> Self {
        self.frames = Some(gate);
        self
    }

    /// Wrap `policy`.
    pub fn new(policy: P, cfg: &RunnerConfig) -> Self {
        let t = policy.shape().t;
        // rand's thread RNG is seeded from the OS: two runs (two processes) draw independent
        // ids; a collision has probability ~2⁻⁶⁴.
        let session = cfg.session.unwrap_or_else(rand::random::<NonZeroU64>).get();
        Self {
            policy,
            trigger: Trigger::new(t, cfg.threshold, cfg.lockstep_only),
            limits: cfg.limits,
            seq: cfg.first_seq.saturating_sub(1),
            session,
            pending_flags: 0,
            counters: Counters::default(),
            frames: None,
            answered: [None; ANSWERED_KEPT],
            answered_next: 0,
            chunking: cfg.chunking,
            delays: Delays::new(cfg.latency),
            received: Instant::now(),
            telemetry: None,
            feedback: Feedback::default(),
        }
    }

    /// Read the executor's telemetry from `sub` on every step: its state changes and the
    /// fault counters that rise are logged and counted ([`Runner::feedback`]).
    pub fn with_feedback(mut self, sub: Subscriber<Telemetry>) -> Self {
        self.telemetry = Some(sub);
        self
    }

    /// What the executor said back so far.
    pub fn feedback(&self) -> &Feedback {
        &self.feedback
    }

    fn read_telemetry(&mut self) {
        let Some(sub) = self.telemetry.as_ref() else { return };
        // A receive error is a broken connection: no feedback, the policy runs on.
        while let Ok(Some(t)) = sub.try_receive() {
            let rec: Telemetry = *t;
            drop(t);
            self.feedback.telemetry(&rec);
        }
    }

    /// Whether the observation `seq` with content `digest` was answered already. The executor
    /// publishes each observation once, so a second copy is another process's replay: answering
    /// it again (its request flag set, say) would let that process make the policy command from
    /// a state the arm has left.
    fn replayed(&self, seq: u64, digest: u64) -> bool {
        self.answered.contains(&Some((seq, digest)))
    }

    /// The session id stamped on every chunk (never 0).
    pub fn session(&self) -> u64 {
        self.session
    }

    /// The counters so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The policy.
    pub fn policy(&self) -> &P {
        &self.policy
    }

    /// The policy, mutably.
    pub fn policy_mut(&mut self) -> &mut P {
        &mut self.policy
    }

    /// Consume every pending observation, then, if a chunk is due for the newest valid one,
    /// compute it in a loaned sample and send it. Never blocks.
    pub fn step(&mut self, observations: &Subscriber<Observation>, chunks: &Publisher<ActionChunk>) -> Result<StepOutcome, IpcError> {
        self.read_telemetry();
        let mut latest: Option<Observation> = None;
        while let Some(sample) = observations.try_receive()? {
            self.counters.observations += 1;
            let obs: Observation = *sample;
            drop(sample);
            if let Err(e) = obs.validate() {
                self.counters.bad_observations += 1;
                tracing::warn!(seq = obs.seq, error = %e, "observation skipped");
                continue;
            }
            if self.replayed(obs.seq, obs.digest()) {
                self.counters.replayed_observations += 1;
                tracing::warn!(seq = obs.seq, "observation already answered: a replay, skipped");
                continue;
            }
            // Only an episode start carries over to the newest observation: a request is for
            // the observation that made it, and one superseded while the policy computed is
            // answered by answering the newest (asking again would re-plan back to back).
            self.pending_flags |= obs.flags & OBS_FLAG_EPISODE_START;
            self.feedback.observation(&obs);
            if latest.replace(obs).is_some() {
                self.counters.superseded_observations += 1;
            }
        }
        let Some(obs) = latest else {
            return Ok(StepOutcome::Idle);
        };
        self.received = Instant::now();
        Ok(self.answer(&obs, chunks))
    }

    /// Decide for `obs` (with the flags accumulated so far) and send a chunk if one is due.
    pub fn answer(&mut self, obs: &Observation, chunks: &Publisher<ActionChunk>) -> StepOutcome {
        let digest = obs.digest();
        if self.replayed(obs.seq, digest) {
            self.counters.replayed_observations += 1;
            tracing::warn!(seq = obs.seq, "observation already answered: a replay, not answered");
            return StepOutcome::Waiting;
        }
        let flags = self.pending_flags | obs.flags;
        let Some(reason) = self.trigger.decide(obs.seq, flags) else {
            return StepOutcome::Waiting;
        };
        self.pending_flags = 0;
        if flags & OBS_FLAG_EPISODE_START != 0 {
            self.policy.reset();
            self.trigger.reset();
        }
        if let Some(spec) = self.policy.image_spec() {
            let frame = match self.frames.as_mut() {
                Some(g) => g.frame_for(obs, &spec),
                None => Err(FrameError::NoFrame),
            };
            let fed = match frame {
                Ok(f) => self.policy.set_image(f).map_err(FrameRefusal::Policy),
                Err(e) => {
                    if matches!(e, FrameError::WrongCameras { .. } | FrameError::BadShape { .. }) {
                        self.counters.frames_wrong_cameras += 1;
                    }
                    Err(FrameRefusal::Frame(e))
                }
            };
            if let Err(e) = fed {
                self.counters.frames_missing += 1;
                tracing::warn!(obs_seq = obs.seq, error = %e, "no usable frame: chunk not computed");
                return StepOutcome::Dropped { reason };
            }
        }
        let seq = self.seq + 1;
        let delay_ns = self.delays.draw_ns();
        let (policy, limits, session, chunking, received) = (&mut self.policy, &self.limits, self.session, self.chunking, self.received);
        let mut frozen = 0u32;
        let result = chunks.publish_with(|c: &mut ActionChunk| {
            policy.infer(obs, c).map_err(Refusal::Infer)?;
            match chunking {
                Chunking::Drop => {}
                Chunking::Aggregate { old_weight } => crate::chunking::aggregate(c, obs, old_weight),
                Chunking::Rtc(g) => crate::chunking::freeze_with_catch_up(c, obs, crate::chunking::frozen_steps(obs, c.t as usize), g.catch_up),
            }
            c.seq = seq;
            c.session = session;
            c.answer(obs);
            c.validate(limits).map_err(Refusal::Invalid)?;
            if obs.flags & OBS_FLAG_SIM_CLOCK != 0 {
                // Simulated time: the answer is ready `delay` after the observation, in its clock.
                c.send_time_ns = obs.time_ns.saturating_add(delay_ns);
            } else {
                // The wall clock: a model this slow would answer only now.
                let ready = received + Duration::from_nanos(delay_ns);
                let now = Instant::now();
                if ready > now {
                    std::thread::sleep(ready - now);
                }
                // Last: the send time is as close to the send as the API allows.
                c.send_time_ns = monotonic_ns();
            }
            frozen = c.frozen;
            Ok(())
        });
        match result {
            Ok(reached) => {
                self.seq = seq;
                self.counters.latency_ms_max = self.counters.latency_ms_max.max(delay_ns / 1_000_000);
                if frozen > 0 {
                    self.counters.chunks_frozen += 1;
                    self.counters.frozen_steps += u64::from(frozen);
                }
                if matches!(self.chunking, Chunking::Aggregate { .. }) && obs.plan_steps > 0 {
                    self.counters.chunks_aggregated += 1;
                }
                self.trigger.sent(obs.seq);
                self.counters.chunks_sent += 1;
                self.answered[self.answered_next] = Some((obs.seq, digest));
                self.answered_next = (self.answered_next + 1) % ANSWERED_KEPT;
                if reached == 0 {
                    self.counters.chunks_unheard += 1;
                }
                tracing::debug!(seq, obs_seq = obs.seq, ?reason, reached, "chunk sent");
                StepOutcome::Sent { seq, obs_seq: obs.seq, reason }
            }
            Err(PublishError::Rejected(Refusal::Infer(e))) => {
                match e {
                    InferError::Observation(_) => self.counters.infer_bad_observation += 1,
                    InferError::NonFiniteOutput { .. } => self.counters.infer_non_finite += 1,
                    InferError::Runtime(_) | InferError::Anchors(_) => self.counters.infer_failed += 1,
                }
                tracing::warn!(obs_seq = obs.seq, error = %e, "chunk not sent");
                StepOutcome::Dropped { reason }
            }
            Err(PublishError::Rejected(Refusal::Invalid(e))) => {
                self.counters.invalid_chunks += 1;
                tracing::warn!(obs_seq = obs.seq, error = %e, "chunk failed validation, not sent");
                StepOutcome::Dropped { reason }
            }
            Err(PublishError::Ipc(e)) => {
                self.counters.ipc_errors += 1;
                tracing::warn!(obs_seq = obs.seq, error = %e, "chunk not sent");
                StepOutcome::Dropped { reason }
            }
        }
    }

    /// Run until `stop` is set: [`Runner::step`], waiting on `idle` when no chunk went out.
    pub fn run(&mut self, observations: &Subscriber<Observation>, chunks: &Publisher<ActionChunk>, stop: &AtomicBool, idle: &Idle) -> Result<(), IpcError> {
        let mut last_report = Instant::now();
        tracing::info!(session = format_args!("{:016x}", self.session), first_seq = self.seq + 1, "policy session");
        while !stop.load(Ordering::Relaxed) {
            match self.step(observations, chunks)? {
                StepOutcome::Idle | StepOutcome::Waiting => idle.wait(),
                StepOutcome::Sent { .. } | StepOutcome::Dropped { .. } => {}
            }
            if last_report.elapsed() >= Duration::from_secs(10) {
                last_report = Instant::now();
                tracing::info!(counters = ?self.counters, "policy running");
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ScriptedExpert;
    use corridor_tasks::ChunkConfig;

    #[test]
    fn each_runner_draws_its_own_nonzero_session_unless_given_one() {
        let make = |session| Runner::new(ScriptedExpert::new(ChunkConfig::default()), &RunnerConfig { session, ..RunnerConfig::default() });
        let (a, b) = (make(None), make(None));
        assert!(a.session() != 0 && b.session() != 0, "{:x} {:x}", a.session(), b.session());
        assert_ne!(a.session(), b.session(), "two runs, two sessions");
        assert_eq!(make(NonZeroU64::new(42)).session(), 42, "a given id is kept (reproducible tests)");
    }
}
