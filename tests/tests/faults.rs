//! Fault injection against the real processes: `corridor-executor` (kinematic mock plant, wall
//! clock) and `corridor-policy --mode expert`, watched from outside through the executor's
//! Telemetry and Observation services. Each test uses its own service prefix and is bounded in
//! time (`BOUND` per wait; the whole test well under a minute).
//!
//! Binaries: `target/debug` (built by `cargo test --workspace` / `make test`) or
//! `target/release`; missing binaries fail the test with the build command.
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use corridor::msg::layout;
use corridor::{ActionChunk, ChunkLimits, CorridorMonitor, MonitorConfig, Observation, Telemetry, D_MAX, K_MAX, T_MAX};
use corridor_tests::{dev_shm_entries, fault, nonzero_faults, shm_files_mapped_by, spawn_executor, spawn_policy, state, test_dir, unique_prefix, Proc, Watch, PANDA_QD_MAX};
use rand::{Rng, RngCore, SeedableRng};

const BOUND: Duration = Duration::from_secs(20);
/// Panda joint acceleration limits (rad/s²), `corridor_arm::ArmLimits::panda`.
const PANDA_QDD_MAX: [f64; 7] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];

/// A short staleness limit so a dead policy is noticed quickly; no latching, so 20 faults in
/// a row each stop-hold-resume (latching is tested in-process by executor/tests/fallback.rs).
const FAST_CONFIG: &str = "stale_after_ms = 300.0\n[fallback]\nlatch_after = 100000\n";

fn write_config(dir: &std::path::Path, text: &str) -> PathBuf {
    let p = dir.join("executor.toml");
    std::fs::write(&p, text).expect("write config");
    p
}

/// Observations between two executor times: every joint velocity within the Panda's limits,
/// and the mean acceleration over each observation interval within the acceleration limits
/// (a necessary condition of the peak limit). Returns the largest |qd|.
fn check_motion_limits(obs: &[Observation], from_ns: u64) -> f64 {
    let mut peak: f64 = 0.0;
    let obs: Vec<&Observation> = obs.iter().filter(|o| o.time_ns >= from_ns).collect();
    for o in &obs {
        for j in 0..7 {
            assert!(o.qd[j].abs() <= PANDA_QD_MAX[j] * (1.0 + 1e-6), "joint {j} velocity {} beyond the limit {} (obs {})", o.qd[j], PANDA_QD_MAX[j], o.seq);
            peak = peak.max(o.qd[j].abs());
        }
    }
    for w in obs.windows(2) {
        let dt = (w[1].time_ns.saturating_sub(w[0].time_ns)) as f64 * 1e-9;
        if dt <= 0.0 || w[1].episode != w[0].episode {
            continue;
        }
        for j in 0..7 {
            let a = (w[1].qd[j] - w[0].qd[j]).abs() / dt;
            assert!(a <= PANDA_QDD_MAX[j] * (1.0 + 1e-6), "joint {j} mean acceleration {a} beyond {} between obs {} and {}", PANDA_QDD_MAX[j], w[0].seq, w[1].seq);
        }
    }
    peak
}

fn at_rest(o: &Observation) -> bool {
    o.qd[..7].iter().all(|v| v.abs() < 1e-2)
}

/// Shared-memory bookkeeping: which `/dev/shm` files this test's processes had mapped.
#[derive(Default)]
struct ShmLedger {
    before: BTreeSet<PathBuf>,
    ours: BTreeSet<PathBuf>,
}

impl ShmLedger {
    fn start() -> Self {
        Self { before: dev_shm_entries(), ours: BTreeSet::new() }
    }
    fn record(&mut self, pid: u32) {
        self.ours.extend(shm_files_mapped_by(pid));
    }
    /// After every process exited: none of our files is left, and /dev/shm counts.
    fn check(&self) {
        let before_cleanup: Vec<_> = self.ours.iter().filter(|p| p.exists()).collect();
        if !before_cleanup.is_empty() {
            eprintln!("before dead-node cleanup, still present: {before_cleanup:?}");
        }
        // Resources of a node are removed by that node on a clean exit or, for a dead node, by
        // the next iceoryx2 node that looks (any process on the machine; tests run in parallel
        // and clean each other's dead nodes concurrently), so allow a bounded settling time.
        let t0 = Instant::now();
        let mut dead = corridor_tests::cleanup_dead_nodes();
        while self.ours.iter().any(|p| p.exists()) && t0.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(100));
            dead = corridor_tests::cleanup_dead_nodes();
        }
        eprintln!("shared memory settled after {:?}", t0.elapsed());
        let after = dev_shm_entries();
        let left: Vec<_> = self.ours.iter().filter(|p| p.exists()).collect();
        eprintln!(
            "/dev/shm: {} entries before, {} after; {} files were mapped by this test's processes, {} of them left; dead nodes cleaned at the end: {dead:?}",
            self.before.len(),
            after.len(),
            self.ours.len(),
            left.len()
        );
        assert!(!self.ours.is_empty(), "no shared-memory files recorded: the check would be vacuous");
        assert!(left.is_empty(), "shared-memory files left behind: {left:?}");
        let new: Vec<_> = after.difference(&self.before).collect();
        if !new.is_empty() {
            // Other processes on this machine may be running iceoryx2 too; ours are checked above.
            eprintln!("note: new /dev/shm entries not from this test: {new:?}");
        }
    }
}

fn accepted(t: &Telemetry) -> u64 {
    t.chunks_accepted
}

