//! The README stays short enough for a newcomer, and the docs do not point at files that are not
//! there: every relative link of README.md and docs/*.md names an existing file or folder.
use std::path::{Path, PathBuf};

/// The README's length budget: what it is, the two commands, the picture, the architecture table,
/// one table of figures, links. Everything longer lives in docs/.
const README_MAX_LINES: usize = 250;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn markdown_files() -> Vec<PathBuf> {
    let root = root();
    let mut files = vec![root.join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("docs/")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    files
}

/// The targets of the inline links and images (`[text](target)`, `![alt](target)`) outside fenced
/// code blocks, with any `#fragment` and `"title"` removed.
fn link_targets(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        let mut rest = line;
        while let Some(i) = rest.find("](") {
            rest = &rest[i + 2..];
            let Some(end) = rest.find(')') else { break };
            let target = rest[..end].split_whitespace().next().unwrap_or("");
            let target = target.split('#').next().unwrap_or("");
            out.push((n + 1, target.to_string()));
            rest = &rest[end..];
        }
    }
    out
}

fn is_relative(target: &str) -> bool {
    !(target.is_empty() || target.contains("://") || target.starts_with("mailto:") || target.starts_with('<'))
}

#[test]
fn the_readme_fits_in_its_line_budget() {
    let text = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let lines = text.lines().count();
    assert!(lines <= README_MAX_LINES, "README.md has {lines} lines, at most {README_MAX_LINES}: move the detail to a docs/ page");
}

#[test]
fn every_relative_link_of_the_readme_and_docs_names_an_existing_file() {
    let root = root();
    let mut broken = Vec::new();
    let mut checked = 0;
    for file in markdown_files() {
        let text = std::fs::read_to_string(&file).expect("a markdown file");
        let dir = file.parent().expect("a folder");
        let rel = file.strip_prefix(&root).unwrap_or(&file).display().to_string();
        for (line, target) in link_targets(&text) {
            if !is_relative(&target) {
                continue;
            }
            checked += 1;
            if !dir.join(&target).exists() {
                broken.push(format!("{rel}:{line}: {target}"));
            }
        }
    }
    assert!(checked > 0, "no relative links found: the link parser is broken");
    assert!(broken.is_empty(), "links to files that do not exist:\n{}", broken.join("\n"));
}

#[test]
fn the_link_parser_reads_links_and_images_and_skips_code_and_urls() {
    let text = "see [a](docs/a.md#part) and ![b](b.png \"title\")\n```\n[c](c.md)\n```\n[d](https://x.org/d)";
    let targets: Vec<String> = link_targets(text).into_iter().map(|(_, t)| t).filter(|t| is_relative(t)).collect();
    assert_eq!(targets, ["docs/a.md", "b.png"]);
}
