//! Every experiment shipped in `deploy/experiments/` is accepted by `armrl check` (which
//! parses, validates and builds the environment once), and every sweep by `armrl sweep
//! --dry-run`, so a shipped file never rots; the Gymnasium ones by the Python package's
//! tests.

use std::process::Command;

fn yaml_files(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            yaml_files(&path, out);
        } else if path.extension().and_then(|e| e.to_str()) == Some("yaml") {
            out.push(path);
        }
    }
}

#[test]
fn every_shipped_experiment_is_valid() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let mut files = Vec::new();
    yaml_files(&dir, &mut files);
    let (mut n, mut sweeps) = (0, 0);
    for path in files {
        let text = std::fs::read_to_string(&path).unwrap();
        // Sweep files list experiments; they are not experiments themselves. A Gymnasium
        // task's check builds its env in the Python it names, which the Python package's
        // tests provide (python/tests/test_gym_actor.py checks those files).
        if text.lines().any(|l| l.starts_with("sweep:")) {
            // A sweep file is checked with every experiment it lists, as a sweep does
            // before its first run.
            let runs =
                std::env::temp_dir().join(format!("armrl-sweep-check-{}", std::process::id()));
            let out = Command::new(env!("CARGO_BIN_EXE_armrl"))
                .arg("sweep")
                .arg(&path)
                .arg("--dry-run")
                .arg("--runs-dir")
                .arg(&runs)
                .output()
                .unwrap();
            assert!(
                out.status.success() && String::from_utf8_lossy(&out.stdout).contains("run 1 of"),
                "{} was refused:\n{}",
                path.display(),
                String::from_utf8_lossy(&out.stderr)
            );
            assert!(!runs.exists(), "a dry run made {}", runs.display());
            sweeps += 1;
            continue;
        }
        if text.lines().any(|l| l.trim() == "task: gymnasium") {
            continue;
        }
        let out = Command::new(env!("CARGO_BIN_EXE_armrl"))
            .arg("check")
            .arg(&path)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{} was refused:\n{}",
            path.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        n += 1;
    }
    assert!(
        n >= 2 && sweeps >= 1,
        "expected the main job, the smoke experiment and a sweep in {}",
        dir.display()
    );
}

#[test]
fn help_explains_the_commands() {
    let out = Command::new(env!("CARGO_BIN_EXE_armrl"))
        .arg("--help")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    for word in ["train", "check", "role"] {
        assert!(text.contains(word), "{text}");
    }
}
