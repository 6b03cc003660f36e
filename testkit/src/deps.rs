//! The workspace's dependency graph as `cargo tree` reports it, for the tests that check the
//! layering rules (which crate may depend on which).
use std::path::Path;
use std::process::Command;

/// One crate in a tree: its name and whether it is one of the workspace's own.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dep {
    /// Package name (`corridor-sim`, `parquet`, …).
    pub name: String,
    /// Depth below the root (0 is the package itself).
    pub depth: usize,
    /// A crate of this workspace (a path dependency under `root`).
    pub local: bool,
}

/// `cargo tree --offline -e EDGES -p PACKAGE EXTRA…` of the workspace at `root`, one entry per
/// line (`--prefix depth`); panics (failing the test) when cargo fails.
pub fn tree(root: &Path, package: &str, edges: &str, extra: &[&str]) -> Vec<Dep> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let manifest = root.join("Cargo.toml");
    let out = Command::new(cargo)
        .args(["tree", "--offline", "--prefix", "depth", "-e", edges, "-p", package])
        .args(extra)
        .arg("--manifest-path")
        .arg(&manifest)
        .output()
        .expect("cargo runs");
    assert!(out.status.success(), "cargo tree -p {package} failed: {}", String::from_utf8_lossy(&out.stderr));
    let root_text = root.canonicalize().unwrap_or_else(|_| root.to_path_buf()).display().to_string();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let digits = l.chars().take_while(char::is_ascii_digit).count();
            let depth = l[..digits].parse().ok()?;
            let name = l[digits..].split_whitespace().next()?.to_string();
            Some(Dep { name, depth, local: l.contains(&format!("({root_text}")) })
        })
        .collect()
}

/// The names in `deps` that are in `banned`.
pub fn banned<'a>(deps: &'a [Dep], banned: &[&str]) -> Vec<&'a str> {
    let mut found: Vec<&str> = deps.iter().map(|d| d.name.as_str()).filter(|n| banned.contains(n)).collect();
    found.sort_unstable();
    found.dedup();
    found
}