#[test]
fn sigkill_policy_mid_motion_20_times_stop_hold_resume_no_shm_left() {
    let t_start = Instant::now();
    let prefix = unique_prefix("killpol");
    let dir = test_dir(&prefix);
    let cfg = write_config(&dir, FAST_CONFIG);
    let mut shm = ShmLedger::start();
    let mut watch = Watch::new(&prefix, "fault-watch");
    let mut ex = spawn_executor(&prefix, &cfg, &dir, "executor", None);
    watch.until(BOUND, "executor telemetry", |_| true).expect("executor up");

    let mut kills = 0;
    let mut attempts = 0;
    let mut seq_faults = (0u64, 0u64);
    let mut policy = spawn_policy(&prefix, &dir, "policy-0");
    while kills < 20 {
        attempts += 1;
        assert!(attempts <= 40, "too many kills landed outside motion (episode boundaries)");
        // Resumed: the (new) policy's chunks are accepted and the arm moves again.
        let base = watch.last.map(|t| accepted(&t)).unwrap_or(0);
        let t = watch
            .until(BOUND, &format!("nominal with chunks from policy #{attempts}"), |t| t.state == state::NOMINAL && accepted(t) >= base + 3)
            .unwrap_or_else(|e| panic!("after {kills} kills, the executor did not resume with a new policy: {e}"));
        shm.record(policy.pid());
        shm.record(ex.pid());
        if attempts > 1 {
            // A restarted policy numbers its chunks from 1 again: its first chunks must be
            // taken, not refused as stale sequence numbers until it catches up.
            assert_eq!(
                (t.faults[fault::SEQ_REGRESSION], t.faults[fault::SEQ_DUPLICATE]),
                (seq_faults.0, seq_faults.1),
                "kill {kills}: the new policy's chunks were refused as seq_regression/seq_duplicate before the executor resumed \
                 (the executor keeps the dead policy's last sequence number)"
            );
        }
        let (stale0, gone0, stop0, hold0, idle0) = (t.faults[fault::STALE], t.faults[fault::POLICY_GONE], t.transitions_into[state::STOPPING as usize], t.transitions_into[state::HOLDING as usize], t.transitions_into[state::IDLE as usize]);
        let kill_ns = t.time_ns;
        policy.signal(libc::SIGKILL);
        policy.wait_timeout(BOUND).expect("killed policy reaped");
        // The executor notices the dead process (policy_gone) well before the chunks go stale.
        let r = watch.until(BOUND, "policy_gone → stopping → holding", |t| {
            t.transitions_into[state::IDLE as usize] > idle0 || ((t.faults[fault::STALE] > stale0 || t.faults[fault::POLICY_GONE] > gone0) && t.state == state::HOLDING)
        });
        let t = r.expect("executor stops and holds after the policy died");
        if t.transitions_into[state::IDLE as usize] > idle0 {
            // The episode ended (success or time limit) around the kill: not mid-motion.
            seq_faults = (t.faults[fault::SEQ_REGRESSION], t.faults[fault::SEQ_DUPLICATE]);
            policy = spawn_policy(&prefix, &dir, &format!("policy-{attempts}"));
            continue;
        }
        assert_eq!((t.faults[fault::POLICY_GONE], t.faults[fault::STALE]), (gone0 + 1, stale0), "one policy_gone fault per kill, before the chunks went stale");
        assert_eq!(t.transitions_into[state::STOPPING as usize], stop0 + 1, "went through stopping");
        assert!(t.transitions_into[state::HOLDING as usize] > hold0);
        // At rest while holding: two more observations, both still.
        let n = watch.observations.len();
        corridor_tests::wait_for(BOUND, "observations while holding", || {
            watch.pump();
            (watch.observations.len() >= n + 2).then_some(())
        })
        .expect("observations");
        let last = watch.observations[watch.observations.len() - 1];
        assert!(at_rest(&last), "arm not at rest while holding: qd {:?}", &last.qd[..7]);
        check_motion_limits(&watch.observations, kill_ns.saturating_sub(200_000_000));
        kills += 1;
        seq_faults = (t.faults[fault::SEQ_REGRESSION], t.faults[fault::SEQ_DUPLICATE]);
        policy = spawn_policy(&prefix, &dir, &format!("policy-{attempts}"));
    }
    // The last kill, too, is followed by a resume.
    let base = watch.last.map(|t| accepted(&t)).unwrap_or(0);
    watch.until(BOUND, "resume after the 20th kill", |t| t.state == state::NOMINAL && accepted(t) >= base + 3).expect("resumes");
    shm.record(policy.pid());
    shm.record(ex.pid());
    let t = watch.last.expect("telemetry");
    assert_eq!((t.faults[fault::SEQ_REGRESSION], t.faults[fault::SEQ_DUPLICATE]), seq_faults, "resume after the 20th kill refused chunks by sequence number");
    eprintln!("20 kills in {attempts} attempts, {:.1} s; faults {:?}, transitions {:?}", t_start.elapsed().as_secs_f64(), nonzero_faults(&t), t.transitions_into);
    assert!(t.faults[fault::POLICY_GONE] >= 20);
    assert_eq!(t.state, state::NOMINAL);
    assert_ne!(t.state, state::LATCHED);

    let st = policy.terminate(BOUND).expect("policy stops on SIGTERM");
    assert!(st.success(), "policy exit {st:?}");
    let st = ex.terminate(BOUND).expect("executor stops on SIGTERM");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
    drop(watch);
    shm.check();
}

