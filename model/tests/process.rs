//! The policy loop: bad input is counted and never published; the threshold and lockstep
//! triggers; and the `corridor-policy` binary in its own process, whose chunks must equal,
//! field by field, those computed in this process from the same observations.

mod common;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::*;
use corridor::msg::{ActionChunk, Observation, OBS_FLAG_EPISODE_START, OBS_FLAG_REQUEST_CHUNK};
use corridor_ipc::{Channel, Services, Subscriber};
use corridor_model::clock::monotonic_ns;
use corridor_model::{OnnxOptions, OnnxPolicy, Policy, Reason, Runner, RunnerConfig, ScriptedExpert, StepOutcome};
use corridor_tasks::{ChunkConfig, ScriptConfig};

fn services(tag: &str) -> Services {
    Services::builder().prefix(unique_prefix(tag)).open().expect("open services")
}

#[test]
fn nan_observation_is_skipped_and_counted_then_a_good_one_is_answered() {
    let sv = services("nanobs");
    let (obs_tx, obs_rx) = (sv.observation_publisher().expect("pub"), sv.observation_subscriber().expect("sub"));
    let (chunk_tx, chunk_rx) = (sv.chunk_publisher().expect("pub"), sv.chunk_subscriber().expect("sub"));
    let mut runner = Runner::new(ScriptedExpert::new(ChunkConfig::default()), &RunnerConfig::default());
    let mut bad = observation(1, 0);
    bad.ee_pos[2] = f64::NAN;
    obs_tx.send_copy(&bad).expect("send");
    assert_eq!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Idle);
    assert_eq!(runner.counters().bad_observations, 1);
    assert_eq!(runner.counters().chunks_sent, 0);
    assert!(chunk_rx.try_receive().expect("rx").is_none(), "nothing published for a NaN observation");

    obs_tx.send_copy(&observation(2, 0)).expect("send");
    let out = runner.step(&obs_rx, &chunk_tx).expect("step");
    assert_eq!(out, StepOutcome::Sent { seq: 1, obs_seq: 2, reason: Reason::NoChunk });
    let c = chunk_rx.try_receive().expect("rx").expect("a chunk for the good observation");
    assert_eq!((c.seq, c.obs_seq), (1, 2));
    assert!(c.validate(&corridor::ChunkLimits::default()).is_ok());
}

/// A copy of an observation already answered (same seq and digest; its request flag set) is a
/// replay: not answered, counted. Other content under the same seq is answered — it carries its
/// own digest, which the executor refuses unless it published that content.
#[test]
fn a_replayed_observation_is_not_answered_and_is_counted() {
    let sv = services("replay");
    let (obs_tx, obs_rx) = (sv.observation_publisher().expect("pub"), sv.observation_subscriber().expect("sub"));
    let (chunk_tx, chunk_rx) = (sv.chunk_publisher().expect("pub"), sv.chunk_subscriber().expect("sub"));
    let mut runner = Runner::new(ScriptedExpert::new(ChunkConfig::default()), &RunnerConfig::default());
    let mut o = observation(7, 0);
    o.flags = OBS_FLAG_REQUEST_CHUNK;
    obs_tx.send_copy(&o).expect("send");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Sent { obs_seq: 7, .. }));
    let c = chunk_rx.try_receive().expect("rx").expect("a chunk");
    assert_eq!((c.obs_seq, c.obs_time_ns, c.obs_digest), (o.seq, o.time_ns, o.digest()));
    for _ in 0..3 {
        obs_tx.send_copy(&o).expect("send");
        assert_eq!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Idle);
        assert!(runner.answer(&o, &chunk_tx) == StepOutcome::Waiting, "answer() refuses it too");
    }
    assert_eq!(runner.counters().replayed_observations, 6);
    assert!(chunk_rx.try_receive().expect("rx").is_none(), "no chunk for a replay");
    let mut moved = o;
    moved.object[1] += 0.15;
    obs_tx.send_copy(&moved).expect("send");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Sent { obs_seq: 7, .. }));
    let c = chunk_rx.try_receive().expect("rx").expect("a chunk");
    assert_eq!(c.obs_digest, moved.digest());
    assert_ne!(c.obs_digest, o.digest());
    assert_eq!(runner.counters().replayed_observations, 6);
}

