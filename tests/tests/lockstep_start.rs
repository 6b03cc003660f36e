//! A lockstep run is reproducible whenever its policy starts: `corridor-executor --clock sim`
//! holds simulated time until a policy is connected, so a policy process that comes up seconds
//! after the executor (a cold ONNX Runtime start on a loaded machine) gives the same episodes as
//! one that was up first. Before the executor waited, the first observation went out to no one
//! and the first episode ran on a later chunk (a different episode, once with a corridor stop).
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use corridor_tests::{test_dir, unique_prefix, workspace_bin, Proc};

const BOUND: Duration = Duration::from_secs(120);

fn executor(prefix: &str, dir: &Path, tag: &str) -> Proc {
    Proc::spawn(
        tag,
        Command::new(workspace_bin("corridor-executor"))
            .args(["--plant", "mujoco", "--task", "reach", "--episodes", "2", "--seed", "7", "--clock", "sim", "--prefix", prefix])
            .arg("--summary-json")
            .arg(dir.join(format!("{tag}.json")))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
}

/// The scripted expert as `corridor run` starts a lockstep policy: answering requests only.
fn policy(prefix: &str) -> Proc {
    Proc::spawn(
        "policy",
        Command::new(workspace_bin("corridor-policy")).args(["--mode", "expert", "--lockstep", "--prefix", prefix]).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::null()),
    )
}

/// Per-episode (success, chunks, stops, duration, stop times) of a run summary.
fn episodes(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let v: serde_json::Value = serde_json::from_str(&text).expect("summary JSON");
    let eps = v["episodes"].as_array().expect("episodes");
    eps.iter().map(|e| format!("success {} chunks {} stops {} duration_s {} stop_times_s {}", e["success"], e["chunks"], e["stops"], e["duration_s"], e["stop_times_s"])).collect()
}

#[test]
fn a_policy_that_starts_late_gives_the_same_lockstep_episodes() {
    // Policy first (the usual order).
    let prefix = unique_prefix("lsfirst");
    let dir = test_dir(&prefix);
    let mut pol = policy(&prefix);
    std::thread::sleep(Duration::from_millis(500));
    let mut ex = executor(&prefix, &dir, "executor");
    assert!(ex.wait_timeout(BOUND).expect("executor finishes").success());
    pol.terminate(BOUND).expect("policy stops");
    let first = episodes(&dir.join("executor.json"));

    // Executor first; the policy three seconds later.
    let prefix = unique_prefix("lslate");
    let dir = test_dir(&prefix);
    let mut ex = executor(&prefix, &dir, "executor");
    std::thread::sleep(Duration::from_secs(3));
    assert!(ex.try_wait().is_none(), "the executor waits for its policy");
    let mut pol = policy(&prefix);
    assert!(ex.wait_timeout(BOUND).expect("executor finishes").success());
    pol.terminate(BOUND).expect("policy stops");
    let late = episodes(&dir.join("executor.json"));

    assert_eq!(first.len(), 2, "{first:?}");
    assert_eq!(first, late, "the late policy changed the episodes");
}
