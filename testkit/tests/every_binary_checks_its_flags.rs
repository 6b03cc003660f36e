//! Every command line of the workspace is covered by `corridor_testkit::flags::check`: each
//! `#[derive(Parser)]` (a binary's or an example's root) calls it in its own tests, and nothing
//! reads the arguments around clap (where no domain would be enforced). The README's and
//! docs/reliability.md's figure of binaries is this count.
use std::path::{Path, PathBuf};

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') || name == "target" || name == "node_modules" {
            continue;
        }
        if p.is_dir() {
            sources(&p, out);
        } else if name.ends_with(".rs") {
            out.push(p);
        }
    }
}

#[test]
fn every_parser_runs_the_numeric_flag_check_and_nothing_bypasses_clap() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = Vec::new();
    sources(&root, &mut files);
    // Spelled in two parts so that this file does not match itself.
    let raw_args = ["std::env::", "args"].concat();
    let mut parsers = Vec::new();
    let mut failures = Vec::new();
    for f in &files {
        let Ok(text) = std::fs::read_to_string(f) else { continue };
        let rel = f.strip_prefix(&root).unwrap_or(f).display().to_string();
        let derives_parser = text.lines().any(|l| {
            let l = l.trim();
            l.starts_with("#[derive(") && l.split(|c: char| !c.is_alphanumeric() && c != ':').any(|w| w == "Parser" || w == "clap::Parser")
        });
        if derives_parser && !rel.starts_with("testkit/") {
            parsers.push(rel.clone());
            if !text.contains("corridor_testkit::flags::check::<") {
                failures.push(format!("{rel}: a clap Parser without a `corridor_testkit::flags::check::<…>()` test"));
            }
        }
        if text.contains(&raw_args) {
            failures.push(format!("{rel}: reads the command line around clap ({raw_args})"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    parsers.sort();
    println!("{} command lines checked: {}", parsers.len(), parsers.join(", "));
    let claim = format!("{} binaries", parsers.len());
    for name in ["README.md", "docs/reliability.md"] {
        let text = std::fs::read_to_string(root.join(name)).expect(name);
        assert!(text.contains(&claim), "{name} should say `{claim}` (the command lines the numeric-flag check covers)");
    }
}