#[test]
fn nan_model_output_is_never_published() {
    let dir = make_bundle("nan-runner", &["--kind", "nan"]);
    let policy = OnnxPolicy::load(&dir, &OnnxOptions::default()).expect("load");
    let sv = services("nanmodel");
    let (obs_tx, obs_rx) = (sv.observation_publisher().expect("pub"), sv.observation_subscriber().expect("sub"));
    let (chunk_tx, chunk_rx) = (sv.chunk_publisher().expect("pub"), sv.chunk_subscriber().expect("sub"));
    let mut runner = Runner::new(policy, &RunnerConfig::default());
    for seq in 1..=3 {
        let mut o = observation(seq, 0);
        o.flags = OBS_FLAG_REQUEST_CHUNK;
        obs_tx.send_copy(&o).expect("send");
        let out = runner.step(&obs_rx, &chunk_tx).expect("step");
        assert!(matches!(out, StepOutcome::Dropped { .. }), "{out:?}");
    }
    assert_eq!(runner.counters().infer_non_finite, 3);
    assert_eq!(runner.counters().chunks_sent, 0);
    assert!(chunk_rx.try_receive().expect("rx").is_none(), "a NaN chunk must never reach a subscriber");
}

#[test]
fn invalid_chunk_is_counted_not_sent() {
    // A policy whose steps exceed the validation limit (5 cm/step): 20 cm steps.
    let cfg = ChunkConfig { script: ScriptConfig { max_step: 0.2, fine_step: 0.2, accel: 0.2, ..ScriptConfig::default() }, ..ChunkConfig::default() };
    let sv = services("invalid");
    let (obs_tx, obs_rx) = (sv.observation_publisher().expect("pub"), sv.observation_subscriber().expect("sub"));
    let (chunk_tx, chunk_rx) = (sv.chunk_publisher().expect("pub"), sv.chunk_subscriber().expect("sub"));
    let mut runner = Runner::new(ScriptedExpert::new(cfg), &RunnerConfig::default());
    let mut o = observation(1, 0);
    o.goal = [o.ee_pos[0] + 0.5, o.ee_pos[1], o.ee_pos[2]];
    obs_tx.send_copy(&o).expect("send");
    assert!(matches!(runner.step(&obs_rx, &chunk_tx).expect("step"), StepOutcome::Dropped { .. }));
    assert_eq!(runner.counters().invalid_chunks, 1);
    assert!(chunk_rx.try_receive().expect("rx").is_none());
}

#[test]
fn threshold_and_episode_start_triggers_in_process() {
    let sv = services("trigger");
    let (obs_tx, obs_rx) = (sv.observation_publisher().expect("pub"), sv.observation_subscriber().expect("sub"));
    let chunk_tx = sv.chunk_publisher().expect("pub");
    let mut runner = Runner::new(ScriptedExpert::new(ChunkConfig::default()), &RunnerConfig { threshold: 0.5, ..RunnerConfig::default() });
    let mut sent_for = Vec::new();
    for seq in 1..=80u64 {
        let mut o = observation(seq, 2);
        if seq == 60 {
            o.flags = OBS_FLAG_EPISODE_START;
        }
        obs_tx.send_copy(&o).expect("send");
        if let StepOutcome::Sent { obs_seq, reason, .. } = runner.step(&obs_rx, &chunk_tx).expect("step") {
            sent_for.push((obs_seq, reason));
        }
    }
    // T = 50, threshold 0.5: a new chunk when ≤ 25 steps remain, i.e. 25 observations later.
    assert_eq!(
        sent_for,
        vec![(1, Reason::NoChunk), (26, Reason::Threshold), (51, Reason::Threshold), (60, Reason::EpisodeStart)],
        "chunk triggers"
    );
}

// ---- the binary in its own process ----

struct PolicyProcess {
    child: Child,
    log: std::path::PathBuf,
}

