//! The task ids, the scene geometry and the rotation math have one definition, here: no other
//! Rust source of the workspace defines them again (they were copied by hand between
//! the simulator and the policy process, and the copies drifted).
use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let p = e.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if p.is_dir() {
            if !matches!(name, "target" | ".git" | ".venv" | ".native" | "node_modules") {
                rust_files(&p, out);
            }
        } else if name.ends_with(".rs") {
            out.push(p);
        }
    }
}

#[test]
fn no_copies_outside_the_task_library() {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let root = here.parent().expect("workspace root");
    let mut files = Vec::new();
    rust_files(root, &mut files);
    let forbidden = [
        "const CUBE_HALF",
        "const BIN_INNER_HALF",
        "const PUSHER_RADIUS",
        "const REACH_TOL",
        "const PUSH_TOL",
        "enum Task ",
        "enum Task{",
        "fn qmul(",
        "fn qlog(",
        "fn qexp(",
        "fn down_orientation(",
    ];
    let mut found = Vec::new();
    for f in files.iter().filter(|f| !f.starts_with(here)) {
        let Ok(text) = std::fs::read_to_string(f) else { continue };
        for pat in forbidden {
            if text.contains(pat) {
                found.push(format!("{}: {pat}", f.strip_prefix(root).unwrap_or(f).display()));
            }
        }
    }
    assert!(files.len() > 20, "the workspace sources were found ({} files)", files.len());
    assert!(found.is_empty(), "defined again outside tasks/ (use corridor_tasks / corridor_arm::pose): {found:#?}");
}
