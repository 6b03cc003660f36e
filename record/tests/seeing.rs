//! A vision bundle in `sim-bridge`'s in-process runs (takeover recording, `calibrate`): the
//! recorder shares its scene state at each chunk request, a `corridor-camera serve` child
//! renders it, and the policy gets that observation's frame (docs/vision.md, "In-process runs").
//! Runs the shipped `model/bundles/vision` on the bundled MuJoCo arm; the control is the
//! kinematic mock, which has no scene to render: the run must fail with that reason, not record
//! episodes in which the policy silently produced nothing.
//!
//! Needs `corridor-camera` next to `sim-bridge` (`cargo build -p corridor-camera`, as
//! `cargo build --workspace --bins` does); a missing camera fails the test.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::Command;

fn sim_bridge() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_sim-bridge"))
}

fn bundle() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../model/bundles/vision")
}

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sim_bridge_seeing_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `sim-bridge record` with two reach takeover episodes started by the vision bundle.
fn record_takeover(mock: bool, out: &PathBuf) -> std::process::Output {
    let camera = sim_bridge().with_file_name("corridor-camera");
    assert!(camera.exists(), "{} missing: cargo build -p corridor-camera", camera.display());
    let mut cmd = Command::new(sim_bridge());
    cmd.args(["record", "-n", "0", "--tasks", "reach", "--takeover-episodes", "2", "--takeover-until", "1.0", "--seed", "77"])
        .arg("--takeover-bundle")
        .arg(bundle())
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "info");
    if mock {
        cmd.arg("--mock");
    }
    cmd.output().unwrap()
}

/// The `frames=N` of the "frames rendered for the policy" log line.
fn frames_seen(stderr: &str) -> Option<u64> {
    let line = stderr.lines().find(|l| l.contains("frames rendered for the policy"))?;
    let at = line.find("frames=")? + "frames=".len();
    let tail: String = line[at..].chars().skip_while(|c| !c.is_ascii_digit()).take_while(char::is_ascii_digit).collect();
    tail.parse().ok()
}

#[test]
fn a_vision_bundle_sees_each_request_in_takeover_recording() {
    let out = out_dir("mujoco");
    let o = record_takeover(false, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "sim-bridge record failed: {err}");
    let seen = frames_seen(&err).unwrap_or_else(|| panic!("no frame count in the log:\n{err}"));
    // Each takeover episode starts with the policy: at least its first request got a frame.
    assert!(seen >= 2, "{seen} frames given to the policy in 2 takeover episodes:\n{err}");
    assert!(!err.contains("policy produced no chunk"), "a request without a chunk:\n{err}");
    assert!(out.join("data.parquet").exists(), "the dataset was written");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn without_a_scene_to_render_the_run_fails_with_the_reason() {
    let out = out_dir("mock");
    let o = record_takeover(true, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the mock plant has no scene for the camera, yet the run succeeded:\n{err}");
    assert!(err.contains("no scene state to render"), "{err}");
    let _ = std::fs::remove_dir_all(&out);
}
