//! A run whose disk fills up in the middle (a small tmpfs, filled to the last page while
//! the run trains, then freed): checkpoints, replay snapshots, the recording and the CSVs
//! that cannot be written are reported, leave the previous files intact, and training
//! goes on to the end of its budget; nothing half-written stays, and the run resumes
//! from its newest whole checkpoint. Needs root (it mounts the tmpfs); skipped otherwise, saying
//! so (a failure under `ARMRL_REQUIRE_ALL_TESTS=1`).

use armrl_tests::{RunStatus, only_run_dir, read_json, read_mcap, read_summary, skip, workspace};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A tmpfs mounted for the test, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Self {
        std::fs::create_dir_all(dir).unwrap();
        let st = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .expect("mount runs");
        assert!(st.success(), "cannot mount a tmpfs on {}", dir.display());
        Self(dir.to_path_buf())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// Fills the filesystem of `path` to its last byte with the file `path`.
fn fill(path: &Path) {
    let mut f = std::fs::File::create(path).unwrap();
    for chunk in [1 << 16, 4096, 1] {
        let block = vec![0u8; chunk];
        while f.write_all(&block).is_ok() {}
    }
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(files_under(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn a_full_disk_loses_no_whole_file_and_training_goes_on() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        skip("mounting the small tmpfs it fills needs root");
        return;
    }
    let disk = Tmpfs::mount(
        &std::env::temp_dir().join(format!("armrl-e2e-{}-full-disk", std::process::id())),
        "6m",
    );
    let runs = disk.0.join("runs");
    std::fs::create_dir_all(&runs).unwrap();
    let experiment = disk.0.join("full.yaml");
    let text = std::fs::read_to_string(workspace().join("deploy/experiments/smoke.yaml"))
        .unwrap()
        .replace("experiment: smoke", "experiment: full")
        .replace("total_env_steps: 3000", "total_env_steps: 60000")
        .replace(
            "  error_buffer: 512.0",
            "  error_buffer: 512.0\n  snapshot_every_s: 0.3",
        );
    // The recording's writer at training's priority: at idle priority, on a machine kept
    // busy by other tests, it may not have written its first chunk before the disk fills.
    let text = format!("{text}\nrecord:\n  priority: normal\n");
    std::fs::write(&experiment, text).unwrap();

    let mut child = Command::new(armrl_tests::armrl_bin())
        .arg("train")
        .arg(&experiment)
        .arg("--runs-dir")
        .arg(&runs)
        .args(["--eval-episodes", "2"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let err = Arc::new(Mutex::new(String::new()));
    let reader = {
        let err = err.clone();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                let mut e = err.lock().unwrap();
                e.push_str(&line);
                e.push('\n');
            }
        })
    };
    let stderr = || err.lock().unwrap().clone();
    let wait = |what: &str, done: &dyn Fn() -> bool| {
        let t0 = Instant::now();
        while !done() {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "{what} did not happen within 60 s; stderr:\n{}",
                stderr()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    };

    // The disk fills once the run has a checkpoint and a snapshot ...
    let has = |sub: &str, prefix: &str| {
        std::fs::read_dir(runs.join("full"))
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|d| std::fs::read_dir(d.path().join(sub)).ok())
            .flatten()
            .flatten()
            .any(|f| f.file_name().to_string_lossy().starts_with(prefix))
    };
    // ... and its recording holds a first whole chunk (written every 2 s): what a full disk
    // must leave readable.
    let recorded = || {
        std::fs::read_dir(runs.join("full"))
            .into_iter()
            .flatten()
            .flatten()
            .map(|d| d.path().join("run.mcap"))
            .any(|p| p.exists() && read_mcap(&p).counts.values().sum::<usize>() > 0)
    };
    wait("a first checkpoint, snapshot and recorded chunk", &|| {
        has("checkpoints", "sac-") && has("replay", "snapshot.bin") && recorded()
    });
    let filler = disk.0.join("filler");
    fill(&filler);
    wait("the learner's and replay's write failures", &|| {
        let e = stderr();
        e.contains("learner could not write a checkpoint")
            && e.contains("replay could not write its snapshot or its log")
    });
    // Room again: the run goes on writing.
    std::fs::remove_file(&filler).unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the run did not end"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    reader.join().unwrap();
    let err = stderr();
    assert!(status.success(), "{err}");

    let dir = only_run_dir(&runs, "full");
    let summary = read_summary(&dir);
    assert_eq!(summary.status, RunStatus::Completed, "{err}");
    assert_eq!(summary.env_steps, 60000, "training went on to its budget");
    let w = summary.write_failures;
    assert!(w.learner >= 1 && w.replay >= 1, "{w:?}");
    assert!(
        err.contains("files could not be written during the run"),
        "{err}"
    );

    // The learner's newest checkpoint is whole, the failures are in its summary.
    let learner = read_json(&dir.join("roles/learner.json"));
    assert!(
        learner["checkpoint_failures"].as_u64().unwrap() >= 1,
        "{learner}"
    );
    assert!(
        learner["checkpoint_error"]
            .as_str()
            .unwrap()
            .contains("No space left on device"),
        "{learner}"
    );
    // Replay's snapshot, its log or both could not be written; acknowledgements waited for
    // the log, and no step was lost (the actors held theirs meanwhile).
    let replay = read_json(&dir.join("roles/replay.json"));
    assert!(
        replay["snapshot_failures"].as_u64().unwrap() + replay["log_failures"].as_u64().unwrap()
            >= 1,
        "{replay}"
    );
    assert_eq!(replay["lost_total"], 0, "{replay}");
    let sent: u64 = summary
        .actors
        .iter()
        .map(|a| a["steps_sent"].as_u64().unwrap())
        .sum();
    assert_eq!(replay["inserts_total"].as_u64().unwrap(), sent, "{replay}");

    // Nothing half-written is left behind.
    let files = files_under(&dir);
    let tmp: Vec<_> = files
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "tmp"))
        .collect();
    assert!(tmp.is_empty(), "temporary files left: {tmp:?}");

    // No row of the CSVs was lost: the rows waited for room.
    let rows = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    let widths: Vec<usize> = rows.lines().map(|l| l.split(',').count()).collect();
    assert!(widths.iter().all(|&n| n == widths[0]), "a torn CSV row");
    assert_eq!(
        (rows.lines().count() - 1) as u64,
        summary.episodes,
        "episodes.csv has every episode"
    );

    // A recording that hit the full disk ended at its last whole chunk.
    if w.recorder > 0 {
        let recorder = read_json(&dir.join("roles/recorder.json"));
        assert!(recorder["write_error"].is_string(), "{recorder}");
        let read = read_mcap(&dir.join("run.mcap"));
        assert!(read.counts.values().sum::<usize>() > 0, "{recorder}");
    }

    // The run resumes from its newest whole checkpoint.
    let newest = learner["checkpoint"].as_str().unwrap().to_string();
    let out = Command::new(armrl_tests::armrl_bin())
        .arg("train")
        .arg("--resume")
        .arg(&dir)
        .args(["--total-env-steps", "63000", "--eval-episodes", "0", "-q"])
        .output()
        .unwrap();
    let resumed_err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{resumed_err}");
    let log = std::fs::read_to_string(dir.join("logs/learner.log")).unwrap();
    assert!(
        log.contains(&format!("resuming from {newest}")),
        "the resumed learner starts from {newest}:\n{log}"
    );
    assert_eq!(read_summary(&dir).env_steps, 63000);
}
