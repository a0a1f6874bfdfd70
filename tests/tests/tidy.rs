//! House-style rules that matter, checked by `cargo test` (after rust-analyzer's tidy test):
//! every Rust file says what it is for in a `//!` line, and no test is switched off or made
//! to pass by panicking.

use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let p = entry.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if p.is_dir() {
            if name != "target" && !name.starts_with('.') && name != "runs" {
                rust_files(&p, out);
            }
        } else if name.ends_with(".rs") {
            out.push(p);
        }
    }
}

#[test]
fn every_rust_file_opens_with_a_module_doc_and_no_test_is_disabled() {
    let root = armrl_tests::workspace();
    let mut files = Vec::new();
    for krate in [
        "proto", "policy", "actor", "replay", "learner", "gateway", "run", "recorder", "deploy",
        "tests", "python", "fuzz",
    ] {
        rust_files(&root.join(krate), &mut files);
    }
    assert!(files.len() > 20, "{files:?}");
    let (ignore, should_panic) = (concat!("#[", "ignore]"), concat!("#[", "should_panic"));
    let mut problems = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        if !text.trim_start().starts_with("//!") {
            problems.push(format!("{}: does not start with a //! line", f.display()));
        }
        if text.contains(ignore) || text.contains(should_panic) {
            problems.push(format!(
                "{}: has a disabled or should_panic test",
                f.display()
            ));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