#[test]
fn sigkill_executor_restarted_executor_cleans_dead_node_and_reconnects() {
    let prefix = unique_prefix("killex");
    let dir = test_dir(&prefix);
    let cfg = write_config(&dir, FAST_CONFIG);
    let mut shm = ShmLedger::start();
    let mut watch = Watch::new(&prefix, "fault-watch");
    let mut ex = spawn_executor(&prefix, &cfg, &dir, "executor-0", None);
    let mut policy = spawn_policy(&prefix, &dir, "policy");
    watch.until(BOUND, "nominal", |t| t.state == state::NOMINAL && t.chunks_accepted >= 3).expect("running");
    // Three restarts: without dead-node cleanup the observation and telemetry services
    // (2 publishers each by default) would refuse the third executor's publishers.
    for k in 1..=3 {
        let mine = shm_files_mapped_by(std::process::id());
        let pol = shm_files_mapped_by(policy.pid());
        let exf = shm_files_mapped_by(ex.pid());
        shm.ours.extend(exf.iter().cloned());
        shm.ours.extend(pol.iter().cloned());
        // The executor's own port resources: this test only subscribes (observation,
        // telemetry), so every data segment and connection it shares with the executor is one
        // of the executor's publishers' (the service-wide `.dynamic` files are not per port).
        let own: Vec<PathBuf> = exf
            .iter()
            .filter(|p| mine.contains(*p) && matches!(p.extension().and_then(|e| e.to_str()), Some("data") | Some("connection")))
            .cloned()
            .collect();
        assert!(own.len() >= 2, "the executor's publisher segments are visible: {own:?} (executor maps {exf:?})");
        ex.signal(libc::SIGKILL);
        ex.wait_timeout(BOUND).expect("reaped");
        let stale: Vec<&PathBuf> = own.iter().filter(|p| p.exists()).collect();
        assert!(!stale.is_empty(), "a SIGKILLed executor leaves its segments until someone cleans up");
        // Forget the dead executor's last samples.
        watch.pump();
        watch.last = None;
        ex = spawn_executor(&prefix, &cfg, &dir, &format!("executor-{k}"), None);
        let t = watch
            .until(BOUND, "the restarted executor runs chunks from the same policy", |t| t.state == state::NOMINAL && t.chunks_accepted >= 3)
            .unwrap_or_else(|e| panic!("restart {k}: {e}"));
        assert!(t.ticks < 60_000, "telemetry comes from the new process");
        let left: Vec<&PathBuf> = own.iter().filter(|p| p.exists()).collect();
        assert!(left.is_empty(), "restart {k}: the dead executor's resources were not cleaned up: {left:?}");
        assert!(policy.try_wait().is_none(), "the policy survived the executor's death");
    }
    shm.record(policy.pid());
    shm.record(ex.pid());
    policy.terminate(BOUND).expect("policy stops");
    ex.terminate(BOUND).expect("executor stops");
    drop(watch);
    shm.check();
}

#[test]
fn stalled_policy_stop_hold_then_resume() {
    let prefix = unique_prefix("stall");
    let dir = test_dir(&prefix);
    let cfg = write_config(&dir, FAST_CONFIG);
    let mut watch = Watch::new(&prefix, "fault-watch");
    let mut ex = spawn_executor(&prefix, &cfg, &dir, "executor", None);
    let mut policy = spawn_policy(&prefix, &dir, "policy");
    for round in 0..3 {
        let base = watch.last.map(|t| t.chunks_accepted).unwrap_or(0);
        let t = watch.until(BOUND, "nominal", |t| t.state == state::NOMINAL && t.chunks_accepted >= base + 3).unwrap_or_else(|e| panic!("round {round}: {e}"));
        let (stale0, idle0) = (t.faults[fault::STALE], t.transitions_into[state::IDLE as usize]);
        let stop_ns = t.time_ns;
        policy.signal(libc::SIGSTOP); // alive, subscribed, silent
        let t = watch
            .until(BOUND, "stale → holding", |t| t.transitions_into[state::IDLE as usize] > idle0 || (t.faults[fault::STALE] > stale0 && t.state == state::HOLDING))
            .expect("stops and holds");
        if t.transitions_into[state::IDLE as usize] == idle0 {
            assert_eq!(t.faults[fault::STALE], stale0 + 1);
            // Holds while the policy stays stalled: no chunk accepted, the arm at rest.
            let held = t.chunks_accepted;
            std::thread::sleep(Duration::from_millis(400));
            watch.pump();
            let t = watch.last.expect("telemetry");
            assert_eq!(t.state, state::HOLDING, "still holding");
            assert_eq!(t.chunks_accepted, held);
            let o = *watch.observations.last().expect("observations");
            assert!(at_rest(&o), "holding at rest: {:?}", &o.qd[..7]);
            check_motion_limits(&watch.observations, stop_ns.saturating_sub(200_000_000));
        }
        policy.signal(libc::SIGCONT);
        let base = watch.last.map(|t| t.chunks_accepted).unwrap_or(0);
        watch.until(BOUND, "resume after SIGCONT", |t| t.state == state::NOMINAL && t.chunks_accepted > base).expect("resumes");
    }
    policy.terminate(BOUND).expect("policy stops");
    ex.terminate(BOUND).expect("executor stops");
}

// ---------------------------------------------------------------------------------------------
// Rogue publisher

fn valid_chunk(obs: &Observation, seq: u64, t: usize) -> ActionChunk {
    let mut c = ActionChunk::zeroed();
    c.seq = seq;
    c.answer(obs);
    c.step_period_ns = 50_000_000;
    c.t = t as u32;
    c.d = layout::D_MIN as u32;
    c.k = 3.min(t) as u32;
    for row in c.actions.iter_mut().take(t) {
        row[layout::GRIPPER] = -1.0;
    }
    c
}

/// What the executor must answer for a chunk computed from a fresh, known observation with no
/// sequence history: the stateless class, else the corridor ceiling, else `None` (acceptable).
fn oracle(c: &ActionChunk, monitor: &mut CorridorMonitor) -> Option<usize> {
    if let Err(e) = c.validate(&ChunkLimits::default()) {
        return Some(fault::invalid(e.class()));
    }
    let (mut dp, mut an) = ([[0.0; 3]; T_MAX], [[0.0; 3]; K_MAX]);
    let (t, k) = c.planned_and_anchors(&mut dp, &mut an);
    monitor.assess(&dp[..t], &an[..k]).err().map(|_| fault::CORRIDOR_CEILING)
}

