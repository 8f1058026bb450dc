//! The user-facing documents: the README stays short and compiles its example, no document
//! narrates the project's history, the shipped blobs match `models/manifest.toml`, and the
//! generated documents match the records they are made from.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// The Markdown files users read.
fn documents() -> Vec<String> {
    let mut v = vec!["README.md".to_string(), "models/README.md".to_string()];
    let mut docs: Vec<String> = std::fs::read_dir(root().join("docs"))
        .expect("docs/")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".md"))
        .map(|n| format!("docs/{n}"))
        .collect();
    docs.sort();
    v.extend(docs);
    v
}

#[test]
fn readme_is_at_most_15_kb() {
    let n = read("README.md").len();
    assert!(n <= 15_000, "README.md is {n} bytes; the limit is 15,000");
}

/// History belongs to `git log` and CHANGELOG.md: no document speaks of work sessions.
#[test]
fn documents_tell_no_history() {
    for doc in documents() {
        let text = read(&doc).to_lowercase();
        for (i, line) in text.lines().enumerate() {
            assert!(
                !line.contains("session"),
                "{doc}:{}: `session` in a user document: {line}",
                i + 1
            );
        }
    }
}

/// The README's Rust block is the example file, which cargo compiles (and CI runs).
#[test]
fn readme_example_is_the_compiled_example() {
    let readme = read("README.md");
    let marker = "<!-- example: propnet-core/examples/cradle.rs";
    let at = readme
        .find(marker)
        .expect("the example marker in README.md");
    let rest = &readme[at..];
    let start = rest
        .find("```rust\n")
        .expect("a ```rust block after the marker")
        + 8;
    let len = rest[start..].find("```\n").expect("the block's end");
    let block = &rest[start..start + len];
    let file = read("propnet-core/examples/cradle.rs");
    if block != file {
        let line = block
            .lines()
            .zip(file.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(0);
        panic!(
            "README.md's example differs from propnet-core/examples/cradle.rs at line {}",
            line + 1
        );
    }
}

/// Every blob of the manifest is in `models/` with its SHA-256, and nothing else is.
#[test]
fn models_match_the_manifest() {
    let m = propnet_train::report::Manifest::read(&root().join("models/manifest.toml")).unwrap();
    assert!(!m.model.is_empty());
    let bad = propnet_train::report::check_manifest(&m, &root().join("models"));
    assert!(bad.is_empty(), "models/manifest.toml:\n{}", bad.join("\n"));
    for x in &m.model {
        assert!(!x.trained_by.is_empty(), "{}: no command", x.file);
        let blob =
            propnet_train::blobio::AlignedBlob::read(&root().join("models").join(&x.file)).unwrap();
        let model = blob
            .model()
            .unwrap_or_else(|e| panic!("{}: does not load: {e}", x.file));
        assert_eq!(
            model.spec().relations.to_string(),
            x.layout,
            "{}: the manifest's relation layout",
            x.file
        );
    }
}

/// `propnet report --check`: docs/RESULTS.md, models/README.md and the README's generated
/// blocks are what the records in results/ give.
#[test]
fn generated_documents_match_the_records() {
    if let Err(e) = propnet_train::report::report(&root(), true) {
        panic!("{e}");
    }
}
