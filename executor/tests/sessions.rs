//! Chunk sequence numbers are scoped to the policy's session (`ActionChunk::session`), through
//! the executor's own API (`Executor::offer_chunk`): a chunk with `seq = u64::MAX` from another
//! session cannot lock the legitimate policy out, a restarted policy (new session, numbering
//! from 1) is taken at once, and within a session duplicates and regressions are refused as
//! before — which is why a rogue that learns the session id is kept out by the single chunk
//! publisher (corridor-ipc), not by this rule.
mod common;

use common::*;
use corridor::msg::OBS_FLAG_REQUEST_CHUNK;
use corridor_arm::KinematicArm;
use corridor_executor::{ExecutorConfig, Fault, State};
use corridor::FaultClass;

const LEGIT: u64 = 0x5eed_0001;
const ROGUE: u64 = 0xbad_0002;

/// Run `ticks`, answering each chunk request (after the sim's latency) like a policy of
/// `session` whose next chunk is numbered `*seq`.
fn serve(s: &mut Sim<KinematicArm>, session: u64, seq: &mut u64, ticks: usize) {
    s.policy_vel = None;
    let mut answered = s.ex.observation().seq;
    for _ in 0..ticks {
        s.step();
        let obs = *s.ex.observation();
        if obs.seq != answered && obs.flags & OBS_FLAG_REQUEST_CHUNK != 0 && s.inbox.is_empty() {
            answered = obs.seq;
            let mut c = line_chunk(&obs, *seq, [0.05, 0.0, 0.0]);
            c.session = session;
            *seq += 1;
            s.inbox.push((s.now + s.latency_ns, c));
        }
    }
}

/// A valid chunk for the newest observation, from `session` with sequence number `seq`.
fn chunk_now(s: &Sim<KinematicArm>, session: u64, seq: u64) -> corridor::ActionChunk {
    let mut c = line_chunk(s.ex.observation(), seq, [0.0, 0.05, 0.0]);
    c.session = session;
    c
}

#[test]
fn a_max_seq_chunk_from_another_session_cannot_lock_the_policy_out() {
    let mut s = mock_sim(ExecutorConfig::default());
    let mut seq = 1;
    serve(&mut s, LEGIT, &mut seq, 2000);
    assert_eq!(s.ex.state(), State::Nominal);
    let before = s.ex.chunks_accepted();

    // The rogue's chunk is valid, so it is taken (keeping it off the chunk service is the
    // single-publisher rule's job) — but its sequence number belongs to its own session.
    assert_eq!(s.ex.offer_chunk(&chunk_now(&s, ROGUE, u64::MAX), s.now), Ok(()));

    serve(&mut s, LEGIT, &mut seq, 5000);
    // Deliver what is still in flight (the last answer may be), asking for nothing new.
    s.run(100);
    assert!(s.rejected.is_empty(), "the legitimate policy's chunks after the rogue one: {:?}", s.rejected);
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::SeqRegression)), 0);
    assert!(s.ex.chunks_accepted() >= before + 1 + 3, "accepted {} → {}", before, s.ex.chunks_accepted());
    assert_eq!(s.ex.state(), State::Nominal);
    assert_eq!(s.ex.current_chunk(), Some(seq - 1), "executing the legitimate policy's newest chunk");
    // What the rogue chunk did lock: its own session only.
    assert_eq!(s.ex.offer_chunk(&chunk_now(&s, ROGUE, 7), s.now), Err(Fault::Class(FaultClass::SeqRegression)));
}

#[test]
fn a_restarted_policy_is_taken_at_once_without_waiting_for_staleness() {
    let mut s = mock_sim(ExecutorConfig::default());
    // A policy numbering from its monotonic clock, far above what its successor starts at.
    let mut seq = 5_000_000_000_000;
    serve(&mut s, LEGIT, &mut seq, 2000);
    assert_eq!(s.ex.state(), State::Nominal);
    // It dies; its successor (a new session, numbering from 1) answers the very next request,
    // well before the stale-chunk fallback would forget the sequence.
    let mut seq2 = 1;
    serve(&mut s, LEGIT + 1, &mut seq2, 5000);
    assert!(s.rejected.is_empty(), "{:?}", s.rejected);
    assert_eq!(s.ex.fault_count(Fault::Class(FaultClass::StaleChunk)), 0, "no fallback was needed");
    assert!(seq2 > 3, "the successor's chunks were taken: up to {}", seq2 - 1);
    assert_eq!(s.ex.current_chunk(), Some(seq2 - 1));
    assert_eq!(s.ex.state(), State::Nominal);
}

#[test]
fn within_a_session_a_max_seq_chunk_still_locks_until_the_next_episode() {
    // Not a protection, a limit: a rogue that learned the policy's session id (any reader of
    // the chunk service can) and could publish would lock it out — hence one publisher only.
    let mut s = mock_sim(ExecutorConfig::default());
    let mut seq = 1;
    serve(&mut s, LEGIT, &mut seq, 2000);
    assert_eq!(s.ex.offer_chunk(&chunk_now(&s, LEGIT, u64::MAX), s.now), Ok(()));
    assert_eq!(s.ex.offer_chunk(&chunk_now(&s, LEGIT, seq), s.now), Err(Fault::Class(FaultClass::SeqRegression)));
    assert_eq!(s.ex.offer_chunk(&chunk_now(&s, LEGIT, u64::MAX), s.now), Err(Fault::Class(FaultClass::SeqDuplicate)));
    // A new episode forgets every session's sequence.
    s.ex.restart(s.now);
    s.run(5);
    assert_eq!(s.ex.offer_chunk(&chunk_now(&s, LEGIT, seq), s.now), Ok(()));
}