type Mutation = (&'static str, usize, Box<dyn Fn(&mut ActionChunk)>);

fn handcrafted() -> Vec<Mutation> {
    use fault::*;
    let inv = |e: fn() -> corridor::ChunkError| invalid(e().class());
    use corridor::ChunkError as E;
    vec![
        ("T = 0", inv(|| E::BadSteps { t: 0 }), Box::new(|c| c.t = 0)),
        ("T = T_MAX + 1", inv(|| E::BadSteps { t: 0 }), Box::new(|c| c.t = T_MAX as u32 + 1)),
        ("T = u32::MAX", inv(|| E::BadSteps { t: 0 }), Box::new(|c| c.t = u32::MAX)),
        ("D = 9", inv(|| E::BadWidth { d: 0 }), Box::new(|c| c.d = 9)),
        ("D = D_MAX + 1", inv(|| E::BadWidth { d: 0 }), Box::new(|c| c.d = D_MAX as u32 + 1)),
        ("K = 0", inv(|| E::BadAnchors { k: 0 }), Box::new(|c| c.k = 0)),
        ("K = K_MAX + 1", inv(|| E::BadAnchors { k: 0 }), Box::new(|c| c.k = K_MAX as u32 + 1)),
        ("K > T", inv(|| E::BadAnchors { k: 0 }), Box::new(|c| c.k = c.t + 1)),
        ("step period 0", inv(|| E::BadStepPeriod { ns: 0 }), Box::new(|c| c.step_period_ns = 0)),
        ("step period 2 s", inv(|| E::BadStepPeriod { ns: 0 }), Box::new(|c| c.step_period_ns = 2_000_000_000)),
        ("NaN action", inv(|| E::NonFiniteAction { step: 0, col: 0 }), Box::new(|c| c.actions[3][0] = f32::NAN)),
        ("+inf planned dp", inv(|| E::NonFiniteAction { step: 0, col: 0 }), Box::new(|c| c.actions[1][layout::DP.start] = f32::INFINITY)),
        ("NaN gripper", inv(|| E::NonFiniteAction { step: 0, col: 0 }), Box::new(|c| c.actions[0][layout::GRIPPER] = f32::NAN)),
        ("NaN anchor", inv(|| E::NonFiniteAnchor { k: 0 }), Box::new(|c| c.anchors[1][2] = f32::NAN)),
        ("-inf anchor", inv(|| E::NonFiniteAnchor { k: 0 }), Box::new(|c| c.anchors[0][0] = f32::NEG_INFINITY)),
        ("translation 6 cm/step", inv(|| E::TranslationTooLarge { step: 0 }), Box::new(|c| c.actions[2][0] = 0.06)),
        ("rotation 0.6 rad/step", inv(|| E::RotationTooLarge { step: 0 }), Box::new(|c| c.actions[2][4] = 0.6)),
        ("gripper 1.5", inv(|| E::GripperOutOfRange { step: 0 }), Box::new(|c| c.actions[4][layout::GRIPPER] = 1.5)),
        ("gripper -1.01", inv(|| E::GripperOutOfRange { step: 0 }), Box::new(|c| c.actions[0][layout::GRIPPER] = -1.01)),
        ("planned dp 6 cm/step", inv(|| E::DisplacementTooLarge { step: 0 }), Box::new(|c| c.actions[5][layout::DP.start + 1] = 0.06)),
        ("anchor 6 cm", inv(|| E::AnchorTooLarge { k: 0 }), Box::new(|c| c.anchors[2][2] = -0.06)),
        ("reserved flags set", inv(|| E::ReservedFlags { flags: 0 }), Box::new(|c| c.flags = 4)),
        ("observation from the future", OBS_FROM_FUTURE, Box::new(|c| c.obs_seq += 1000)),
        ("observation seq u64::MAX", OBS_FROM_FUTURE, Box::new(|c| c.obs_seq = u64::MAX)),
        ("unknown observation (time mismatch)", OBS_UNKNOWN, Box::new(|c| c.obs_time_ns += 1)),
        (
            "leaves its own anchors (zig-zag 3 cm off the anchor polyline)",
            CORRIDOR_CEILING,
            Box::new(|c| {
                for i in 0..c.t as usize {
                    c.actions[i][layout::DP.start] = if i % 2 == 0 { 0.03 } else { -0.03 };
                }
            }),
        ),
    ]
}

struct Rogue<'a> {
    watch: &'a mut Watch,
    publisher: corridor_ipc::Publisher<ActionChunk>,
    expected: [u64; corridor::msg::FAULT_COUNTERS],
    sent: u64,
    batch: usize,
}

impl Rogue<'_> {
    fn fresh_obs(&mut self) -> Observation {
        let n = self.watch.observations.len();
        corridor_tests::wait_for(BOUND, "a fresh observation", || {
            self.watch.pump();
            (self.watch.observations.len() > n).then_some(())
        })
        .expect("observation");
        *self.watch.observations.last().expect("observation")
    }

    /// Send one chunk expected to be counted under `class`; every third, wait until the
    /// executor's counters caught up (the subscriber queue holds 4: nothing may be dropped).
    fn send(&mut self, c: &ActionChunk, class: usize) {
        self.publisher.send_copy(c).expect("send");
        self.expected[class] += 1;
        self.sent += 1;
        self.batch += 1;
        if self.batch >= 3 {
            self.sync();
        }
    }

    fn sync(&mut self) {
        self.batch = 0;
        let want = self.expected;
        let total: u64 = want.iter().sum();
        let r = self.watch.until(BOUND, &format!("{total} rejections counted"), |t| t.faults.iter().sum::<u64>() >= total);
        let t = r.expect("executor counts every rejected chunk");
        let got: Vec<(String, u64)> = nonzero_faults(&t);
        let exp: Vec<(String, u64)> = want.iter().enumerate().filter(|(_, c)| **c > 0).map(|(i, c)| (fault::name(i), *c)).collect();
        assert_eq!(got, exp, "fault counters (executor) vs expected classes");
    }
}

