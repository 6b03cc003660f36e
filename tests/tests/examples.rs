//! The numbered examples work together as documented: example 01 (the executor on an
//! out-of-tree arm), 02 (a policy process publishing chunks) and 03 (a telemetry reader) on
//! one private prefix. The executor must execute the chunks (Nominal, chunks accepted, no
//! fault) and the reader must see it do so.
use std::process::{Command, Stdio};
use std::time::Duration;

use corridor_tests::{unique_prefix, workspace_bin, Proc};

fn example(name: &str) -> std::path::PathBuf {
    // `cargo test` builds the examples into target/<profile>/examples.
    let bin = workspace_bin("corridor-executor");
    let dir = bin.parent().map(|d| d.join("examples")).unwrap_or_default();
    let p = dir.join(name);
    assert!(p.is_file(), "example {name} not built in {} (cargo build -p corridor-executor-app --examples)", dir.display());
    p
}

#[test]
fn examples_01_02_03_drive_an_out_of_tree_arm() {
    let prefix = unique_prefix("examples");
    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let summary = dir.join("summary.json");
    let mut arm = Proc::spawn(
        "01_own_arm",
        Command::new(example("01_own_arm"))
            .args(["--prefix", &prefix, "--seconds", "6", "--clock", "wall", "--output", "jsonl"])
            .arg("--summary-json")
            .arg(&summary)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit()),
    );
    std::thread::sleep(Duration::from_millis(300));
    let mut reader = Proc::spawn("03_read_telemetry", Command::new(example("03_read_telemetry")).args(["--prefix", &prefix, "--seconds", "5"]).stdout(Stdio::piped()));
    // The policy outlives the executor's run: a policy that leaves while the executor runs is
    // noticed and counted (`policy_gone`), which this run is not about.
    let mut policy = Proc::spawn("02_publish_chunks", Command::new(example("02_publish_chunks")).args(["--prefix", &prefix, "--seconds", "7"]).stdout(Stdio::null()));
    assert!(policy.wait_timeout(Duration::from_secs(20)).expect("policy exits").success());
    assert!(arm.wait_timeout(Duration::from_secs(20)).expect("executor exits").success());
    let out = reader.take_stdout().expect("reader stdout");
    assert!(reader.wait_timeout(Duration::from_secs(20)).expect("reader exits").success());
    let text = std::io::read_to_string(out).expect("reader output");
    assert!(text.contains("state nominal"), "the telemetry reader saw the arm execute chunks:\n{text}");

    let s: corridor_process::RunSummary = serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary written")).expect("typed summary");
    assert!(s.chunks_accepted >= 5, "chunks executed: {}", s.chunks_accepted);
    assert!(s.faults.is_empty(), "no rejection or fault: {:?}", s.faults);
    assert_eq!(s.transitions_into.get("nominal"), Some(&1), "one continuous motion: {:?}", s.transitions_into);
}
