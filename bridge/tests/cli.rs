//! `corridor bridge` as a user meets it: one-line errors with a non-zero exit, a clean exit on
//! SIGINT/SIGTERM with the summary logged. Needs the `corridor` binary (`cargo build -p
//! corridor-cli`).
use std::process::{Command, Stdio};
use std::time::Duration;

use corridor_tests::{test_dir, unique_prefix, wait_for, workspace_bin, Proc};

const BOUND: Duration = Duration::from_secs(20);

/// Run `corridor bridge ARGS` to its end; (exit code, stderr).
fn run(args: &[&str]) -> (Option<i32>, String) {
    let mut p = Proc::spawn("bridge", Command::new(workspace_bin("corridor")).arg("bridge").args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::piped()));
    let err = p.take_stderr().expect("stderr");
    let reader = std::thread::spawn(move || std::io::read_to_string(err).unwrap_or_default());
    let st = p.wait_timeout(BOUND).expect("the bridge exits");
    (st.code(), reader.join().unwrap_or_default())
}

fn last_line(s: &str) -> &str {
    s.lines().last().unwrap_or_default()
}

#[test]
fn start_up_problems_are_one_line_errors_with_a_non_zero_exit() {
    let prefix = unique_prefix("zb_cli");
    let (code, err) = run(&["robot", "--prefix", &prefix]);
    assert_eq!(code, Some(2), "{err}");
    assert!(last_line(&err).starts_with("corridor bridge: error: no Zenoh endpoint: give --connect"), "{err}");

    let (code, err) = run(&["policy", "--prefix", &prefix, "--listen", "carrier-pigeon/7447"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(last_line(&err).contains("endpoint `carrier-pigeon/7447`: protocol `carrier-pigeon` is not built into this bridge"), "{err}");

    let (code, err) = run(&["policy", "--prefix", &prefix, "--connect", "tcp/127.0.0.1:9", "--key-prefix", "a/*/b"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(last_line(&err).contains("invalid Zenoh key `a/*/b/chunk`"), "{err}");

    let (code, err) = run(&["policy", "--prefix", &prefix, "--zenoh-config", "/nonexistent/zenoh.json5"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(last_line(&err).contains("/nonexistent/zenoh.json5"), "{err}");

    // A port someone else listens on.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("port");
    let port = taken.local_addr().expect("addr").port();
    let (code, err) = run(&["policy", "--prefix", &prefix, "--listen", &format!("tcp/127.0.0.1:{port}")]);
    assert_eq!(code, Some(2), "{err}");
    assert!(last_line(&err).starts_with("corridor bridge: error: zenoh: cannot open the Zenoh session"), "{err}");
}

#[test]
fn the_robot_bridge_is_refused_when_a_policy_already_commands_the_arm() {
    let prefix = unique_prefix("zb_taken");
    let sv = corridor_ipc::Services::builder().prefix(prefix.clone()).node_name("local-policy").open().expect("services");
    let _held = sv.chunk_publisher().expect("the local policy holds the chunk publisher");
    let (code, err) = run(&["robot", "--prefix", &prefix, "--connect", "tcp/127.0.0.1:9"]);
    assert_eq!(code, Some(2), "{err}");
    let line = last_line(&err);
    assert!(line.contains(&format!("another policy is already publishing chunks on {prefix}/chunk")), "{err}");
}

#[test]
fn sigint_and_sigterm_end_a_bridge_cleanly_with_its_summary() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        let prefix = unique_prefix("zb_sig");
        let dir = test_dir(&prefix);
        let log = dir.join("bridge.err");
        let summary = dir.join("bridge.json");
        let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("port").port();
        let mut p = Proc::spawn(
            "bridge",
            Command::new(workspace_bin("corridor"))
                .args(["bridge", "policy", "--prefix", &prefix, "--listen", &format!("tcp/127.0.0.1:{port}")])
                .arg("--summary-json")
                .arg(&summary)
                .env("RUST_LOG", "warn,corridor_bridge=info")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::from(std::fs::File::create(&log).expect("log"))),
        );
        wait_for(BOUND, "the bridge relaying", || std::fs::read_to_string(&log).ok().filter(|s| s.contains("relaying")).map(|_| ())).expect("started");
        p.signal(sig);
        let st = p.wait_timeout(BOUND).expect("exits");
        assert!(st.success(), "signal {sig}: exit {st:?}");
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        assert!(text.contains("stopping: bridge policy"), "summary line at exit:\n{text}");
        let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary written")).expect("JSON");
        assert_eq!(j["role"], "policy");
        assert_eq!(j["channels"].as_array().map(Vec::len), Some(3));
    }
}

#[test]
fn the_bench_writes_its_figures_as_json() {
    let dir = test_dir(&unique_prefix("zb_bench"));
    let out = dir.join("bench.json");
    let (code, err) = run(&["bench", "--iters", "30", "--warmup", "5", "--gap-us", "200", "--json", out.to_str().expect("utf-8 path")]);
    assert_eq!(code, Some(0), "{err}");
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).expect("--json written")).expect("JSON");
    assert_eq!(j["bench"], "corridor-bridge");
    assert_eq!(j["iters"], 30);
    for fig in ["handoff_us", "round_trip_us"] {
        let f = &j[fig];
        let (n, lost) = (f["n"].as_u64().unwrap_or(0), j["lost"].as_u64().unwrap_or(0));
        assert!(n > 0 && n <= 30 && n + lost >= 30, "{fig}: {j}");
        let (p50, p90, p99) = (f["p50"].as_f64().expect("p50"), f["p90"].as_f64().expect("p90"), f["p99"].as_f64().expect("p99"));
        assert!(0.0 < p50 && p50 <= p90 && p90 <= p99 && p99 <= f["max"].as_f64().expect("max"), "{fig}: {f}");
    }
}