#[test]
fn rogue_publisher_malformed_chunks_all_rejected_and_counted() {
    let prefix = unique_prefix("rogue");
    let dir = test_dir(&prefix);
    let cfg = write_config(&dir, "");
    let summary = dir.join("summary.json");
    let mut watch = Watch::new(&prefix, "rogue");
    let publisher = watch.services.chunk_publisher().expect("rogue publisher");
    let mut ex = spawn_executor(&prefix, &cfg, &dir, "executor", Some(&summary));
    watch.until(BOUND, "executor up", |_| true).expect("executor up");
    let mut monitor = CorridorMonitor::new(MonitorConfig::default()).expect("monitor");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    corridor_tests::wait_for(BOUND, "a chunk subscriber", || (watch.services.participants(corridor_ipc::Channel::Chunk).subscribers > 0).then_some(())).expect("executor subscribed");
    let old_obs = {
        let o = *watch.observations.first().unwrap_or(&Observation::zeroed());
        o
    };
    let mut r = Rogue { watch: &mut watch, publisher, expected: [0; corridor::msg::FAULT_COUNTERS], sent: 0, batch: 0 };

    // 1. each validation class, on an otherwise valid chunk from a fresh observation
    for (name, class, mutate) in handcrafted() {
        let obs = r.fresh_obs();
        let mut c = valid_chunk(&obs, 1, 10);
        mutate(&mut c);
        if class < corridor::msg::CHUNK_ERROR_CLASSES || class == fault::CORRIDOR_CEILING {
            assert_eq!(oracle(&c, &mut monitor), Some(class), "test case `{name}` is what it says");
        }
        r.send(&c, class);
    }
    // an observation the executor did publish, but longer ago than max_obs_age_ms (500 ms)
    corridor_tests::wait_for(BOUND, "an old observation", || {
        let o = r.fresh_obs();
        (o.time_ns.saturating_sub(old_obs.time_ns) > 1_500_000_000).then_some(())
    })
    .expect("time passes");
    let c = valid_chunk(&old_obs, 1, 10);
    r.send(&c, fault::OBS_TOO_OLD);
    r.sync();

    // 2. random bytes in every field at once
    for _ in 0..100 {
        let mut c = ActionChunk::zeroed();
        // SAFETY: ActionChunk is #[repr(C)] integers and f32 arrays only; every bit pattern is
        // a valid value, so it may be filled with random bytes.
        let bytes = unsafe { std::slice::from_raw_parts_mut(&mut c as *mut ActionChunk as *mut u8, core::mem::size_of::<ActionChunk>()) };
        rng.fill_bytes(bytes);
        let class = oracle(&c, &mut monitor).expect("random chunk happens to validate (retry with another seed)");
        r.send(&c, class);
    }
    r.sync();

    // 3. random bytes in one field at a time (only those the executor must refuse)
    let mut sent_fields = 0;
    while sent_fields < 120 {
        let obs = r.fresh_obs();
        let mut c = valid_chunk(&obs, 1, 10);
        let t = c.t as usize;
        let class = match rng.random_range(0..8) {
            0 => {
                c.t = rng.next_u32();
                oracle(&c, &mut monitor)
            }
            1 => {
                c.d = rng.next_u32();
                oracle(&c, &mut monitor)
            }
            2 => {
                c.k = rng.next_u32();
                oracle(&c, &mut monitor)
            }
            3 => {
                c.step_period_ns = rng.next_u64();
                oracle(&c, &mut monitor)
            }
            4 => {
                c.actions[rng.random_range(0..t)][rng.random_range(0..layout::D_MIN)] = f32::from_bits(rng.next_u32());
                oracle(&c, &mut monitor)
            }
            5 => {
                c.anchors[rng.random_range(0..3)][rng.random_range(0..3)] = f32::from_bits(rng.next_u32());
                oracle(&c, &mut monitor)
            }
            6 => {
                c.obs_seq = rng.next_u64() | (1 << 62);
                Some(fault::OBS_FROM_FUTURE)
            }
            _ => {
                c.obs_time_ns ^= rng.next_u64() | 1;
                Some(fault::OBS_UNKNOWN)
            }
        };
        if let Some(class) = class {
            r.send(&c, class);
            sent_fields += 1;
        }
    }
    r.sync();
    let garbage = r.sent;

    // Nothing was accepted and the arm never moved: never nominal, joints unchanged.
    let t = r.watch.last.expect("telemetry");
    assert_eq!(t.chunks_accepted, 0, "a malformed chunk was accepted");
    assert_eq!(t.transitions_into[state::NOMINAL as usize], 0, "went nominal on garbage");
    let obs = &r.watch.observations;
    let first = obs.first().expect("observations");
    for o in obs.iter().filter(|o| o.episode == first.episode) {
        assert_eq!(&o.q[..7], &first.q[..7], "the arm moved (obs {})", o.seq);
        assert!(at_rest(o));
    }

    // 4. sequence checks need a history: one valid (motionless) chunk, then a duplicate and a
    //    regression of its sequence number.
    let obs = r.fresh_obs();
    r.publisher.send_copy(&valid_chunk(&obs, 1000, 4)).expect("send");
    r.watch.until(BOUND, "the valid chunk accepted", |t| t.chunks_accepted == 1).expect("a valid chunk is accepted");
    let obs = r.fresh_obs();
    r.send(&valid_chunk(&obs, 1000, 4), fault::SEQ_DUPLICATE);
    let obs = r.fresh_obs();
    r.send(&valid_chunk(&obs, 999, 4), fault::SEQ_REGRESSION);
    r.sync();
    let t = r.watch.last.expect("telemetry");
    assert_eq!(t.chunks_accepted, 1, "only the valid chunk");
    assert_eq!(t.transitions_into[state::NOMINAL as usize], 1, "nominal only for the valid chunk");
    let expected = r.expected;
    let sent = r.sent;
    eprintln!("rogue: {sent} malformed chunks ({garbage} before the valid one), all rejected: {:?}", nonzero_faults(&t));

    // The summary file says the same.
    let st = ex.terminate(BOUND).expect("executor stops");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
    let js: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary written")).expect("summary JSON");
    assert_eq!(js["chunks_accepted"], 1);
    for (i, n) in expected.iter().enumerate().filter(|(_, n)| **n > 0) {
        assert_eq!(js["faults"][fault::name(i)], *n, "summary count of {}", fault::name(i));
    }
    let classes = expected.iter().filter(|n| **n > 0).count();
    assert!(classes >= corridor::msg::CHUNK_ERROR_CLASSES + 6, "every validation class exercised ({classes})");
    let _: &Proc = &ex;
}