impl PolicyProcess {
    fn spawn(args: &[&str]) -> Self {
        let log = scratch("policy-log").join("stderr.log");
        let file = std::fs::File::create(&log).expect("log file");
        let child = Command::new(env!("CARGO_BIN_EXE_corridor-policy"))
            .args(args)
            .args(["--first-seq", "1"])
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(file)
            .spawn()
            .expect("spawn corridor-policy");
        Self { child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Send `sig` and expect a clean exit (status 0) within 10 s.
    fn stop_with(mut self, sig: libc::c_int) -> String {
        let pid = self.child.id() as libc::pid_t;
        // SAFETY: `pid` is our own child, still unreaped (we hold its `Child`), so it cannot
        // have been recycled for another process; kill(2) has no memory effects.
        let rc = unsafe { libc::kill(pid, sig) };
        assert_eq!(rc, 0, "kill failed");
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match self.child.try_wait().expect("wait") {
                Some(status) => {
                    let log = self.log();
                    assert!(status.success(), "corridor-policy exited with {status} after signal {sig}; log:\n{log}");
                    return log;
                }
                None if Instant::now() > deadline => {
                    let _ = self.child.kill();
                    panic!("corridor-policy did not stop within 10 s of signal {sig}; log:\n{}", self.log());
                }
                None => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    }
}

impl Drop for PolicyProcess {
    fn drop(&mut self) {
        // Only if a test failed before stopping it: never leave the child behind.
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Wait until the child's observation subscriber and chunk publisher are attached.
fn wait_for_policy(sv: &Services, p: &mut PolicyProcess) {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let o = sv.participants(Channel::Observation);
        let c = sv.participants(Channel::Chunk);
        if o.subscribers >= 1 && c.publishers >= 1 {
            return;
        }
        if let Ok(Some(status)) = p.child.try_wait() {
            panic!("corridor-policy exited early ({status}); log:\n{}", p.log());
        }
        assert!(Instant::now() < deadline, "corridor-policy did not connect; log:\n{}", p.log());
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn receive_for(rx: &Subscriber<ActionChunk>, obs_seq: u64, p: &PolicyProcess) -> ActionChunk {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(c) = rx.try_receive().expect("rx") {
            assert_eq!(c.obs_seq, obs_seq, "chunk answers another observation");
            return *c;
        }
        assert!(Instant::now() < deadline, "no chunk for observation {obs_seq}; log:\n{}", p.log());
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// Lockstep exchange with the child; each received chunk must equal `replica`'s chunk for the
/// same observation, field by field (the send time is checked against this host's clock).
fn lockstep_matches_replica<P: Policy>(args: &[&str], prefix: &str, mut replica: P) -> String {
    let sv = Services::builder().prefix(prefix).open().expect("open services");
    let obs_tx = sv.observation_publisher().expect("pub");
    let chunk_rx = sv.chunk_subscriber().expect("sub");
    let mut proc = PolicyProcess::spawn(args);
    wait_for_policy(&sv, &mut proc);
    let mut session = None;
    for seq in 1..=12u64 {
        let mut o: Observation = observation(seq, (seq % 3) as u32);
        o.ee_pos[0] += 0.01 * seq as f64;
        o.flags = OBS_FLAG_REQUEST_CHUNK | if seq == 1 { OBS_FLAG_EPISODE_START } else { 0 };
        let before = monotonic_ns();
        obs_tx.send_copy(&o).expect("send");
        let got = receive_for(&chunk_rx, seq, &proc);
        let after = monotonic_ns();

        let mut want = ActionChunk::zeroed();
        if o.flags & OBS_FLAG_EPISODE_START != 0 {
            replica.reset(); // what the process does at an episode start (the ONNX sampler reseeds its noise)
        }
        replica.infer(&o, &mut want).expect("replica infer");
        want.seq = seq;
        want.answer(&o);
        assert!(got.send_time_ns >= before && got.send_time_ns <= after, "send time {} outside [{before}, {after}]", got.send_time_ns);
        want.send_time_ns = got.send_time_ns;
        // The process draws its own random session id: non-zero, the same on every chunk.
        assert_ne!(got.session, 0, "chunk {seq} carries a session id");
        assert_eq!(got.session, *session.get_or_insert(got.session), "one session per policy run");
        want.session = got.session;
        assert_eq!((got.seq, got.obs_seq, got.obs_time_ns, got.obs_digest), (want.seq, want.obs_seq, want.obs_time_ns, want.obs_digest), "stamps of chunk {seq}");
        assert_eq!((got.t, got.d, got.k, got.step_period_ns, got.flags), (want.t, want.d, want.k, want.step_period_ns, want.flags));
        for tau in 0..corridor::T_MAX {
            for c in 0..corridor::D_MAX {
                assert_eq!(got.actions[tau][c].to_bits(), want.actions[tau][c].to_bits(), "chunk {seq} actions[{tau}][{c}]");
            }
        }
        for k in 0..corridor::K_MAX {
            for c in 0..3 {
                assert_eq!(got.anchors[k][c].to_bits(), want.anchors[k][c].to_bits(), "chunk {seq} anchors[{k}][{c}]");
            }
        }
        assert_eq!(got, want);
        assert!(got.validate(&corridor::ChunkLimits::default()).is_ok());
    }
    assert!(chunk_rx.try_receive().expect("rx").is_none(), "exactly one chunk per request");
    proc.stop_with(libc::SIGTERM)
}

#[test]
fn expert_process_chunks_equal_in_process_ones_and_sigterm_stops_it() {
    let prefix = unique_prefix("proc-expert");
    let log = lockstep_matches_replica(&["--mode", "expert", "--lockstep", "--prefix", &prefix], &prefix, ScriptedExpert::new(ChunkConfig::default()));
    assert!(log.contains("policy stopped"), "clean shutdown logged:\n{log}");
    assert!(log.contains("\"chunks_sent\":12"), "counters at exit:\n{log}");
}

#[test]
fn onnx_process_chunks_equal_in_process_ones() {
    let dir = make_bundle("proc-onnx", &["--kind", "linear"]);
    let prefix = unique_prefix("proc-onnx");
    let dir_s = dir.to_string_lossy().to_string();
    let replica = OnnxPolicy::load(&dir, &OnnxOptions { seed: 5, ..OnnxOptions::default() }).expect("load");
    let log = lockstep_matches_replica(&["--mode", "onnx", "--bundle", &dir_s, "--seed", "5", "--lockstep", "--prefix", &prefix], &prefix, replica);
    assert!(log.contains("policy stopped"), "{log}");
}

#[test]
fn threshold_trigger_across_processes_and_sigint_stops_it() {
    let prefix = unique_prefix("proc-threshold");
    let sv = Services::builder().prefix(&prefix).open().expect("open services");
    let obs_tx = sv.observation_publisher().expect("pub");
    let chunk_rx = sv.chunk_subscriber().expect("sub");
    let mut proc = PolicyProcess::spawn(&["--mode", "expert", "--threshold", "0.5", "--prefix", &prefix, "--poll-us", "200"]);
    wait_for_policy(&sv, &mut proc);
    let mut answered = Vec::new();
    for seq in 1..=60u64 {
        obs_tx.send_copy(&observation(seq, 0)).expect("send");
        // Give the policy time to see each observation on its own (it may still merge two
        // if it is descheduled; the assertions allow for that).
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(4) {
            while let Some(c) = chunk_rx.try_receive().expect("rx") {
                answered.push(c.obs_seq);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(200) {
        while let Some(c) = chunk_rx.try_receive().expect("rx") {
            answered.push(c.obs_seq);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(answered.len(), 3, "chunks for observations {answered:?}; log:\n{}", proc.log());
    assert_eq!(answered[0], 1, "cold start answers the first observation");
    assert!((26..=28).contains(&answered[1]), "second chunk at ≤ 25 remaining steps: {answered:?}");
    assert!((answered[1] + 25..=answered[1] + 27).contains(&answered[2]), "third chunk 25 steps later: {answered:?}");
    let log = proc.stop_with(libc::SIGINT);
    assert!(log.contains("policy stopped"), "{log}");
}

#[test]
fn binary_reports_one_line_errors_and_nonzero_exit() {
    let out = Command::new(env!("CARGO_BIN_EXE_corridor-policy")).args(["--mode", "onnx", "--bundle", "/nonexistent/bundle"]).output().expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err.lines().last().unwrap_or_default();
    assert!(line.starts_with("corridor-policy: error:") && line.contains("/nonexistent/bundle"), "{err}");
    let help = Command::new(env!("CARGO_BIN_EXE_corridor-policy")).arg("--help").output().expect("run");
    assert!(help.status.success());
    let h = String::from_utf8_lossy(&help.stdout);
    for word in ["--mode", "--bundle", "--threshold", "--lockstep", "--prefix", "bench", "SIGTERM"] {
        assert!(h.contains(word), "--help mentions {word}:\n{h}");
    }
}
