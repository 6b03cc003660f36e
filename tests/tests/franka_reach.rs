//! The executor on a Franka end to end: the real `corridor-executor --robot franka` against
//! franky-sim (a simulator of the libfranka protocol, from `.venv-franka`: `make setup-franka`)
//! on a loopback address of its own, with `corridor-policy --mode expert`.
//!
//! * reach episodes (the task library's scenes for seeds 1000…, the arm moved to each start
//!   posture, success from the FK of the measured joints) all succeed, and the summary reports
//!   the robot link;
//! * franky-sim SIGKILLed mid-episode: the executor stops with one clear error line and a
//!   non-zero exit;
//! * pick_place with the cube and bin in franky-sim's scene (scripts/franky_objects.py, its
//!   side channel telling the executor where the cube is) and the Franka Hand: the scripted
//!   expert grasps the cube and drops it in the bin;
//! * a reflex (from a stand-in robot, `franka-stand-in`: franky-sim has none) stops the
//!   executor under `plant_error` and latches it; the robot's error is recovered only after the
//!   operator's reset, and the next episode then runs.
//!
//! One at a time: franky-sim is a 1 kHz Python loop on a shared machine.
#![allow(clippy::unwrap_used, dead_code)]

#[path = "../../franka/tests/common/mod.rs"]
mod franky;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use corridor_tests::{line_reader, spawn_policy, test_dir, unique_prefix, workspace_bin, Proc};
use franky::{host, serial, FrankySim};

