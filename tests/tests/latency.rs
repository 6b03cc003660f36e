//! A slow policy in lockstep: the shipped model at 300 ms of simulated inference latency with
//! real-time chunking drives pick-and-place through `corridor run` to success without a latch.
//! The executor held each chunk until its simulated arrival (it measured the 300 ms as six
//! chunk steps and reported them), and the policy froze those steps of the plan in force.
use std::process::{Command, Stdio};
use std::time::Duration;

use corridor_tests::{unique_prefix, workspace_bin, workspace_root, Proc};

#[test]
fn pick_place_at_300_ms_with_real_time_chunking_succeeds_without_a_latch() {
    let out = std::env::temp_dir().join(unique_prefix("latency"));
    let root = workspace_root();
    let mut p = Proc::spawn(
        "corridor",
        Command::new(workspace_bin("corridor"))
            .current_dir(&root)
            .args(["run", "--verbose", "--policy", "onnx", "--bundle", "model/bundles/default", "--task", "pick_place", "--episodes", "2", "--seed", "1000"])
            .args(["--policy-arg=--latency-ms=300", "--policy-arg=--chunking=rtc"])
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let err = p.take_stderr().expect("stderr");
    let reader = std::thread::spawn(move || std::io::read_to_string(err).unwrap_or_default());
    let st = p.wait_timeout(Duration::from_secs(600)).expect("corridor run ends");
    let log = reader.join().unwrap_or_default();
    assert!(st.success(), "corridor run: {st:?}\n{}", tail(&log));
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary.json")).expect("JSON");
    let ex = &summary["executor"];
    let eps = ex["episodes"].as_array().expect("episodes");
    assert_eq!(eps.len(), 2);
    assert!(eps.iter().all(|e| e["success"] == true), "every episode succeeds: {eps:?}");
    assert_eq!(ex["transitions_into"]["latched"], 0, "no latch");
    // The policy's closing line: what it froze, and the delay the executor reported.
    let stopped = log.lines().find(|l| l.contains("policy stopped")).unwrap_or_else(|| panic!("no closing line of the policy:\n{}", tail(&log)));
    assert!(stopped.contains("\"delay_steps_max\":6"), "300 ms of 50 ms steps, measured by the executor: {stopped}");
    let frozen = field(stopped, "\"chunks_frozen\":");
    assert!(frozen >= 4, "chunks with a frozen prefix: {frozen}\n{stopped}");
    assert!(!stopped.contains("frozen_mismatch"), "{stopped}");
}

fn field(line: &str, key: &str) -> u64 {
    line.split(key).nth(1).and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next()).and_then(|d| d.parse().ok()).unwrap_or(0)
}

fn tail(log: &str) -> String {
    let lines: Vec<&str> = log.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}