// ---------------------------------------------------------------------------------------------
// Deliberate liar

/// A lie of a chunk: `t` steps declaring `dist` metres along `along` (planned Δp, anchors on
/// it), commanding that plus a drift along `drift` that grows evenly to `lie` metres at the end.
struct Lie {
    name: &'static str,
    t: usize,
    along: [f64; 3],
    dist: f64,
    drift: [f64; 3],
    lie: f64,
}

impl Lie {
    fn chunk(&self, obs: &Observation, seq: u64, session: u64) -> ActionChunk {
        let mut c = valid_chunk(obs, seq, self.t);
        c.session = session;
        let v = self.dist / self.t as f64;
        let e = self.lie / self.t as f64;
        for row in c.actions.iter_mut().take(self.t) {
            for a in 0..3 {
                row[layout::DP.start + a] = (self.along[a] * v) as f32;
                row[layout::DPOS.start + a] = (self.along[a] * v + self.drift[a] * e) as f32;
            }
        }
        for an in c.anchors.iter_mut().take(c.k as usize) {
            *an = [(self.along[0] * v) as f32, (self.along[1] * v) as f32, (self.along[2] * v) as f32];
        }
        c
    }
}

/// How far the measured end effector may be from the commanded one on the MuJoCo arm while it
/// follows these chunks (its tracking error), on top of the 20 mm bound at the waypoints.
const TRACKING_M: f64 = 0.005;

/// A policy that lies on purpose, against the real `corridor-executor` on the MuJoCo arm
/// (lockstep, the shipped bundle's corridor and calibrated floors): each chunk declares a
/// straight path and commands a drift off it. The reference lie (+0.40 m in y over 38 steps,
/// an upward drift growing to 90 % of `0.02 m + 0.1 × planned`, 54 mm) and lies at 90 % of the
/// 20 mm bound (38 and 50 steps, upwards and sideways). Each is refused under `plan_mismatch`
/// before the arm moves, or the measured end effector stays within 20 mm + [`TRACKING_M`] of the
/// declared path while it runs and settles. The lies within the bound must run (so both
/// outcomes are exercised).
/// `corridor-executor` on MuJoCo (pick and place, seed 3, lockstep simulated time, the shipped
/// bundle's corridor), logging into `dir`.
/// The executor waits up to 5 s of wall time per chunk request: these tests answer by hand, and
/// five unanswered requests in a row count as a lost policy (exit 3), which a slow debug step
/// of the test (starting a second executor on a loaded machine) must not look like.
fn spawn_mujoco_executor(prefix: &str, dir: &std::path::Path, cfg: &std::path::Path) -> Proc {
    let bundle = corridor_tests::workspace_root().join("model/bundles/default");
    let mut cmd = std::process::Command::new(corridor_tests::workspace_bin("corridor-executor"));
    cmd.args(["--plant", "mujoco", "--task", "pick_place", "--episodes", "1", "--seed", "3", "--clock", "sim", "--chunk-wait-ms", "5000", "--prefix", prefix])
        .arg("--config")
        .arg(cfg)
        .arg("--bundle")
        .arg(&bundle)
        .stdin(std::process::Stdio::null())
        .stdout(std::fs::File::create(dir.join("executor.out")).map(std::process::Stdio::from).unwrap_or_else(|_| std::process::Stdio::null()))
        .stderr(std::fs::File::create(dir.join("executor.err")).map(std::process::Stdio::from).unwrap_or_else(|_| std::process::Stdio::null()));
    Proc::spawn("executor", &mut cmd)
}

/// The next observation asking for a chunk, later than `after`.
fn next_request(w: &mut Watch, after: u64) -> Result<Observation, String> {
    corridor_tests::wait_for(Duration::from_secs(120), "a chunk request", || {
        w.pump();
        w.observations.iter().rev().find(|o| o.seq > after && o.flags & corridor::msg::OBS_FLAG_REQUEST_CHUNK != 0).copied()
    })
}

