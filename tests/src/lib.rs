//! Helpers of the end-to-end tests: find the real `armrl` binary, make scratch directories,
//! run experiments and read what they leave behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `armrl` binary built by `cargo test --workspace` (or `ARMRL_BIN`).
pub fn armrl_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("ARMRL_BIN") {
        return PathBuf::from(p);
    }
    // target/<profile>/deps/<test binary> → target/<profile>/armrl
    let exe = std::env::current_exe().expect("test executable path");
    let bin = exe
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("armrl"))
        .expect("target directory");
    assert!(
        bin.exists(),
        "{} is missing: run the end-to-end tests with `cargo test --workspace`, which builds it",
        bin.display()
    );
    bin
}

/// The workspace root: read from the environment cargo gives the running test (a build
/// directory shared between checkouts must not point a test at another checkout's files),
/// else the one this crate was compiled in.
pub fn workspace() -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    manifest.parent().expect("workspace root").to_path_buf()
}

/// A fresh, empty scratch directory unique to `name` and this process.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("armrl-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch directory");
    dir
}

/// Runs `armrl train <experiment> --runs-dir <runs>` to completion.
pub fn train(experiment: &Path, runs: &Path) -> Output {
    Command::new(armrl_bin())
        .arg("train")
        .arg(experiment)
        .arg("--runs-dir")
        .arg(runs)
        .output()
        .expect("armrl runs")
}

/// Trains `deploy/experiments/<experiment>.yaml` into a fresh scratch directory named
/// `scratch_name`, asserting that it exits 0 and that its summary says `completed`; gives
/// the runs directory, the run directory and the summary.
pub fn train_completed(
    experiment: &str,
    scratch_name: &str,
) -> (PathBuf, PathBuf, serde_json::Value) {
    let runs = scratch(scratch_name);
    let path = workspace()
        .join("deploy/experiments")
        .join(format!("{experiment}.yaml"));
    let out = train(&path, &runs);
    assert!(
        out.status.success(),
        "armrl train failed:\n{}",
        stderr(&out)
    );
    let dir = only_run_dir(&runs, experiment);
    let summary = read_json(&dir.join("summary.json"));
    assert_eq!(summary["status"], "completed", "{summary}");
    (runs, dir, summary)
}

/// Runs `armrl eval <run_dir> <args…>` to completion.
pub fn eval(run_dir: &Path, args: &[&str]) -> Output {
    Command::new(armrl_bin())
        .arg("eval")
        .arg(run_dir)
        .args(args)
        .output()
        .expect("armrl runs")
}

/// The single run directory below `runs/<experiment>/`.
pub fn only_run_dir(runs: &Path, experiment: &str) -> PathBuf {
    let dir = runs.join(experiment);
    let mut entries: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .collect();
    assert_eq!(entries.len(), 1, "{entries:?}");
    entries.pop().expect("one run")
}

/// Parses a JSON file.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Text of a process's stderr.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Pids of live processes whose command line contains `needle`.
pub fn pids_with(needle: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(pid) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        if let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) {
                pids.push(pid);
            }
        }
    }
    pids
}

/// The fields of one protobuf message, by field number: varints and fixed-width integers
/// as `u64`, length-delimited fields as bytes. Enough to read Foxglove's messages and
/// their schemas without the writer's code.
pub fn protobuf_fields(mut b: &[u8]) -> Vec<(u64, Result<u64, Vec<u8>>)> {
    fn varint(b: &mut &[u8]) -> u64 {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = b[0];
            *b = &b[1..];
            v |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                break;
            }
        }
        v
    }
    let mut out = Vec::new();
    while !b.is_empty() {
        let key = varint(&mut b);
        let (field, wire) = (key >> 3, key & 7);
        match wire {
            0 => out.push((field, Ok(varint(&mut b)))),
            1 => {
                out.push((field, Ok(u64::from_le_bytes(b[..8].try_into().unwrap()))));
                b = &b[8..];
            }
            2 => {
                let n = varint(&mut b) as usize;
                out.push((field, Err(b[..n].to_vec())));
                b = &b[n..];
            }
            5 => {
                let v = u32::from_le_bytes(b[..4].try_into().unwrap());
                out.push((field, Ok(u64::from(v))));
                b = &b[4..];
            }
            w => panic!("protobuf wire type {w} not expected here"),
        }
    }
    out
}

/// Field name → number of message `name` in a protobuf schema (a `FileDescriptorSet`, as
/// MCAP stores it).
pub fn protobuf_field_numbers(descriptor_set: &[u8], name: &str) -> Vec<(String, u64)> {
    let bytes = |v: &Result<u64, Vec<u8>>| v.clone().err().unwrap_or_default();
    for (f, file) in protobuf_fields(descriptor_set) {
        if f != 1 {
            continue;
        }
        for (f, msg) in protobuf_fields(&bytes(&file)) {
            if f != 4 {
                continue;
            }
            let msg = protobuf_fields(&bytes(&msg));
            let msg_name = msg
                .iter()
                .find(|(f, _)| *f == 1)
                .map(|(_, v)| String::from_utf8_lossy(&bytes(v)).into_owned());
            if msg_name.as_deref() != Some(name) {
                continue;
            }
            return msg
                .iter()
                .filter(|(f, _)| *f == 2)
                .map(|(_, field)| {
                    let field = protobuf_fields(&bytes(field));
                    let n = field.iter().find(|(f, _)| *f == 1).map(|(_, v)| bytes(v));
                    let number = field
                        .iter()
                        .find(|(f, _)| *f == 3)
                        .and_then(|(_, v)| v.clone().ok());
                    (
                        String::from_utf8_lossy(&n.unwrap_or_default()).into_owned(),
                        number.unwrap_or(0),
                    )
                })
                .collect();
        }
    }
    Vec::new()
}