/// `corridor-executor --robot franka` at `host`: `episodes` of `task` from seed 1000, then `extra`.
fn executor(host: &str, prefix: &str, dir: &Path, task: &str, episodes: u32, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(workspace_bin("corridor-executor"));
    cmd.args(["--robot", "franka", "--franka-host", host, "--franka-state-timeout-ms", "500", "--task", task, "--seed", "1000", "--prefix", prefix])
        .args(["--episodes", &episodes.to_string()])
        .args(extra)
        .arg("--summary-json")
        .arg(dir.join("summary.json"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(dir.join("executor.err")).map(Stdio::from).unwrap_or_else(|_| Stdio::null()));
    Proc::spawn("executor", &mut cmd)
}

/// What a finished executor left: its exit, stdout lines and stderr.
struct Finished {
    status: std::process::ExitStatus,
    out: Vec<String>,
    err: String,
}

impl Finished {
    /// Waits (at most 120 s) for `ex` to end.
    fn wait(mut ex: Proc, dir: &Path) -> Self {
        let lines = line_reader(ex.take_stdout().unwrap());
        let status = ex.wait_timeout(Duration::from_secs(120)).unwrap();
        let out: Vec<String> = lines.try_iter().collect();
        let err = std::fs::read_to_string(dir.join("executor.err")).unwrap_or_default();
        Self { status, out, err }
    }

    fn episodes(&self) -> Vec<&String> {
        self.out.iter().filter(|l| l.starts_with("episode ")).collect()
    }
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn reach_episodes_on_franky_sim_succeed() {
    let _g = serial();
    let sim = FrankySim::start(&host(1));
    let prefix = unique_prefix("franka_reach");
    let dir = test_dir(&prefix);
    let _policy = spawn_policy(&prefix, &dir, "policy");
    let run = Finished::wait(executor(&sim.host, &prefix, &dir, "reach", 3, &[]), &dir);
    let (status, out, err) = (run.status, &run.out, &run.err);
    assert!(status.success(), "executor failed ({status}):\n{}\n{err}", out.join("\n"));
    let episodes = run.episodes();
    eprintln!("{}", out.join("\n"));
    assert_eq!(episodes.len(), 3, "{out:?}");
    assert!(episodes.iter().all(|l| l.contains("SUCCESS")), "{episodes:?}");
    let s = summary(&dir);
    assert_eq!(s["success_rate"], 1.0);
    let link = &s["robot_link"];
    let rate = link["command_success_rate"].as_f64().unwrap();
    // Loose bound: franky-sim and this test share 2 cores with other builds.
    assert!(rate > 0.9, "command success rate {rate}");
    let excess = link["stream_excess"].as_array().unwrap();
    assert!(excess.iter().all(|x| x.as_u64() == Some(0)), "commands a real FR3 would refuse (position, velocity, acceleration, jerk): {link}");
}

#[test]
fn franky_sim_killed_mid_episode_stops_the_executor_with_a_clear_error() {
    let _g = serial();
    let mut sim = FrankySim::start(&host(2));
    let prefix = unique_prefix("franka_kill");
    let dir = test_dir(&prefix);
    let _policy = spawn_policy(&prefix, &dir, "policy");
    let mut ex = executor(&sim.host, &prefix, &dir, "reach", 50, &[]);
    let lines = line_reader(ex.take_stdout().unwrap());
    // The first episode done, then 2 s on: the next one's chunks (after its ~1.5 s move to the
    // start posture) on a quiet machine, its move on a loaded one. Kill the robot there.
    let first = lines.recv_timeout(Duration::from_secs(60)).expect("a first episode");
    assert!(first.starts_with("episode 0"), "{first}");
    std::thread::sleep(Duration::from_millis(2000));
    sim.kill();
    let t0 = Instant::now();
    let status = ex.wait_timeout(Duration::from_secs(10)).unwrap();
    let dt = t0.elapsed();
    let err = std::fs::read_to_string(dir.join("executor.err")).unwrap_or_default();
    let last = err.lines().last().unwrap_or_default();
    eprintln!("after the kill: exit {status} in {dt:?}: {last}");
    assert!(!status.success() && status.code() == Some(2), "exit {status}");
    assert!(last.starts_with("corridor-executor: error: episode 1: "), "{err}");
    assert!(last.contains("the link to the Franka was lost") || last.contains("moving to the start posture"), "{last}");
    assert!(last.contains("the robot closed the connection") || last.contains("no robot state"), "{last}");
    assert!(dt < Duration::from_secs(3), "{dt:?}");
}

/// The stand-in robot on a loopback address of its own, raising one reflex after `reflex_after`
/// commands; returns it and the line reader of its stdout (past its `LISTENING` line).
fn stand_in(ip: &str, reflex_after: u32) -> (Proc, std::sync::mpsc::Receiver<String>) {
    let mut cmd = Command::new(workspace_bin("franka-stand-in"));
    cmd.args(["--ip", ip, "--reflex-after", &reflex_after.to_string()]).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::inherit());
    let mut p = Proc::spawn("franka-stand-in", &mut cmd);
    let lines = line_reader(p.take_stdout().unwrap());
    let first = lines.recv_timeout(Duration::from_secs(10)).expect("the stand-in listening");
    assert!(first.starts_with("LISTENING"), "{first}");
    (p, lines)
}

fn robot_error_run(ip: &str, reset_each_episode: bool) -> (Vec<String>, serde_json::Value, String) {
    let _g = serial();
    // About 1.5 s in: during the first episode's move to its start posture or its chunks.
    let (mut robot, robot_lines) = stand_in(ip, 1500);
    let prefix = unique_prefix(if reset_each_episode { "franka_reflex_reset" } else { "franka_reflex" });
    let dir = test_dir(&prefix);
    let _policy = spawn_policy(&prefix, &dir, "policy");
    let extra: &[&str] = if reset_each_episode { &["--reset-latch-each-episode"] } else { &[] };
    let run = Finished::wait(executor(ip, &prefix, &dir, "reach", 2, extra), &dir);
    eprintln!("exit {}\n{}\n{}", run.status, run.out.join("\n"), run.err);
    let done = robot_lines.recv_timeout(Duration::from_secs(10)).expect("the stand-in's DONE line");
    let _ = robot.wait_timeout(Duration::from_secs(5));
    let s = summary(&dir);
    (run.episodes().into_iter().cloned().collect(), s, done)
}

fn plant_errors(s: &serde_json::Value) -> u64 {
    s["faults"]["plant_error"].as_u64().unwrap_or_else(|| panic!("no plant_error count in {}", s["faults"]))
}

#[test]
fn a_reflex_latches_the_executor_and_the_next_episode_runs_after_the_operators_reset() {
    let (episodes, s, done) = robot_error_run("127.0.43.1", true);
    assert_eq!(episodes.len(), 2, "{episodes:?}");
    assert!(!episodes[0].contains("SUCCESS") && episodes[0].contains("latched"), "{}", episodes[0]);
    assert!(episodes[1].contains("SUCCESS"), "{}", episodes[1]);
    assert_eq!(plant_errors(&s), 1, "{}", s["faults"]);
    assert_eq!(done, "DONE reflexes 1 recoveries 1");
}

#[test]
fn without_the_operators_reset_a_reflex_is_never_recovered() {
    let (episodes, s, done) = robot_error_run("127.0.43.2", false);
    assert_eq!(episodes.len(), 2, "{episodes:?}");
    assert!(episodes.iter().all(|l| !l.contains("SUCCESS") && l.contains("latched")), "{episodes:?}");
    assert_eq!(plant_errors(&s), 1, "{}", s["faults"]);
    assert_eq!(done, "DONE reflexes 1 recoveries 0");
}

#[test]
fn pick_place_on_franky_sim_with_its_cube_and_bin_succeeds() {
    let _g = serial();
    let h = host(3);
    let sim = FrankySim::start_with_objects(&h, 47011);
    let prefix = unique_prefix("franka_pick");
    let dir = test_dir(&prefix);
    // The expert at its default trigger: with `--threshold 1.0` (spawn_policy's) it re-plans on
    // every observation, which franky-sim's tracking lag makes a stream of corrections.
    let mut pcmd = Command::new(workspace_bin("corridor-policy"));
    pcmd.args(["--mode", "expert", "--prefix", &prefix])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("policy.err")).map(Stdio::from).unwrap());
    let _policy = Proc::spawn("policy", &mut pcmd);
    let objects = format!("{}:47011", sim.host);
    let run = Finished::wait(executor(&sim.host, &prefix, &dir, "pick_place", 1, &["--franka-objects", &objects]), &dir);
    let (status, out, err) = (run.status, &run.out, &run.err);
    eprintln!("{}", out.join("\n"));
    assert!(status.success(), "executor failed ({status}):\n{}\n{err}", out.join("\n"));
    let episodes = run.episodes();
    assert_eq!(episodes.len(), 1, "{out:?}");
    assert!(episodes[0].contains("SUCCESS"), "the cube did not end in the bin: {}\n{err}", episodes[0]);
    let s = summary(&dir);
    let excess = s["robot_link"]["stream_excess"].as_array().unwrap();
    assert!(excess.iter().all(|x| x.as_u64() == Some(0)), "{}", s["robot_link"]);
}
