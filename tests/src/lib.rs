//! Helpers of the end-to-end tests: find the real `armrl` binary, make scratch directories,
//! run experiments and read what they leave behind.

#![forbid(unsafe_code)]

pub use armrl_run::records::{RunStatus, Summary};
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

/// The environment variable that turns every skip into a failure (`.ci/run` sets it to 1, so
/// CI always runs every test).
pub const REQUIRE_ALL_TESTS: &str = "ARMRL_REQUIRE_ALL_TESTS";

/// Says that the running test is skipped because this machine lacks `why`, where the user
/// sees it: straight to the terminal's stderr, past the test harness's capture of a passing
/// test's output (`SKIPPED <test>: <why>`). With [`REQUIRE_ALL_TESTS`]`=1` it fails the test
/// instead. The test returns after calling it.
pub fn skip(why: &str) {
    use std::io::Write;
    let thread = std::thread::current();
    let test = thread.name().filter(|n| *n != "main").unwrap_or("a test");
    if std::env::var_os(REQUIRE_ALL_TESTS).is_some_and(|v| v == "1") {
        panic!("{test} cannot run: {why} ({REQUIRE_ALL_TESTS}=1 refuses skips)");
    }
    // `eprintln!` would be captured and shown only if the test failed.
    let _ = writeln!(std::io::stderr().lock(), "SKIPPED {test}: {why}");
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

/// Runs `armrl train <experiment> --runs-dir <runs>` to completion (its final evaluation
/// on 2 episodes, to keep the visual smoke runs short).
pub fn train(experiment: &Path, runs: &Path) -> Output {
    Command::new(armrl_bin())
        .arg("train")
        .arg(experiment)
        .arg("--runs-dir")
        .arg(runs)
        .args(["--eval-episodes", "2"])
        .output()
        .expect("armrl runs")
}

/// Trains `deploy/experiments/<experiment>.yaml` into a fresh scratch directory named
/// `scratch_name`, asserting that it exits 0 and that its summary says `completed`; gives
/// the runs directory, the run directory and the summary.
pub fn train_completed(experiment: &str, scratch_name: &str) -> (PathBuf, PathBuf, Summary) {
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
    let summary = read_summary(&dir);
    assert_eq!(summary.status, RunStatus::Completed, "{summary:?}");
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

/// The `summary.json` of the run in `run_dir`, read through the type that wrote it.
pub fn read_summary(run_dir: &Path) -> Summary {
    Summary::read(&run_dir.join("summary.json")).unwrap_or_else(|e| panic!("{e:#}"))
}

/// Parses a JSON file.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A child process killed (and reaped) when dropped, so a failing test leaves none
/// behind (a leftover would hold the test's output pipe open).
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Polls `done` every 50 ms until it holds; panics naming `what` after `limit`.
pub fn wait_until(what: &str, limit: std::time::Duration, mut done: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !done() {
        assert!(t0.elapsed() < limit, "{what}: not within {limit:?}");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// Whether process `pid` has ended (gone, or a zombie waiting to be reaped).
pub fn ended(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).map_or(true, |stat| {
        stat.rsplit(')')
            .next()
            .is_some_and(|rest| rest.trim_start().starts_with('Z'))
    })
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

/// What the plain `mcap` reader finds in a recording.
#[derive(Debug, Default)]
pub struct McapRead {
    /// Channels from the summary (topic, schema name, message encoding), sorted; empty when
    /// the file has no summary (its writer was killed).
    pub channels: Vec<(String, String, String)>,
    /// Messages per topic that read back.
    pub counts: std::collections::BTreeMap<String, usize>,
    /// Each topic's first message: its schema's data and the message's.
    pub first: std::collections::BTreeMap<String, (Vec<u8>, Vec<u8>)>,
    /// Each topic's last message's data.
    pub last: std::collections::BTreeMap<String, Vec<u8>>,
    /// Every message read back; false when an unfinished chunk ended the stream.
    pub complete: bool,
}

impl McapRead {
    /// Messages on `topic`.
    pub fn count(&self, topic: &str) -> usize {
        self.counts.get(topic).copied().unwrap_or(0)
    }

    /// The last message on `topic`, as JSON.
    pub fn last_json(&self, topic: &str) -> serde_json::Value {
        let data = self
            .last
            .get(topic)
            .unwrap_or_else(|| panic!("no message on {topic}"));
        serde_json::from_slice(data).unwrap_or_else(|e| panic!("{topic}: {e}"))
    }
}

/// Reads the MCAP file at `path` with the plain `mcap` crate (not the writer's code).
pub fn read_mcap(path: &Path) -> McapRead {
    let buf = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut read = McapRead {
        complete: true,
        ..Default::default()
    };
    if let Ok(Some(summary)) = mcap::Summary::read(&buf) {
        read.channels = summary
            .channels
            .values()
            .map(|c| {
                let s = c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                (c.topic.clone(), s, c.message_encoding.clone())
            })
            .collect();
        read.channels.sort();
    }
    let Ok(stream) = mcap::MessageStream::new(&buf) else {
        read.complete = false;
        return read;
    };
    for m in stream {
        let Ok(m) = m else {
            read.complete = false;
            break;
        };
        let topic = m.channel.topic.clone();
        *read.counts.entry(topic.clone()).or_default() += 1;
        read.first.entry(topic.clone()).or_insert_with(|| {
            let schema = m.channel.schema.as_ref().map(|s| s.data.to_vec());
            (schema.unwrap_or_default(), m.data.to_vec())
        });
        read.last.insert(topic, m.data.to_vec());
    }
    read
}

/// A `foxglove.RawImage` decoded by the field numbers of the schema stored with it:
/// width, height, encoding and the length of its data.
pub fn raw_image(schema: &[u8], data: &[u8]) -> (u64, u64, String, usize) {
    let numbers = protobuf_field_numbers(schema, "RawImage");
    let number = |name: &str| {
        numbers
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("RawImage has no {name}: {numbers:?}"))
            .1
    };
    let fields = protobuf_fields(data);
    let get = |name: &str| {
        fields
            .iter()
            .find(|(f, _)| *f == number(name))
            .unwrap_or_else(|| panic!("no {name} in the image"))
            .1
            .clone()
    };
    let int = |name: &str| get(name).unwrap_or_else(|_| panic!("{name} is not a number"));
    let bytes = |name: &str| {
        get(name)
            .err()
            .unwrap_or_else(|| panic!("{name} is not bytes"))
    };
    (
        int("width"),
        int("height"),
        String::from_utf8_lossy(&bytes("encoding")).into_owned(),
        bytes("data").len(),
    )
}