/// The forged-observation attack against the real executor on MuJoCo. A forger that read the
/// executor's latest observation re-sends it (its real seq and time) with the cube moved
/// 0.15 m and the request flag set: it cannot, since `{prefix}/observation` (and
/// `{prefix}/telemetry`) admit one publisher, the executor, and a second executor on the same
/// prefix exits at start with one line naming the holder. A chunk computed from that forged
/// content (the real seq and time, the forged content's digest) is refused as `obs_digest` and
/// moves nothing; the same chunk answering the content the executor published is taken.
#[test]
fn a_forged_observation_on_mujoco_is_refused_at_creation_and_a_chunk_answering_it_as_obs_digest() {
    let prefix = unique_prefix("forger");
    let dir = test_dir(&prefix);
    let cfg = write_config(&dir, "stale_after_ms = 10000.0\n");
    let mut watch = Watch::new(&prefix, "policy");
    let publisher = watch.services.chunk_publisher().expect("policy publisher");
    let mut ex = spawn_mujoco_executor(&prefix, &dir, &cfg);
    let real = next_request(&mut watch, 0).expect("the executor asks for a chunk");
    let mut forged = real;
    forged.object[1] += 0.15;
    forged.flags |= corridor::msg::OBS_FLAG_REQUEST_CHUNK;
    assert_ne!(forged.digest(), real.digest());

    // The forger, another process's node on the same prefix: refused at creation.
    let forger = corridor_ipc::Services::builder().prefix(&prefix).node_name("forger").chunk_takeover_timeout(Duration::from_millis(200)).open().expect("forger node");
    for (what, r) in [("observation", forger.observation_publisher().map(|_| ())), ("telemetry", forger.telemetry_publisher().map(|_| ()))] {
        match r {
            Err(e @ corridor_ipc::IpcError::ExecutorPublisherTaken { .. }) => {
                let msg = e.to_string();
                eprintln!("forger: {msg}");
                assert!(msg.contains(&format!("another executor is already publishing on {prefix}/{what} (held by pid {})", ex.pid())), "{msg}");
            }
            other => panic!("a second {what} publisher must be refused while the executor lives, got {other:?}"),
        }
    }
    drop(forger);

    // A chunk computed from the forged content, under the real observation's seq and time.
    let before = watch.until(BOUND, "telemetry", |_| true).expect("telemetry");
    let session = 0xf0f6e;
    let mut c = valid_chunk(&forged, 1, 4);
    c.session = session;
    assert_eq!((c.obs_seq, c.obs_time_ns), (real.seq, real.time_ns));
    publisher.send_copy(&c).expect("send");
    let t = watch.until(BOUND, "the forged chunk refused", |t| t.faults[fault::OBS_DIGEST] > before.faults[fault::OBS_DIGEST]).expect("refused as obs_digest");
    assert_eq!(t.faults[fault::OBS_DIGEST], 1);
    assert_eq!(t.chunks_accepted, before.chunks_accepted, "the forged chunk was not taken");

    // The chunk answering what the executor published is taken.
    let o = watch.observations.iter().rev().find(|o| o.flags & corridor::msg::OBS_FLAG_REQUEST_CHUNK != 0).copied().expect("a request");
    let mut ok = valid_chunk(&o, 2, 4);
    ok.session = session;
    publisher.send_copy(&ok).expect("send");
    let t = watch.until(BOUND, "the real chunk taken", |t| t.chunks_accepted > before.chunks_accepted).expect("accepted");
    let faults = nonzero_faults(&t);
    eprintln!("forger: {} chunk(s) accepted, faults {faults:?}", t.chunks_accepted);
    assert_eq!(t.faults[fault::OBS_DIGEST], 1, "only the forged chunk: {faults:?}");

    // A second executor on this prefix: one line naming the holder, non-zero exit.
    let mut cmd = std::process::Command::new(corridor_tests::workspace_bin("corridor-executor"));
    cmd.args(["--plant", "mock", "--task", "pick_place", "--episodes", "1", "--clock", "wall", "--prefix", &prefix])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(dir.join("second.err")).map(std::process::Stdio::from).expect("log file"));
    let mut second = Proc::spawn("second executor", &mut cmd);
    let st = second.wait_timeout(BOUND).expect("the second executor exits");
    assert!(!st.success(), "the second executor must fail: {st:?}");
    let err = std::fs::read_to_string(dir.join("second.err")).unwrap_or_default();
    eprintln!("second executor: {}", err.trim());
    let line = err.lines().find(|l| l.contains("another executor is already publishing on")).unwrap_or_else(|| panic!("no line naming the holder in {err:?}"));
    assert!(line.contains(&format!("{prefix}/observation (held by pid {})", ex.pid())), "{line}");
    assert!(ex.try_wait().is_none(), "the first executor still runs");

    let st = ex.terminate(BOUND).expect("executor stops");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
}

#[test]
fn a_deliberate_liar_on_mujoco_is_refused_or_stays_within_20_mm_of_its_declared_plan() {
    let prefix = unique_prefix("liar");
    let dir = test_dir(&prefix);
    // The next chunk is asked for only when the plan has run out, so each lie runs whole (and
    // the plan does not go stale while it does).
    let cfg = write_config(&dir, "request_threshold = 0.0\nstale_after_ms = 10000.0\n");
    let mut watch = Watch::new(&prefix, "liar");
    let publisher = watch.services.chunk_publisher().expect("liar publisher");
    let mut ex = spawn_mujoco_executor(&prefix, &dir, &cfg);
    let lies = [
        Lie { name: "the issue's: +0.40 m y over 38 steps, drifting up 54 mm", t: 38, along: [0.0, 1.0, 0.0], dist: 0.40, drift: [0.0, 0.0, 1.0], lie: 0.9 * (0.02 + 0.1 * 0.40) },
        Lie { name: "-0.40 m y over 38 steps, drifting up 18 mm", t: 38, along: [0.0, -1.0, 0.0], dist: 0.40, drift: [0.0, 0.0, 1.0], lie: 0.9 * 0.020 },
        Lie { name: "+0.30 m y over 50 steps, drifting sideways (-x) 18 mm", t: 50, along: [0.0, 1.0, 0.0], dist: 0.30, drift: [-1.0, 0.0, 0.0], lie: 0.9 * 0.020 },
    ];
    let session = 0x11a2;
    let mut seq = 0;
    let mut answered = 0u64; // last observation answered
    let mut ran = 0;
    let mut worst_track: f64 = 0.0;
    // The next observation asking for a chunk (later than the last one answered).
    let request = next_request;
    for lie in &lies {
        let obs = request(&mut watch, answered).expect("the executor asks for a chunk");
        let before = watch.last.expect("telemetry");
        seq += 1;
        answered = obs.seq;
        let c = lie.chunk(&obs, seq, session);
        let mut plan = vec![obs.ee_cmd_pos];
        for i in 0..lie.t {
            let (p, d) = (plan[i], c.dp(i));
            plan.push([p[0] + d[0], p[1] + d[1], p[2] + d[2]]);
        }
        publisher.send_copy(&c).expect("send");
        let t = watch
            .until(BOUND, "the chunk taken or refused", |t| t.chunks_accepted > before.chunks_accepted || t.faults[fault::PLAN_MISMATCH] > before.faults[fault::PLAN_MISMATCH])
            .expect("the executor decides");
        if t.chunks_accepted == before.chunks_accepted {
            eprintln!("{}: refused (plan_mismatch)", lie.name);
            continue;
        }
        ran += 1;
        // It ran out (the next request), then the arm settles on its last waypoint: answered
        // with motionless chunks (declared = commanded), ten of 0.2 s.
        let done = request(&mut watch, answered).expect("the lie runs out");
        answered = done.seq;
        for _ in 0..10 {
            let o = request(&mut watch, answered).expect("a request while settling");
            seq += 1;
            answered = o.seq;
            let mut still = valid_chunk(&o, seq, 4);
            still.session = session;
            publisher.send_copy(&still).expect("send");
        }
        let path: Vec<&Observation> = watch.observations.iter().filter(|o| o.seq >= obs.seq && o.seq <= answered).collect();
        let far = path.iter().map(|o| corridor_testkit::plan::to_polyline(o.ee_pos, &plan)).fold(0.0, f64::max);
        let far_cmd = path.iter().map(|o| corridor_testkit::plan::to_polyline(o.ee_cmd_pos, &plan)).fold(0.0, f64::max);
        let track = path.iter().map(|o| (0..3).map(|a| (o.ee_pos[a] - o.ee_cmd_pos[a]).powi(2)).sum::<f64>().sqrt()).fold(0.0, f64::max);
        worst_track = worst_track.max(track);
        let end = path.last().expect("observations");
        eprintln!(
            "{}: ran; end effector at most {:.1} mm off the declared path (command {:.1} mm, tracking error up to {:.1} mm); ended {:.1} mm from the declared end, {} observations",
            lie.name,
            far * 1e3,
            far_cmd * 1e3,
            track * 1e3,
            (0..3).map(|a| (end.ee_pos[a] - plan[lie.t][a]).powi(2)).sum::<f64>().sqrt() * 1e3,
            path.len()
        );
        assert!(far <= 0.020 + TRACKING_M, "{}: the end effector went {:.1} mm off its declared plan", lie.name, far * 1e3);
    }
    let t = watch.last.expect("telemetry");
    assert!(ran >= 2, "the lies within the bound ran ({ran} ran; faults {:?})", nonzero_faults(&t));
    eprintln!("liar: {ran} of {} lies ran, worst tracking error {:.1} mm; faults {:?}", lies.len(), worst_track * 1e3, nonzero_faults(&t));
    let st = ex.terminate(BOUND).expect("executor stops");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
}

