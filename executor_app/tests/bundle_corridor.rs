//! The policy bundle carries its corridor and the executor enforces it: `--bundle DIR` makes
//! the monitor use the anchor selection, ε and σ of the bundle's `[corridor]` section, and a
//! bundle whose corridor the monitor cannot honour (position space), or that does not say
//! which corridor it was trained with, is refused at start with an error naming the problem.
// The executor's own test harness (the kinematic mock in simulated time).
#[path = "../../executor/tests/common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};

use common::*;
use corridor::SelectionMode;
use corridor_executor_app::{AppError, ClockKind, Output, ProcessArgs};
use corridor_executor::config::BundleCorridorError;
use corridor_executor::{ExecutorConfig, State};

fn args(bundle: &Path) -> ProcessArgs {
    ProcessArgs { config: None, print_config: false, clock: ClockKind::Sim, prefix: None, chunk_wait_ms: 100, policy_wait_s: 0, policy_lost: corridor_executor_app::PolicyLostAction::Exit, summary_json: None, output: Output::Human, bundle: Some(bundle.to_path_buf()), monitor: Vec::new() }
}

/// A whole bundle (the shipped one's manifest and graphs) whose `[corridor]` and `[monitor]`
/// sections are replaced by `corridor`.
fn bundle_with(tag: &str, corridor: &str) -> PathBuf {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../model/bundles/default");
    let dir = std::env::temp_dir().join(format!("corridor-bundle-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let manifest = std::fs::read_to_string(shipped.join("manifest.toml")).expect("shipped manifest");
    let head = &manifest[..manifest.find("[corridor]").expect("the shipped manifest has a [corridor] section")];
    std::fs::write(dir.join("manifest.toml"), format!("{head}{corridor}")).expect("manifest");
    for f in ["encoder.onnx", "expert.onnx"] {
        std::fs::copy(shipped.join(f), dir.join(f)).expect("graph");
    }
    dir
}

#[test]
fn the_shipped_bundle_sets_the_monitor_to_its_training_corridor() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../model/bundles/default");
    let spec = ExecutorConfig::bundle_corridor(&dir).expect("the shipped bundle has a [corridor] section");
    let cfg = args(&dir).load_config().expect("honoured").expect("not --print-config");
    assert_eq!(cfg.monitor.selection, spec.selection);
    assert_eq!(cfg.monitor.sigma, spec.sigma);
}

#[test]
fn uniform_selection_is_selectable_at_run_time_and_runs() {
    let dir = bundle_with("uniform", "[corridor]\nselection = \"uniform\"\nspace = \"increment\"\nsigma = 1.5\nk = 3\n");
    let cfg = args(&dir).load_config().expect("honoured").expect("not --print-config");
    assert_eq!(cfg.monitor.selection, SelectionMode::Uniform);
    assert_eq!(cfg.monitor.sigma, 1.5);
    // The monitor runs with it: straight chunks stay Nominal with corridor checks firing.
    let mut s = mock_sim(cfg);
    s.run(3000);
    assert_eq!(s.ex.state(), State::Nominal);
    assert!(s.ex.last_check().is_some(), "the corridor was checked");
    assert!(s.ex.faults().iter().all(|n| *n == 0), "{:?}", s.ex.faults());
}

#[test]
fn a_position_space_corridor_is_refused_at_start() {
    let dir = bundle_with("position", "[corridor]\nselection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"position\"\nsigma = 1.0\nk = 3\n");
    match args(&dir).load_config() {
        Err(AppError::Bundle(e @ BundleCorridorError::PositionSpace { .. })) => assert!(e.to_string().contains("space = \"position\""), "{e}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn a_bundle_without_or_with_a_bad_corridor_section_is_refused_naming_the_key() {
    let none = bundle_with("none", "");
    let e = args(&none).load_config().expect_err("refused");
    assert!(e.to_string().contains("no [corridor] section"), "{e}");
    let bad = bundle_with("bad", "[corridor]\nselection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = -1.0\nk = 3\n");
    let e = args(&bad).load_config().expect_err("refused");
    assert!(e.to_string().contains("sigma"), "{e}");
    let missing = std::env::temp_dir().join("corridor-bundle-that-does-not-exist");
    assert!(matches!(args(&missing).load_config(), Err(AppError::Bundle(BundleCorridorError::Read { .. }))));
}

const CORRIDOR: &str = "[corridor]\nselection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = 1.0\nk = 3\n";

#[test]
fn calibrated_tolerances_in_the_bundle_replace_the_configured_floors() {
    let dir = bundle_with("monitor", &format!("{CORRIDOR}\n[monitor]\ndelta_min = 0.0137\ndrift_min = 0.0121\nsource = \"test\"\n"));
    let defaults = ExecutorConfig::default();
    assert_ne!(defaults.monitor.delta_min, 0.0137, "the test must change something");
    let cfg = args(&dir).load_config().expect("honoured").expect("not --print-config");
    assert_eq!(cfg.monitor.delta_min, 0.0137);
    assert_eq!(cfg.monitor.drift_min, 0.0121);
    // Without the table the configuration's floors stay.
    let plain = bundle_with("no-monitor", CORRIDOR);
    let cfg = args(&plain).load_config().expect("honoured").expect("not --print-config");
    assert_eq!(cfg.monitor.delta_min, defaults.monitor.delta_min);
    assert_eq!(cfg.monitor.drift_min, defaults.monitor.drift_min);
}

#[test]
fn a_bad_monitor_section_is_refused_naming_the_key() {
    for (tag, body, key) in [
        ("neg", "[monitor]\ndelta_min = -0.01\ndrift_min = 0.01\n", "delta_min"),
        ("nan", "[monitor]\ndelta_min = 0.01\ndrift_min = nan\n", "drift_min"),
        ("unknown", "[monitor]\ndelta_min = 0.01\ndrift_min = 0.01\nalpha = 3.0\n", "alpha"),
        ("missing", "[monitor]\ndelta_min = 0.01\n", "drift_min"),
    ] {
        let dir = bundle_with(&format!("monitor-{tag}"), &format!("{CORRIDOR}\n{body}"));
        match args(&dir).load_config() {
            Err(AppError::Bundle(e)) => assert!(e.to_string().contains(key), "{tag}: {e}"),
            other => panic!("{tag}: expected a refusal, got {other:?}"),
        }
    }
}

/// The executor refuses, with one line, every bundle the policy process refuses on its manifest
/// or files: the same validation (`corridor_bundle::Bundle::open`), not a second reading of it.
#[test]
fn a_bundle_the_policy_process_refuses_is_refused_by_the_executor_too() {
    let good = bundle_with("whole", CORRIDOR);
    assert!(args(&good).load_config().is_ok(), "a whole bundle starts");
    let manifest = std::fs::read_to_string(good.join("manifest.toml")).unwrap();
    let cases: [(&str, String, &str); 5] = [
        ("t", manifest.replace("t = 50", "t = 100000"), "chunk.t"),
        ("k", manifest.replace("k = 3\nstep_period_ms", "k = 99\nstep_period_ms"), "chunk.k"),
        ("d", manifest.replace("d = 10", "d = 3"), "chunk.d"),
        ("std", manifest.replacen("std = [0.140139118", "std = [nan", 1), "state.std"),
        ("onnx", manifest.clone(), "expert.onnx"),
    ];
    for (tag, text, names) in cases {
        let dir = bundle_with(&format!("refused-{tag}"), CORRIDOR);
        std::fs::write(dir.join("manifest.toml"), text).unwrap();
        if tag == "onnx" {
            let b = std::fs::read(dir.join("expert.onnx")).unwrap();
            std::fs::write(dir.join("expert.onnx"), &b[..b.len() / 2]).unwrap();
        }
        match args(&dir).load_config() {
            Err(AppError::PolicyBundle(e)) => {
                let line = e.to_string();
                assert!(line.contains(names) && !line.contains('\n'), "{tag}: {line}");
            }
            other => panic!("{tag}: expected a refusal, got {other:?}"),
        }
        // The policy process's own check says the same.
        assert!(corridor_bundle::Bundle::open(&dir).is_err(), "{tag}");
    }
    // A manifest-only folder (no graphs: what `corridor_vla.serve --manifest-out` writes for
    // the executor) starts the executor, though the policy process could not run it.
    let manifest_only = bundle_with("manifest-only", CORRIDOR);
    for f in ["encoder.onnx", "expert.onnx"] {
        std::fs::remove_file(manifest_only.join(f)).unwrap();
    }
    assert!(args(&manifest_only).load_config().is_ok(), "a manifest-only folder starts");
    assert!(corridor_bundle::Bundle::open(&manifest_only).is_err());
}
