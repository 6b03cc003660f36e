//! The executor links no simulator: `cargo tree -p corridor-executor` (normal, build and dev
//! dependencies) has no MuJoCo, arrow or parquet, so an integrator who puts it on a real arm
//! builds none of them. A dependency that pulls one in fails here.
use std::process::Command;

#[test]
fn cargo_tree_of_the_executor_has_no_simulator_or_dataset_crates() {
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
    let out = Command::new(env!("CARGO"))
        .args(["tree", "--offline", "--prefix", "none", "-p", "corridor-executor", "--manifest-path", manifest])
        .output()
        .expect("cargo runs");
    assert!(out.status.success(), "cargo tree failed: {}", String::from_utf8_lossy(&out.stderr));
    let tree = String::from_utf8_lossy(&out.stdout);
    assert!(tree.lines().any(|l| l.starts_with("corridor-arm ")), "the tree lists the executor's dependencies:\n{tree}");
    for banned in ["mujoco-rs", "parquet", "arrow-array", "arrow-schema", "sim_bridge"] {
        assert!(!tree.lines().any(|l| l.starts_with(&format!("{banned} "))), "corridor-executor depends on {banned}:\n{tree}");
    }
}