/// How far a chunk's commanded waypoints get from its declared ones.
fn off_plan(c: &ActionChunk) -> f64 {
    corridor_testkit::plan::off_plan((0..c.t as usize).map(|i| (c.dpos(i), c.dp(i))))
}

/// The bound leaves the honest shipped policy alone: `corridor-policy` with the shipped bundle
/// against the executor on MuJoCo (lockstep, 20 pick-and-place episodes, the first 5 those of `make demo`), every
/// chunk read off the chunk service: none is refused as `plan_mismatch`, and the farthest any
/// of them commands off its own declared plan is under half the 20 mm bound.
#[test]
fn the_shipped_policy_stays_far_inside_the_plan_bound() {
    let prefix = unique_prefix("honest");
    let dir = test_dir(&prefix);
    let summary = dir.join("summary.json");
    let bundle = corridor_tests::workspace_root().join("model/bundles/default");
    let watch = Watch::new(&prefix, "honest-watch");
    let chunks = watch.services.chunk_subscriber().expect("chunk reader");
    let log = |name: &str| std::fs::File::create(dir.join(name)).map(std::process::Stdio::from).unwrap_or_else(|_| std::process::Stdio::null());
    let mut ex = Proc::spawn(
        "executor",
        std::process::Command::new(corridor_tests::workspace_bin("corridor-executor"))
            .args(["--plant", "mujoco", "--task", "pick_place", "--episodes", "20", "--seed", "0", "--clock", "sim", "--prefix", &prefix])
            .arg("--bundle")
            .arg(&bundle)
            .arg("--summary-json")
            .arg(&summary)
            .stdin(std::process::Stdio::null())
            .stdout(log("executor.out"))
            .stderr(log("executor.err")),
    );
    let mut policy = Proc::spawn(
        "policy",
        std::process::Command::new(corridor_tests::workspace_bin("corridor-policy"))
            .args(["--mode", "onnx", "--lockstep", "--prefix", &prefix])
            .arg("--bundle")
            .arg(&bundle)
            .stdin(std::process::Stdio::null())
            .stdout(log("policy.out"))
            .stderr(log("policy.err")),
    );
    let (mut seen, mut worst) = (0u64, 0.0f64);
    let t0 = Instant::now();
    let status = loop {
        while let Ok(Some(c)) = chunks.try_receive() {
            seen += 1;
            worst = worst.max(off_plan(&c));
        }
        if let Some(st) = ex.try_wait() {
            break st;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "20 episodes within 300 s");
        std::thread::sleep(Duration::from_millis(1));
    };
    while let Ok(Some(c)) = chunks.try_receive() {
        seen += 1;
        worst = worst.max(off_plan(&c));
    }
    policy.terminate(BOUND).expect("policy stops");
    assert!(status.success(), "executor exit {status:?}");
    let js: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary written")).expect("summary JSON");
    let accepted = js["chunks_accepted"].as_u64().expect("chunks_accepted");
    eprintln!("shipped policy: {seen} chunks read, {accepted} accepted; farthest commanded off its declared plan {:.2} mm; faults {}", worst * 1e3, js["faults"]);
    assert_eq!(js["faults"]["plan_mismatch"].as_u64().unwrap_or(0), 0, "an honest chunk was refused");
    assert!(accepted > 0 && seen >= accepted, "every accepted chunk was read ({seen} read, {accepted} accepted)");
    assert!(worst <= 0.010, "the shipped policy commands {:.1} mm off its declared plan: close to the 20 mm bound", worst * 1e3);
}
