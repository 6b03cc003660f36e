//! `corridor run` supervises both processes: a policy that exits (here: a missing bundle) ends
//! the run within seconds, non-zero, with the policy's own error line on stderr; so does a
//! policy that never sends a chunk.
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use corridor_tests::{unique_prefix, workspace_bin, Proc};

fn corridor_run(args: &[&str]) -> (std::process::ExitStatus, String, Duration) {
    let out = std::env::temp_dir().join(unique_prefix("cli"));
    let t0 = Instant::now();
    let mut p = Proc::spawn(
        "corridor",
        Command::new(workspace_bin("corridor")).arg("run").args(args).arg("--out").arg(&out).stdout(Stdio::null()).stderr(Stdio::piped()).env("RUST_LOG", "warn"),
    );
    let err = p.take_stderr().expect("stderr");
    let reader = std::thread::spawn(move || std::io::read_to_string(err).unwrap_or_default());
    let st = p.wait_timeout(Duration::from_secs(90)).expect("corridor run ends");
    (st, reader.join().unwrap_or_default(), t0.elapsed())
}

#[test]
fn a_missing_bundle_is_refused_before_anything_starts() {
    let (st, err, took) = corridor_run(&["--policy", "onnx", "--bundle", "/nonexistent/bundle", "--task", "reach", "--episodes", "3"]);
    assert!(!st.success(), "non-zero exit: {st:?}\n{err}");
    assert!(took < Duration::from_secs(10), "{took:?}");
    assert!(err.contains("/nonexistent/bundle") && err.contains("manifest.toml"), "{err}");
}

#[test]
fn a_policy_that_dies_ends_the_run_with_its_error() {
    // A bundle whose manifest is fine (the executor starts) but whose graphs are missing: the
    // policy process exits with an error at load.
    let dir = std::env::temp_dir().join(unique_prefix("graphless-bundle"));
    std::fs::create_dir_all(&dir).expect("dir");
    let root = corridor_tests::workspace_root();
    std::fs::copy(root.join("model/bundles/default/manifest.toml"), dir.join("manifest.toml")).expect("manifest");
    let bundle = dir.display().to_string();
    let (st, err, took) = corridor_run(&["--policy", "onnx", "--bundle", &bundle, "--task", "reach", "--episodes", "3"]);
    assert!(!st.success(), "non-zero exit: {st:?}\n{err}");
    assert!(took < Duration::from_secs(30), "ended within seconds: {took:?}");
    assert!(err.contains("corridor-policy exited"), "the run says the policy died:\n{err}");
    assert!(err.contains("encoder.onnx") || err.contains(".onnx"), "the policy's own error line is shown:\n{err}");
}

#[test]
fn a_policy_that_never_answers_ends_the_run() {
    // A policy that is up but silent, modelled by a zero connect timeout: no chunk can have
    // arrived yet when the run checks.
    let (st, err, took) = corridor_run(&["--policy", "expert", "--task", "reach", "--episodes", "1", "--connect-timeout-s", "0.0"]);
    assert!(!st.success(), "non-zero exit: {st:?}\n{err}");
    assert!(took < Duration::from_secs(30), "{took:?}");
    assert!(err.contains("sent no chunk"), "{err}");
}

/// Logs that do not go to a terminal carry no ANSI colour codes (they went into log files).
#[test]
fn logs_off_a_terminal_have_no_colour_codes() {
    let prefix = unique_prefix("ansi");
    let mut ex = Proc::spawn(
        "corridor-executor",
        Command::new(workspace_bin("corridor-executor")).args(["--plant", "mock", "--clock", "wall", "--episodes", "1", "--task", "reach", "--prefix", &prefix]).env("RUST_LOG", "info").stdout(Stdio::null()).stderr(Stdio::piped()),
    );
    let err = ex.take_stderr().expect("stderr");
    let reader = std::thread::spawn(move || std::io::read_to_string(err).unwrap_or_default());
    std::thread::sleep(Duration::from_millis(800));
    ex.signal(libc::SIGINT);
    let _ = ex.wait_timeout(Duration::from_secs(20));
    let text = reader.join().unwrap_or_default();
    assert!(text.contains("executor up"), "the executor logged: {text}");
    assert!(!text.contains('\u{1b}'), "no escape codes: {text:?}");
    let out = Command::new(workspace_bin("corridor-policy")).args(["--mode", "expert", "--expert-t", "99"]).env("RUST_LOG", "info").output().expect("policy runs");
    assert!(!out.status.success(), "an out-of-range expert setting is an error, not a silent clamp");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--expert-t") && !err.contains('\u{1b}'), "{err:?}");
}
