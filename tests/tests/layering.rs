//! The layering rules of the README's architecture table (`folder | owns | may depend on`),
//! checked on `cargo tree`: each crate's direct workspace dependencies are the ones the table
//! allows, and what must stay out of a crate's build (the simulator out of the executor, the
//! policy out of the simulator, parquet out of a camera without its `dataset` feature) is not
//! anywhere in its tree. Normal dependencies only (what a user of the crate builds).
use std::path::PathBuf;

use corridor_testkit::deps::{banned, tree};

fn root() -> PathBuf {
    corridor_tests::workspace_root()
}

/// Package, extra `cargo tree` arguments, and the workspace crates it may depend on directly.
const MAY_DEPEND_ON: &[(&str, &[&str], &[&str])] = &[
    ("corridor", &[], &[]),
    ("corridor-arm", &[], &[]),
    ("corridor-bundle", &[], &["corridor"]),
    ("corridor-ipc", &[], &["corridor"]),
    ("corridor-tasks", &[], &["corridor", "corridor-arm"]),
    ("corridor-process", &[], &["corridor", "corridor-ipc"]),
    ("corridor-executor", &[], &["corridor", "corridor-arm", "corridor-ipc", "corridor-bundle"]),
    ("corridor-executor-app", &["--no-default-features"], &["corridor", "corridor-arm", "corridor-executor", "corridor-ipc", "corridor-bundle", "corridor-process"]),
    ("corridor-executor-app", &[], &["corridor", "corridor-arm", "corridor-executor", "corridor-ipc", "corridor-bundle", "corridor-process", "corridor-sim"]),
    ("corridor-model", &[], &["corridor", "corridor-ipc", "corridor-tasks", "corridor-bundle", "corridor-process"]),
    ("corridor-sim", &[], &["corridor", "corridor-arm", "corridor-tasks", "corridor-executor", "corridor-process"]),
    ("corridor-record", &[], &["corridor", "corridor-arm", "corridor-tasks", "corridor-sim", "corridor-executor", "corridor-ipc", "corridor-process", "corridor-model"]),
    ("corridor-camera", &[], &["corridor", "corridor-ipc", "corridor-sim", "corridor-process"]),
    ("corridor-cli", &[], &["corridor", "corridor-ipc", "corridor-process"]),
    ("corridor-bridge", &[], &["corridor", "corridor-ipc", "corridor-process"]),
];

/// Package, extra `cargo tree` arguments, and crates that must not be anywhere in its tree.
const NEVER: &[(&str, &[&str], &[&str])] = &[
    ("corridor-executor", &[], &["clap", "tracing-subscriber", "serde_json", "mujoco-rs", "ort", "parquet", "arrow-array", "corridor-sim", "corridor-process"]),
    ("corridor-executor-app", &["--no-default-features"], &["mujoco-rs", "ort", "parquet", "arrow-array", "corridor-sim", "corridor-model"]),
    ("corridor-process", &[], &["corridor-executor", "mujoco-rs", "ort", "parquet"]),
    ("corridor-sim", &[], &["corridor-model", "ort", "parquet", "arrow-array"]),
    ("corridor-camera", &[], &["parquet", "arrow-array", "corridor-executor-app", "corridor-model", "ort"]),
    ("corridor-model", &[], &["mujoco-rs", "corridor-executor", "corridor-sim"]),
    ("corridor-cli", &[], &["mujoco-rs", "ort", "corridor-executor"]),
    ("corridor-bridge", &[], &["mujoco-rs", "ort", "corridor-executor"]),
];

#[test]
fn each_crate_depends_directly_only_on_what_the_table_allows() {
    let mut wrong = Vec::new();
    for (package, extra, allowed) in MAY_DEPEND_ON {
        let deps = tree(&root(), package, "normal", extra);
        assert!(deps.first().is_some_and(|d| d.name == *package), "cargo tree -p {package}: {deps:?}");
        let mut direct: Vec<&str> = deps.iter().filter(|d| d.depth == 1 && d.local).map(|d| d.name.as_str()).collect();
        direct.sort_unstable();
        direct.dedup();
        let extra_deps: Vec<&&str> = direct.iter().filter(|d| !allowed.contains(d)).collect();
        if !extra_deps.is_empty() {
            wrong.push(format!("{package} {extra:?} depends on {extra_deps:?}, the table allows {allowed:?}"));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn what_a_crate_must_not_build_is_nowhere_in_its_tree() {
    let mut wrong = Vec::new();
    for (package, extra, never) in NEVER {
        let deps = tree(&root(), package, "normal", extra);
        let found = banned(&deps, never);
        if !found.is_empty() {
            wrong.push(format!("{package} {extra:?} builds {found:?}"));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn the_camera_builds_parquet_only_with_its_dataset_feature() {
    let with = tree(&root(), "corridor-camera", "normal", &["--features", "dataset"]);
    assert_eq!(banned(&with, &["parquet", "arrow-array"]), ["arrow-array", "parquet"], "render-dataset reads parquet");
}
