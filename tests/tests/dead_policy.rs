//! A dead policy is noticed: the real `corridor-executor` (kinematic mock plant) and
//! `corridor-policy --mode expert`, the policy SIGKILLed mid-episode, watched from outside.
//!
//! * lockstep, executor started alone: it logs one line, counts `policy_gone`, brings the arm
//!   to rest and exits with code 3 within about a second of the kill (before, each request
//!   waited `--chunk-wait-ms` in silence, episode after episode); with `--policy-lost wait` it
//!   holds instead and resumes when a new policy starts;
//! * wall clock: the arm is braking within 200 ms of the kill (before, it ran on the last plan
//!   until `stale_after_ms`, 2 s); with `on_policy_lost = "finish_chunk"` it completes the
//!   accepted plan and holds, without braking.
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use corridor::{Observation, Telemetry};
use corridor_ipc::time::monotonic_ns;
use corridor_tests::{fault, nonzero_faults, spawn_executor, spawn_policy, state, test_dir, unique_prefix, workspace_bin, Proc, Watch};

const BOUND: Duration = Duration::from_secs(30);

fn log_file(dir: &Path, name: &str) -> Stdio {
    std::fs::File::create(dir.join(name)).map(Stdio::from).unwrap_or_else(|_| Stdio::null())
}

fn lockstep_executor(prefix: &str, dir: &Path, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(workspace_bin("corridor-executor"));
    cmd.args(["--plant", "mock", "--task", "pick_place", "--episodes", "1000", "--clock", "sim", "--prefix", prefix])
        .args(extra)
        .arg("--summary-json")
        .arg(dir.join("summary.json"))
        .stdin(Stdio::null())
        .stdout(log_file(dir, "executor.out"))
        .stderr(log_file(dir, "executor.err"));
    Proc::spawn("executor", &mut cmd)
}

/// The expert as `corridor run` starts a lockstep policy: answering requests only.
fn lockstep_policy(prefix: &str, dir: &Path, tag: &str) -> Proc {
    let mut cmd = Command::new(workspace_bin("corridor-policy"));
    cmd.args(["--mode", "expert", "--lockstep", "--prefix", prefix]).stdin(Stdio::null()).stdout(log_file(dir, &format!("{tag}.out"))).stderr(log_file(dir, &format!("{tag}.err")));
    Proc::spawn(tag, &mut cmd)
}

fn speed(o: &Observation) -> f64 {
    o.qd[..7].iter().fold(0.0f64, |m, v| m.max(v.abs()))
}

fn at_rest(o: &Observation) -> bool {
    speed(o) < 1e-2
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

/// Waits until the executor is moving on the policy's chunks (Nominal, at least `n` more
/// chunks accepted, the arm not still): a kill then lands mid-motion.
fn moving(watch: &mut Watch, n: u64, what: &str) -> Telemetry {
    let base = watch.last.map(|t| t.chunks_accepted).unwrap_or(0);
    watch.until(BOUND, what, |t| t.state == state::NOMINAL && t.chunks_accepted >= base + n).expect("nominal");
    corridor_tests::wait_for(BOUND, "the arm moving", || {
        watch.pump();
        let t = watch.last?;
        let o = *watch.observations.last()?;
        (t.state == state::NOMINAL && speed(&o) > 0.05).then_some(t)
    })
    .expect("moving")
}

#[test]
fn lockstep_a_killed_policy_ends_the_run_at_rest_within_a_second_or_two() {
    let prefix = unique_prefix("deadls");
    let dir = test_dir(&prefix);
    let mut watch = Watch::new(&prefix, "dead-watch");
    let mut ex = lockstep_executor(&prefix, &dir, &[]);
    let mut pol = lockstep_policy(&prefix, &dir, "policy");
    let t = moving(&mut watch, 5, "lockstep episodes on the policy's chunks");
    let gone0 = t.faults[fault::POLICY_GONE];
    let stops0 = t.transitions_into[state::STOPPING as usize];
    let killed = Instant::now();
    pol.signal(libc::SIGKILL);
    pol.wait_timeout(BOUND).expect("killed policy reaped");
    let st = ex.wait_timeout(Duration::from_secs(20)).expect("the executor ends the run by itself");
    let took = killed.elapsed();
    watch.pump();
    let err = std::fs::read_to_string(dir.join("executor.err")).unwrap_or_default();
    let t = watch.last.expect("telemetry");
    let o = *watch.observations.last().expect("observations");
    // The kill may land at an episode's end (the arm already at rest): then no brake.
    let braked = t.transitions_into[state::STOPPING as usize] > stops0;
    eprintln!(
        "lockstep: killed → exit {st} after {:.0} ms; braked: {braked}; last state {}, arm speed {:.4} rad/s at the last observation; faults {:?}",
        took.as_secs_f64() * 1e3,
        state::name(t.state),
        speed(&o),
        nonzero_faults(&t)
    );
    assert_eq!(st.code(), Some(3), "a lost policy ends the run with exit code 3; stderr:\n{err}");
    assert!(took < Duration::from_secs(2), "noticed in {took:?}, not within ~1–2 s");
    assert_eq!(t.faults[fault::POLICY_GONE], gone0 + 1, "counted once");
    assert_eq!(t.faults[fault::STALE], 0, "noticed as gone, not as stale");
    // Holding: the brake reached rest (the state machine's at-rest test, `rest_velocity`).
    assert!(matches!(t.state, state::HOLDING | state::IDLE | state::LATCHED), "the run ended with the arm at rest, not {}", state::name(t.state));
    let gone_lines = err.lines().filter(|l| l.contains("policy gone")).count();
    assert_eq!(gone_lines, 1, "one line says the policy is gone:\n{err}");
    assert!(err.contains("ending the run"), "{err}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary written")).expect("summary JSON");
    assert_eq!(summary["faults"]["policy_gone"], 1, "the summary counts it: {}", summary["faults"]);
}

