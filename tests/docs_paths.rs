//! The docs are true about where things are: every relative link in README, CHANGELOG and
//! docs/ opens a file of the repository, and every repository path cited in them or in a
//! source comment (`src/...`, `kernels/...`, `tests/...`, `docs/...`, ...) exists.

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The top-level folders a cited path may start with.
const CITED_ROOTS: [&str; 12] = [
    "src/",
    "kernels/",
    "tests/",
    "docs/",
    "benches/",
    "tools/",
    "training/",
    "python/",
    "capi/",
    "examples/",
    "reference/",
    "layouts/",
];

fn files_under(dir: &Path, ext: &[&str], out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let p = entry.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if p.is_dir() {
            if !matches!(name, "target" | "fixtures" | "fuzz_regressions" | ".git") {
                files_under(&p, ext, out);
            }
        } else if ext.iter().any(|e| name.ends_with(e)) {
            out.push(p);
        }
    }
}

fn markdown() -> Vec<PathBuf> {
    let root = Path::new(ROOT);
    let mut files = vec![root.join("README.md"), root.join("CHANGELOG.md")];
    files_under(&root.join("docs"), &[".md"], &mut files);
    files_under(&root.join("python"), &["README.md"], &mut files);
    files_under(&root.join("capi"), &["README.md"], &mut files);
    files
}

/// `text` without its fenced code blocks (examples, not links).
fn prose(text: &str) -> String {
    let mut fenced = false;
    let keep = |line: &&str| {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            return false;
        }
        !fenced
    };
    text.lines().filter(keep).collect::<Vec<_>>().join("\n")
}

/// The targets of `[text](target)` links outside code blocks that are not URLs or anchors.
fn relative_links(text: &str) -> Vec<String> {
    let mut links = Vec::new();
    let text = prose(text);
    let mut rest = text.as_str();
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        let Some(end) = rest.find(')') else { break };
        let target = rest[..end].split('#').next().unwrap_or("").trim();
        let external = target.contains("://") || target.starts_with("mailto:");
        if !target.is_empty() && !external && !target.contains(' ') {
            links.push(target.to_string());
        }
    }
    links
}

/// Repository paths cited in `text`: a cited root followed by path characters, with a file
/// extension (folders and globs are not checked).
fn cited_paths(text: &str) -> Vec<String> {
    let path_char = |c: char| c.is_ascii_alphanumeric() || "_-./".contains(c);
    let mut found = Vec::new();
    for (i, _) in text.char_indices() {
        let before = text[..i].chars().next_back();
        if before.is_some_and(|c| path_char(c) || c == '$' || c == '{') {
            continue;
        }
        let Some(root) = CITED_ROOTS.iter().find(|r| text[i..].starts_with(**r)) else {
            continue;
        };
        let tail: String = text[i + root.len()..]
            .chars()
            .take_while(|&c| path_char(c))
            .collect();
        let path = format!("{root}{tail}").trim_end_matches('.').to_string();
        let file = path.rsplit('/').next().unwrap_or("");
        if file.contains('.') && !path.contains("..") {
            found.push(path);
        }
    }
    found
}

fn missing(from: &Path, paths: impl IntoIterator<Item = (String, PathBuf)>) -> Vec<String> {
    paths
        .into_iter()
        .filter(|(_, p)| !p.exists())
        .map(|(cited, _)| format!("{}: {cited}", from.display()))
        .collect()
}

/// Where a path cited in `file` is read from: the repository root, or for a file of one of
/// the other crates (capi/, python/, reference/) that crate's root.
fn resolve(file: &Path, cited: &str) -> PathBuf {
    let root = Path::new(ROOT);
    let inner = file
        .strip_prefix(root)
        .ok()
        .and_then(|rel| rel.iter().next());
    match inner.and_then(|c| c.to_str()) {
        Some(c @ ("capi" | "python" | "reference")) if !root.join(cited).exists() => {
            root.join(c).join(cited)
        }
        _ => root.join(cited),
    }
}

#[test]
fn relative_links_in_the_docs_open_a_file() {
    let mut broken = Vec::new();
    for md in markdown() {
        let text = std::fs::read_to_string(&md).unwrap();
        let dir = md.parent().unwrap().to_path_buf();
        let targets = relative_links(&text)
            .into_iter()
            .map(|t| (t.clone(), dir.join(&t)));
        broken.extend(missing(&md, targets));
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn paths_cited_in_docs_and_comments_exist() {
    let root = Path::new(ROOT);
    let mut files = markdown();
    for dir in [
        "src", "kernels", "tests", "benches", "tools", "training", "python", "capi", "examples",
    ] {
        files_under(
            &root.join(dir),
            &[".rs", ".wgsl", ".py", ".sh", ".pyi"],
            &mut files,
        );
    }
    assert!(
        files.len() > 100,
        "found only {} files: a wrong root?",
        files.len()
    );
    let mut broken = Vec::new();
    // This file's own examples of what the checks find are no citations.
    files.retain(|f| !f.ends_with("tests/docs_paths.rs"));
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let cited = cited_paths(&text)
            .into_iter()
            .map(|c| (c.clone(), resolve(f, &c)));
        broken.extend(missing(f, cited));
    }
    broken.sort();
    broken.dedup();
    assert!(
        broken.is_empty(),
        "cited paths that do not exist:\n{}",
        broken.join("\n")
    );
}

#[test]
fn the_checks_find_what_they_look_for() {
    assert_eq!(
        relative_links("[a](docs/x.md#y) [b](https://e.org) [c](#z)"),
        ["docs/x.md"]
    );
    assert!(relative_links("```\n[a](b.md)\n```\n").is_empty());
    assert_eq!(
        cited_paths("see `src/a/b.rs`, and src/c/ or $OUT/src/d.rs."),
        ["src/a/b.rs"]
    );
}
