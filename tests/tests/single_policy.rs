//! One commanding publisher per arm, against the real processes (`corridor-executor` on the
//! mock plant, `corridor-policy --mode expert`): a second policy is refused at start with a
//! clear error while the first keeps the arm Nominal; neither can this test process publish
//! (a rogue with `seq = u64::MAX` never gets on the chunk service), though it can read it; and
//! a SIGKILLed policy's successor takes over within a bounded time, with its own session, and
//! the arm resumes Nominal without a single chunk refused by sequence number.
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use corridor::ActionChunk;
use corridor_ipc::{Channel, IpcError, CHUNK_TAKEOVER_TIMEOUT};
use corridor_tests::{fault, nonzero_faults, spawn_executor, spawn_policy, state, test_dir, unique_prefix, wait_for, workspace_bin, Proc, Watch};

const BOUND: Duration = Duration::from_secs(20);
/// As tests/faults.rs: a dead policy noticed quickly, no latching.
const FAST_CONFIG: &str = "stale_after_ms = 300.0\n[fallback]\nlatch_after = 100000\n";

fn write_config(dir: &std::path::Path) -> std::path::PathBuf {
    let p = dir.join("executor.toml");
    std::fs::write(&p, FAST_CONFIG).expect("write config");
    p
}

/// The next chunk on `rx` (bounded wait).
fn next_chunk(rx: &corridor_ipc::Subscriber<ActionChunk>, what: &str) -> ActionChunk {
    wait_for(BOUND, what, || rx.try_receive().ok().flatten().map(|c| *c)).unwrap_or_else(|e| panic!("{e}"))
}

fn seq_faults(t: &corridor::Telemetry) -> (u64, u64) {
    (t.faults[fault::SEQ_REGRESSION], t.faults[fault::SEQ_DUPLICATE])
}

#[test]
fn a_second_policy_is_refused_at_start_while_the_first_commands_the_arm() {
    let prefix = unique_prefix("twopol");
    let dir = test_dir(&prefix);
    let cfg = write_config(&dir);
    let mut watch = Watch::new(&prefix, "single-policy-watch");
    // A passive reader of the chunk stream (what `corridor run`'s recorder is).
    let recorder = watch.services.chunk_subscriber().expect("a reader still connects");
    let mut ex = spawn_executor(&prefix, &cfg, &dir, "executor", None);
    let mut first = spawn_policy(&prefix, &dir, "policy-1");
    let t = watch.until(BOUND, "nominal with the first policy", |t| t.state == state::NOMINAL && t.chunks_accepted >= 3).expect("running");
    let base = t.chunks_accepted;
    let session = next_chunk(&recorder, "a chunk seen by the reader").session;
    assert_ne!(session, 0, "the policy stamps its session");

    // The second policy: refused within its take-over timeout, one clear line, non-zero exit.
    let t0 = Instant::now();
    let mut second = Proc::spawn(
        "policy-2",
        Command::new(workspace_bin("corridor-policy")).args(["--mode", "expert", "--prefix", &prefix, "--threshold", "1.0"]).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::piped()),
    );
    let err = second.take_stderr().expect("stderr");
    let reader = std::thread::spawn(move || std::io::read_to_string(err).unwrap_or_default());
    let st = second.wait_timeout(BOUND).expect("the second policy exits");
    let took = t0.elapsed();
    let err = reader.join().unwrap_or_default();
    assert!(!st.success(), "refused: {st:?}\n{err}");
    let line = err.lines().last().unwrap_or_default();
    let want = format!("corridor-policy: error: another policy is already publishing chunks on {prefix}/chunk (held by pid {})", first.pid());
    assert!(line.starts_with(&want), "one clear line naming the service and the holder:\n{err}");
    eprintln!("second policy refused after {took:?}: {line}");
    assert!(took < CHUNK_TAKEOVER_TIMEOUT + Duration::from_secs(10), "{took:?}");

    // Nor can this process publish: a rogue chunk with seq = u64::MAX never reaches the arm.
    match watch.services.chunk_publisher() {
        Err(IpcError::ChunkPublisherTaken { .. }) => {}
        other => panic!("a rogue publisher must be refused while the policy lives: {other:?}"),
    }

    // The first policy kept commanding: more chunks taken, none refused, same session.
    let t = watch.until(BOUND, "the first policy still commands", |t| t.state == state::NOMINAL && t.chunks_accepted >= base + 3).expect("still running");
    assert_eq!(seq_faults(&t), (0, 0), "faults {:?}", nonzero_faults(&t));
    while recorder.try_receive().ok().flatten().is_some() {}
    assert_eq!(next_chunk(&recorder, "a later chunk").session, session, "still the first policy's chunks");
    assert_eq!(watch.services.participants(Channel::Chunk).publishers, 1);
    assert!(first.try_wait().is_none(), "the first policy is unaffected");

    first.terminate(BOUND).expect("policy stops");
    ex.terminate(BOUND).expect("executor stops");
}

#[test]
fn a_sigkilled_policys_successor_takes_over_and_the_arm_resumes_nominal() {
    let prefix = unique_prefix("takeover");
    let dir = test_dir(&prefix);
    let cfg = write_config(&dir);
    let mut watch = Watch::new(&prefix, "single-policy-watch");
    let chunks = watch.services.chunk_subscriber().expect("reader");
    let mut ex = spawn_executor(&prefix, &cfg, &dir, "executor", None);
    let mut policy = spawn_policy(&prefix, &dir, "policy-0");
    watch.until(BOUND, "nominal", |t| t.state == state::NOMINAL && t.chunks_accepted >= 3).expect("running");
    let mut sessions = vec![next_chunk(&chunks, "a chunk of policy 0").session];
    let mut worst = Duration::ZERO;
    for round in 1..=3 {
        let base = watch.last.map(|t| t.chunks_accepted).unwrap_or(0);
        policy.signal(libc::SIGKILL);
        policy.wait_timeout(BOUND).expect("reaped");
        // The dead policy's publisher stays registered until its node is cleaned up; the
        // successor does that itself.
        let t0 = Instant::now();
        policy = spawn_policy(&prefix, &dir, &format!("policy-{round}"));
        let t = watch
            .until(BOUND, &format!("round {round}: nominal with the successor's chunks"), |t| t.state == state::NOMINAL && t.chunks_accepted >= base + 3)
            .unwrap_or_else(|e| panic!("round {round}: {e}"));
        let took = t0.elapsed();
        worst = worst.max(took);
        eprintln!("round {round}: nominal again {took:?} after the successor started; faults {:?}", nonzero_faults(&t));
        assert!(policy.try_wait().is_none(), "round {round}: the successor runs (it was not refused)");
        // Its own session; its chunks (numbered from its own clock) never refused by sequence.
        while chunks.try_receive().ok().flatten().is_some() {}
        let s = next_chunk(&chunks, "a chunk of the successor").session;
        assert!(s != 0 && !sessions.contains(&s), "round {round}: a new session {s:x}, not one of {sessions:x?}");
        sessions.push(s);
        assert_eq!(seq_faults(&t), (0, 0), "round {round}: faults {:?}", nonzero_faults(&t));
    }
    eprintln!("worst take-over to nominal: {worst:?}");
    assert!(worst < Duration::from_secs(15), "bounded take-over: {worst:?}");
    policy.terminate(BOUND).expect("policy stops");
    ex.terminate(BOUND).expect("executor stops");
}