#[test]
fn lockstep_with_policy_lost_wait_holds_then_resumes_on_a_new_policy() {
    let prefix = unique_prefix("waitls");
    let dir = test_dir(&prefix);
    let mut watch = Watch::new(&prefix, "wait-watch");
    let mut ex = lockstep_executor(&prefix, &dir, &["--policy-lost", "wait"]);
    let mut pol = lockstep_policy(&prefix, &dir, "policy-0");
    let t = moving(&mut watch, 5, "lockstep episodes on the first policy");
    let gone0 = t.faults[fault::POLICY_GONE];
    pol.signal(libc::SIGKILL);
    pol.wait_timeout(BOUND).expect("killed policy reaped");
    let t = watch.until(BOUND, "policy_gone counted, arm held", |t| t.faults[fault::POLICY_GONE] > gone0 && matches!(t.state, state::HOLDING | state::IDLE)).expect("held");
    std::thread::sleep(Duration::from_secs(2));
    assert!(ex.try_wait().is_none(), "--policy-lost wait: the executor waits for a new policy");
    watch.pump();
    assert!(matches!(watch.last.expect("telemetry").state, state::HOLDING | state::IDLE), "at rest while waiting");
    let accepted = t.chunks_accepted;
    let mut pol = lockstep_policy(&prefix, &dir, "policy-1");
    let started = Instant::now();
    let t = watch.until(BOUND, "resumed on the new policy", |t| t.state == state::NOMINAL && t.chunks_accepted >= accepted + 3).expect("resumes");
    eprintln!("lockstep wait: resumed {:.0} ms after the new policy started; faults {:?}", started.elapsed().as_secs_f64() * 1e3, nonzero_faults(&t));
    assert_eq!(t.faults[fault::POLICY_GONE], gone0 + 1);
    let err = std::fs::read_to_string(dir.join("executor.err")).unwrap_or_default();
    assert!(err.contains("holding simulated time until a policy connects"), "{err}");
    pol.terminate(BOUND).expect("policy stops");
    let st = ex.terminate(BOUND).expect("executor stops on SIGTERM");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
}

/// Observations after `from_ns` until one shows the arm at rest (pumping until it comes).
fn first_at_rest(watch: &mut Watch, from_ns: u64) -> Observation {
    corridor_tests::wait_for(BOUND, "an observation at rest", || {
        watch.pump();
        watch.observations.iter().find(|o| o.time_ns >= from_ns && at_rest(o)).copied()
    })
    .expect("at rest")
}

/// Kills the policy mid-motion (retrying when an episode boundary came in between) and
/// returns (kill time, telemetry and observations after it, telemetry before it).
fn kill_mid_motion(prefix: &str, dir: &Path, watch: &mut Watch) -> (u64, Telemetry, Observation, Proc) {
    for attempt in 0..5 {
        let mut pol = spawn_policy(prefix, dir, &format!("policy-{attempt}"));
        let t = moving(watch, 3, "nominal with chunks");
        let before = *watch.observations.last().expect("obs");
        let kill_ns = monotonic_ns();
        pol.signal(libc::SIGKILL);
        pol.wait_timeout(BOUND).expect("killed policy reaped");
        let idle0 = t.transitions_into[state::IDLE as usize];
        let gone0 = t.faults[fault::POLICY_GONE];
        let after = watch.until(BOUND, "policy_gone counted", |x| x.faults[fault::POLICY_GONE] > gone0 || x.transitions_into[state::IDLE as usize] > idle0).expect("noticed");
        if after.transitions_into[state::IDLE as usize] > idle0 {
            eprintln!("attempt {attempt}: the episode ended around the kill; again");
            continue;
        }
        return (kill_ns, t, before, pol);
    }
    panic!("no kill landed mid-motion in 5 attempts");
}

