//! The executor links no simulator: `cargo tree -p corridor-executor` (normal, build and dev
//! dependencies) has no MuJoCo, ONNX Runtime, arrow or parquet, so an integrator who puts it on
//! a real arm builds none of them. Nor does the library build what only a process needs: its
//! normal dependencies have no clap, tracing-subscriber or serde_json (the executor process
//! around it is `corridor-executor-app`). A dependency that pulls one in fails here.
use std::path::Path;

use corridor_testkit::deps::{banned, tree};

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
fn cargo_tree_of_the_executor_has_no_simulator_or_dataset_crates() {
    let all = tree(root(), "corridor-executor", "normal,build,dev", &[]);
    assert!(all.iter().any(|d| d.name == "corridor-arm"), "the tree lists the executor's dependencies: {all:?}");
    let found = banned(&all, &["mujoco-rs", "ort", "parquet", "arrow-array", "arrow-schema", "corridor-sim", "corridor-model"]);
    assert!(found.is_empty(), "corridor-executor depends on {found:?}");
}

#[test]
fn the_executor_library_builds_no_process_crates() {
    let normal = tree(root(), "corridor-executor", "normal", &[]);
    let found = banned(&normal, &["clap", "tracing-subscriber", "serde_json", "corridor-process", "corridor-executor-app"]);
    assert!(found.is_empty(), "corridor-executor (the library) depends on {found:?}");
}