/// A wall-clock executor with `config`, watched, its policy killed mid-motion: (executor,
/// watch, log folder, kill time, telemetry and observation before the kill).
fn wall_killed(tag: &str, config: &str) -> (Proc, Watch, std::path::PathBuf, u64, Telemetry, Observation) {
    let prefix = unique_prefix(tag);
    let dir = test_dir(&prefix);
    let cfg = dir.join("executor.toml");
    std::fs::write(&cfg, config).expect("config");
    let mut watch = Watch::new(&prefix, "wall-watch");
    let ex = spawn_executor(&prefix, &cfg, &dir, "executor", None);
    watch.until(BOUND, "executor telemetry", |_| true).expect("executor up");
    let (kill_ns, t0, before, _pol) = kill_mid_motion(&prefix, &dir, &mut watch);
    (ex, watch, dir, kill_ns, t0, before)
}

#[test]
fn wall_clock_a_killed_policy_stops_the_arm_within_200_ms() {
    // The default stale_after_ms (2 s): what stopped the arm before.
    let (mut ex, mut watch, dir, kill_ns, t0, before) = wall_killed("deadwall", "[fallback]\nlatch_after = 100000\n");
    let rest = watch.until(BOUND, "holding after the kill", |t| t.state == state::HOLDING && t.faults[fault::POLICY_GONE] > t0.faults[fault::POLICY_GONE]).expect("holds");
    let stopping = watch.telemetry.iter().find(|t| t.time_ns >= kill_ns && t.transitions_into[state::STOPPING as usize] > t0.transitions_into[state::STOPPING as usize]).copied().expect("went through stopping");
    let still = first_at_rest(&mut watch, kill_ns);
    let to_stopping_ms = (stopping.time_ns - kill_ns) as f64 * 1e-6;
    let to_rest_ms = (still.time_ns - kill_ns) as f64 * 1e-6;
    let travelled = dist(before.ee_pos, still.ee_pos);
    eprintln!(
        "wall clock, stop: braking {to_stopping_ms:.0} ms after the kill (telemetry every 50 ms: an upper bound), at rest {to_rest_ms:.0} ms after it, {:.1} mm travelled from the last observation before the kill (moving at {:.2} rad/s); faults {:?}",
        travelled * 1e3,
        speed(&before),
        nonzero_faults(&rest)
    );
    assert!(to_stopping_ms <= 200.0, "braking {to_stopping_ms:.0} ms after the kill");
    assert_eq!(rest.faults[fault::POLICY_GONE], t0.faults[fault::POLICY_GONE] + 1, "counted once");
    assert_eq!(rest.faults[fault::STALE], t0.faults[fault::STALE], "stopped as gone before it went stale");
    assert!(to_rest_ms < 1000.0, "at rest {to_rest_ms:.0} ms after the kill");
    let err = std::fs::read_to_string(dir.join("executor.err")).unwrap_or_default();
    assert!(err.contains("policy gone"), "{err}");
    let st = ex.terminate(BOUND).expect("executor stops on SIGTERM");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
}

#[test]
fn wall_clock_finish_chunk_completes_the_accepted_plan_then_holds() {
    // The stale limit still bounds a finished plan: long enough here for the expert's plans.
    let (mut ex, mut watch, _dir, kill_ns, t0, before) = wall_killed("finwall", "on_policy_lost = \"finish_chunk\"\nstale_after_ms = 10000.0\n[fallback]\nlatch_after = 100000\n");
    let held = watch.until(BOUND, "holding after the plan ran out", |t| t.state == state::HOLDING).expect("holds");
    let still = first_at_rest(&mut watch, kill_ns);
    let to_rest_ms = (still.time_ns - kill_ns) as f64 * 1e-6;
    eprintln!(
        "wall clock, finish_chunk: the plan ran out and the arm held {to_rest_ms:.0} ms after the kill, {:.1} mm travelled after it; faults {:?}, transitions {:?}",
        dist(before.ee_pos, still.ee_pos) * 1e3,
        nonzero_faults(&held),
        held.transitions_into
    );
    assert_eq!(held.faults[fault::POLICY_GONE], t0.faults[fault::POLICY_GONE] + 1, "counted once");
    assert_eq!(held.transitions_into[state::STOPPING as usize], t0.transitions_into[state::STOPPING as usize], "no brake: the plan was finished (Nominal → Holding is the plan running out)");
    assert_eq!(held.faults[fault::STALE], t0.faults[fault::STALE]);
    assert!(at_rest(&still));
    let st = ex.terminate(BOUND).expect("executor stops on SIGTERM");
    assert!(st.code() == Some(130) || st.success(), "executor exit {st:?}");
}
