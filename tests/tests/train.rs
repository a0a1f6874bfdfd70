//! End-to-end: the real `armrl train` on tiny experiments, with real processes, iceoryx2
//! shared memory, rapier and the burn learner. Checks nothing is lost, the rate limiter
//! holds its band, weights reach the actors, and stops and failures are clean.

use armrl_run::records;
use armrl_tests::{
    RunStatus, only_run_dir, pids_with, read_json, read_summary, scratch, stderr, train,
    train_completed, workspace,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn smoke() -> PathBuf {
    workspace().join("deploy/experiments/smoke.yaml")
}

fn u(v: &serde_json::Value, key: &str) -> u64 {
    v.get(key)
        .and_then(|x| x.as_u64())
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// The run's recording carries the learner's statistics as `message`, under the names of
/// its `learner.csv`'s `columns`, with the values of that file's rows: the first and last
/// `/learner` messages are each found among the rows by their update count, and every named
/// field equals its column (both f32 as the learner sent them).
fn assert_learner_messages_are_its_csv(dir: &Path, message: &str, columns: [&str; 6]) {
    let read = armrl_tests::read_mcap(&dir.join("run.mcap"));
    assert!(
        read.channels
            .iter()
            .any(|(t, schema, _)| t == "/learner" && schema == message),
        "{:?}",
        read.channels
    );
    let csv = std::fs::read_to_string(dir.join("learner.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("{name} not in {header:?}"))
    };
    let first: serde_json::Value = serde_json::from_slice(&read.first["/learner"].1).unwrap();
    for m in [first, read.last_json("/learner")] {
        let updates = m["updates"].as_u64().unwrap().to_string();
        let row = rows
            .iter()
            .find(|r| r[col("updates")] == updates)
            .unwrap_or_else(|| panic!("no learner.csv row of {updates} updates: {m}"));
        for name in columns.iter().chain(&["updates_per_s"]) {
            let recorded = m[*name]
                .as_f64()
                .unwrap_or_else(|| panic!("{name} missing in {m}"))
                as f32;
            let written: f32 = row[col(name)].parse().unwrap();
            assert_eq!(recorded, written, "{name}: {m} vs {row:?}");
        }
        for other in ["critic_loss", "alpha", "value_loss", "entropy"] {
            assert!(
                columns.contains(&other) || m.get(other).is_none(),
                "{other} in {m}"
            );
        }
    }
}

#[test]
fn smoke_run_loses_nothing_keeps_the_ratio_and_delivers_weights() {
    let (runs, dir, summary) = train_completed("smoke", "smoke");
    assert_learner_messages_are_its_csv(
        &dir,
        "armrl.SacLearnerStats",
        [
            "critic_loss",
            "actor_loss",
            "alpha_loss",
            "alpha",
            "q_mean",
            "log_pi_mean",
        ],
    );

    // Nothing lost: every step each actor sent was inserted, and replay refused none.
    let replay = &summary.replay;
    let per_actor = replay["inserts_per_actor"].as_array().unwrap();
    let actors = &summary.actors;
    assert_eq!(actors.len(), 2);
    assert_eq!(per_actor.len(), 2);
    let mut sent_total = 0;
    for (i, a) in actors.iter().enumerate() {
        let sent = u(a, "steps_sent");
        assert!(sent > 0);
        assert_eq!(per_actor[i].as_u64(), Some(sent), "actor {i}: {a}");
        assert_eq!(u(a, "steps_acknowledged"), sent);
        assert_eq!(u(a, "steps_dropped"), 0);
        sent_total += sent;
    }
    assert_eq!(u(replay, "inserts_total"), sent_total);
    assert_eq!(u(replay, "rejected_total"), 0);
    assert_eq!(summary.env_steps, 3000);

    // Samples per insert within the limiter's band (smoke.yaml: 16 per insert, min size
    // 200, error buffer 512). Sampling is enforced exactly; inserts may overshoot by what
    // the actors sent before they saw the credit run out.
    let (spi, min_size, error) = (16.0, 200.0, 512.0);
    let learner = &summary.learner;
    let updates = u(learner, "updates");
    assert!(updates > 0);
    assert_eq!(u(learner, "samples_total"), updates * 32);
    let diff = u(replay, "inserts_total") as f64 * spi - u(replay, "samples_total") as f64;
    let target = spi * min_size;
    assert!(
        diff >= target - error,
        "sampled ahead of the band: diff {diff}"
    );
    assert!(
        diff <= target + error + 64.0 * spi,
        "sampling fell behind the band: diff {diff}"
    );

    // Weights flowed: every actor acted with weights produced by updates (v1 is the
    // initial policy, so > 1).
    for a in actors {
        assert!(u(a, "max_weights_version_used") > 1, "{a}");
        assert!(u(a, "policy_steps") > 0, "{a}");
    }

    // What the run leaves behind.
    let ckpt = PathBuf::from(learner["checkpoint"].as_str().expect("checkpoint path"));
    assert!(
        ckpt.exists() && ckpt.starts_with(&dir),
        "{}",
        ckpt.display()
    );
    for f in [
        "config.yaml",
        "run.json",
        "episodes.csv",
        "learner.csv",
        "logs/replay.log",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let episodes = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    assert!(episodes.lines().count() > 10, "{episodes}");
    // The resolved config is itself a valid experiment.
    let check = Command::new(armrl_tests::armrl_bin())
        .arg("check")
        .arg(dir.join("config.yaml"))
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", stderr(&check));

    // `armrl train` evaluated its final policy (2 episodes in the tests) as it ended.
    let stem = ckpt.file_stem().unwrap().to_str().unwrap();
    let report = read_json(&dir.join(format!("eval-{stem}.json")));
    assert_eq!(report["episodes"], 2, "{report}");
    assert_eq!(report["policy"], "learned", "{report}");
    // smoke.yaml normalises observations and averages the policy: the learner estimated
    // the statistics before its first update, and evaluation read the average.
    assert_eq!(report["weights"], "average", "{report}");
    let log = std::fs::read_to_string(dir.join("logs/learner.log")).unwrap();
    assert!(
        log.contains("observation normaliser from 4096 rows"),
        "{log}"
    );
    // The newest checkpoint evaluates on fresh episodes and the report is written.
    let eval = armrl_tests::eval(&dir, &["--episodes", "2"]);
    assert!(eval.status.success(), "{}", stderr(&eval));
    let report = read_json(&dir.join(format!("eval-{stem}.json")));
    assert_eq!(report["episodes"], 2);
    assert_eq!(report["distances_m"].as_array().unwrap().len(), 2);
    let median = report["final_distance_m"]["median"].as_f64().unwrap();
    assert!(median.is_finite() && median >= 0.0, "{report}");
    // Another inverse kinematics is for end-effector policies only: a joint velocity run
    // says so.
    let ik = armrl_tests::eval(&dir, &["--episodes", "1", "--ik", "qp"]);
    assert_eq!(ik.status.code(), Some(1), "{}", stderr(&ik));
    assert!(
        stderr(&ik).contains("--ik applies to the pusher's end-effector control only"),
        "{}",
        stderr(&ik)
    );
    std::fs::remove_dir_all(runs).unwrap();
}

#[test]
fn a_ppo_smoke_run_takes_every_fragment_once_through_the_queue_table() {
    let (_runs, dir, summary) = train_completed("smoke-ppo", "smoke-ppo");
    // PPO's statistics under PPO's names in the recording (not SAC's), as in learner.csv.
    assert_learner_messages_are_its_csv(
        &dir,
        "armrl.PpoLearnerStats",
        [
            "value_loss",
            "l_clip",
            "kl",
            "entropy",
            "v_mean",
            "behaviour_gap",
        ],
    );
    let replay = &summary.replay;
    let queue = &replay["queue"];
    // Every step inserted; every transition in a fragment handed out once, dropped as too
    // old (counted), or still queued or open at the stop: none lost.
    let actors = &summary.actors;
    let sent: u64 = actors.iter().map(|a| u(a, "steps_sent")).sum();
    assert_eq!(u(replay, "inserts_total"), sent);
    assert_eq!(u(replay, "rejected_total"), 0);
    assert_eq!(summary.env_steps, 4000);
    // 2 actors × 40 episodes of 100 steps: 4000 transitions, 80 fragments of 50.
    assert_eq!(u(queue, "transitions"), 4000, "{queue}");
    assert_eq!(u(queue, "fragments_in"), 80, "{queue}");
    let (out, stale) = (u(queue, "fragments_out"), u(queue, "fragments_stale"));
    let left = u(replay, "queue_left");
    assert!(left <= 8, "{replay}");
    assert!(out + stale <= 80 && out + stale + left >= 80, "{replay}");
    assert!(
        out >= 60,
        "the learner took only {out} of 80 fragments: {replay}"
    );
    // Whole batches of 4 fragments × 50 steps, 4 epochs of 4 minibatches each (the batch
    // in flight at the stop may have been sent and not trained on).
    let learner = &summary.learner;
    let (trained, served) = (
        u(learner, "samples_total") / 200,
        u(replay, "batches_served"),
    );
    assert_eq!(u(learner, "samples_total") % 200, 0, "{learner}");
    assert!(
        trained == served || trained + 1 == served,
        "{learner} {replay}"
    );
    assert_eq!(u(learner, "updates"), 16 * trained);
    // PPO acts with its policy from the first step: no random actions, new weights used.
    for a in actors {
        assert_eq!(u(a, "policy_steps"), u(a, "env_steps"), "{a}");
        assert!(u(a, "max_weights_version_used") > 2, "{a}");
    }
    // The learner's scalars under PPO's names; a PPO checkpoint, evaluated at the end.
    let csv = std::fs::read_to_string(dir.join("learner.csv")).unwrap();
    assert!(
        csv.starts_with(
            "wall_time_s,updates,samples_total,weights_version,value_loss,l_clip,kl,entropy"
        ),
        "{csv}"
    );
    let ckpt = learner["checkpoint"].as_str().unwrap();
    assert!(ckpt.contains("/checkpoints/ppo-"), "{ckpt}");
    let stem = Path::new(ckpt).file_stem().unwrap().to_str().unwrap();
    let report = read_json(&dir.join(format!("eval-{stem}.json")));
    assert_eq!(report["episodes"], 2, "{report}");
    // Where the policy's mean saturated the action: a fraction per action element.
    let beyond = report["action_mean_beyond_bound_fraction"]
        .as_array()
        .unwrap();
    assert_eq!(beyond.len(), 6, "{report}");
    assert!(
        beyond
            .iter()
            .all(|f| (0.0..=1.0).contains(&f.as_f64().unwrap())),
        "{report}"
    );
    // Sampled as the actors act: a report of its own, other episodes than the mean's.
    let sampled = armrl_tests::eval(
        &dir,
        &["--episodes", "2", "--no-mcap", "--noise-scale", "1"],
    );
    assert!(sampled.status.success(), "{}", stderr(&sampled));
    let noisy = read_json(&dir.join(format!("eval-{stem}-noise1.json")));
    assert_eq!(noisy["noise_scale"], 1.0, "{noisy}");
    assert_ne!(
        noisy["distances_m"], report["distances_m"],
        "{noisy} {report}"
    );
    let bad = armrl_tests::eval(&dir, &["--noise-scale", "nan"]);
    assert!(!bad.status.success());
    assert!(
        stderr(&bad).contains("not a noise scale"),
        "{}",
        stderr(&bad)
    );
}

#[test]
fn a_sweep_runs_experiments_times_seeds_and_tabulates_them() {
    let dir = scratch("sweep");
    let runs = dir.join("runs");
    let smoke = smoke();
    let sweep = write(
        &dir,
        "sweep.yaml",
        &format!(
            "sweep: tiny\nexperiments: [{}]\nseeds: [3, 4]\ntotal_env_steps: 1200\neval_episodes: 1\n",
            smoke.display()
        ),
    );
    let out = Command::new(armrl_tests::armrl_bin())
        .arg("sweep")
        .arg(&sweep)
        .arg("--runs-dir")
        .arg(&runs)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let results = only_run_dir(&runs.join("sweeps"), "tiny");
    let rows = read_json(&results.join("results.json"));
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for (row, seed) in rows.iter().zip([3, 4]) {
        assert_eq!(row["seed"], seed);
        assert_eq!(row["status"], "completed", "{row}");
        assert_eq!(row["env_steps"], 1200);
        assert!(
            row["eval_median_distance_m"].as_f64().unwrap().is_finite(),
            "{row}"
        );
        let limit = row["eval_joint_limit_fraction"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&limit), "{row}");
    }
    let md = std::fs::read_to_string(results.join("results.md")).unwrap();
    assert_eq!(md.lines().count(), 4, "{md}");
    assert!(results.join("results.csv").exists());

    // Going on with it: both runs are done, so --continue carries them over and runs
    // nothing (no new run directory), in a table of its own.
    let sweep_again = |extra: &[&str]| {
        Command::new(armrl_tests::armrl_bin())
            .arg("sweep")
            .arg(&sweep)
            .arg("--runs-dir")
            .arg(&runs)
            .args(extra)
            .output()
            .unwrap()
    };
    let dry = sweep_again(&["--continue", "--dry-run"]);
    assert!(dry.status.success(), "{}", stderr(&dry));
    let plan = String::from_utf8_lossy(&dry.stdout).to_string();
    assert_eq!(plan.matches(": done in ").count(), 2, "{plan}");
    let again = sweep_again(&["--continue"]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert_eq!(
        stderr(&again).matches("carried over").count(),
        2,
        "{}",
        stderr(&again)
    );
    let runs_of_tiny = std::fs::read_dir(runs.join("smoke")).unwrap().count();
    assert_eq!(runs_of_tiny, 2, "no run was made again");
    let mut tables: Vec<_> = std::fs::read_dir(runs.join("sweeps/tiny"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    tables.sort();
    assert_eq!(tables.len(), 2);
    let carried = read_json(&tables[1].join("results.json"));
    assert_eq!(carried, read_json(&results.join("results.json")));
    // Without --continue the plan is to run both again.
    let fresh = sweep_again(&["--dry-run"]);
    assert_eq!(
        String::from_utf8_lossy(&fresh.stdout)
            .matches("1200 env steps")
            .count(),
        2
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn realtime_actors_keep_the_control_period_and_never_wait_for_the_learner() {
    let dir = scratch("realtime");
    let runs = dir.join("runs");
    let text = std::fs::read_to_string(smoke())
        .unwrap()
        .replace("experiment: smoke", "experiment: realtime")
        .replace("total_env_steps: 3000", "total_env_steps: 300")
        .replace("mode: simulation", "mode: realtime")
        .replace("learning_starts: 400", "learning_starts: 100")
        .replace("min_size_to_sample: 200", "min_size_to_sample: 100")
        .replace("episode_steps: 100", "episode_steps: 50");
    let out = train(&write(&dir, "realtime.yaml", &text), &runs);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = only_run_dir(&runs, "realtime");
    let summary = read_summary(&run);
    // 150 steps per actor at 50 Hz cannot take less than 3 s of wall time.
    assert!(summary.wall_time_s >= 2.9, "{summary:?}");
    // Nor can any of an actor's 50-step episodes take less than 1 s: the period is kept
    // step by step, not made up at the end. (The supervisor stamps an episode when it
    // drains it, so each end is late by up to one of its polls.)
    let rows = records::episodes(&run).unwrap();
    for id in 0..2 {
        let ends: Vec<f64> = rows
            .iter()
            .filter(|r| r.actor_id == id)
            .map(|r| r.wall_time_s)
            .collect();
        assert_eq!(ends.len(), 3, "{rows:?}");
        for w in ends.windows(2) {
            assert!(
                w[1] - w[0] >= 0.8,
                "actor {id}: episodes ended at {ends:?} s"
            );
        }
    }
    for a in &summary.actors {
        assert_eq!(u(a, "env_steps"), 150);
        // The loop has room in its 20 ms period (a step costs well under it), and most
        // steps started on time: a missed deadline is counted, not caught up.
        assert!(a["cycle_time_p50_us"].as_f64().unwrap() < 20_000.0, "{a}");
        assert!(u(a, "deadline_misses") < 75, "{a}");
        assert_eq!(a["rate_limited_s"].as_f64(), Some(0.0), "{a}");
        // Replay keeps up with 2 × 50 steps/s: nothing dropped, everything acknowledged.
        assert_eq!(u(a, "steps_dropped"), 0);
        assert_eq!(u(a, "steps_acknowledged"), u(a, "steps_sent"));
    }
    std::fs::remove_dir_all(dir).unwrap();
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn bad_experiments_are_refused_before_any_process_starts() {
    let dir = scratch("bad");
    let runs = dir.join("runs");
    let cases = [
        (
            "unknown.yaml",
            "experiment: x\ntotal_env_steps: 100\nreplay:\n  capacty: 5\n",
            vec!["unknown.yaml", "line 4", "capacty"],
        ),
        (
            "zero.yaml",
            "experiment: x\ntotal_env_steps: 100\nreplay:\n  min_size_to_sample: 10\nactors:\n  count: 0\n",
            vec!["zero.yaml", "actors.count: 0", "--listen"],
        ),
        (
            "small.yaml",
            "experiment: x\ntotal_env_steps: 1000\nreplay:\n  capacity: 64\n  min_size_to_sample: 10\n",
            vec!["small.yaml:4", "replay.capacity", "batch_size (256)"],
        ),
        (
            "type.yaml",
            "experiment: x\ntotal_env_steps: lots\n",
            vec!["type.yaml", "total_env_steps"],
        ),
        (
            "urdf.yaml",
            "experiment: x\ntotal_env_steps: 100\nreplay:\n  min_size_to_sample: 10\nenv:\n  pusher:\n    urdf: missing/arm.urdf\n",
            vec!["missing/arm.urdf", "No such file"],
        ),
        (
            "garbage.yaml",
            "experiment: x\ntotal_env_steps: 100\nreplay:\n  min_size_to_sample: 10\nenv:\n  pusher:\n    urdf: garbage.urdf\n",
            vec!["garbage.urdf"],
        ),
        (
            "dangling.yaml",
            "experiment: x\ntotal_env_steps: 100\nreplay:\n  min_size_to_sample: 10\nenv:\n  pusher:\n    urdf: dangling.urdf\n",
            vec!["dangling.urdf", "joint \"j1\" names child link \"ghost\""],
        ),
    ];
    // A file that is not URDF at all, and one whose joint leads to a link it lacks (the
    // physics library's loader panicked on that).
    write(&dir, "garbage.urdf", "<robot name=\"g\"><link name=");
    write(
        &dir,
        "dangling.urdf",
        r#"<robot name="d"><link name="base"/><joint name="j1" type="revolute"><parent link="base"/><child link="ghost"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#,
    );
    for (name, text, expected) in cases {
        let path = write(&dir, name, text);
        let out = train(&path, &runs);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        for e in expected {
            assert!(err.contains(e), "{name}: {e:?} not in:\n{err}");
        }
        assert!(!err.contains("panicked"), "{err}");
    }
    assert!(
        !runs.exists(),
        "a refused experiment must not create a run directory"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

/// A smoke experiment long enough to be stopped in the middle.
fn long_smoke(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(smoke())
        .unwrap()
        .replace("experiment: smoke", "experiment: long")
        .replace("total_env_steps: 3000", "total_env_steps: 10000000");
    write(dir, "long.yaml", &text)
}

fn spawn_train(experiment: &Path, runs: &Path) -> std::process::Child {
    Command::new(armrl_tests::armrl_bin())
        .arg("train")
        .arg(experiment)
        .arg("--runs-dir")
        .arg(runs)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits until some learner updates have happened in the run under `runs/long`.
fn wait_for_training(runs: &Path, child: &mut std::process::Child) -> PathBuf {
    let t0 = Instant::now();
    loop {
        if let Ok(dir) = std::panic::catch_unwind(|| only_run_dir(runs, "long")) {
            let learner_csv = std::fs::read_to_string(dir.join("learner.csv")).unwrap_or_default();
            if learner_csv.lines().count() > 3 {
                return dir;
            }
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "armrl train ended early"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no training progress within 120 s"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Ctrl-C to a run: it must stop as interrupted (exit 130); gives its stderr.
fn interrupt(child: &mut std::process::Child) -> String {
    // SAFETY: signalling our own child.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let status = wait_exit(child, Duration::from_secs(30));
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(130), "{err}");
    err
}

fn wait_exit(child: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            return st;
        }
        assert!(
            t0.elapsed() < limit,
            "armrl train did not exit within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sigint_stops_every_role_cleanly_and_keeps_a_checkpoint() {
    let dir = scratch("sigint");
    let runs = dir.join("runs");
    let mut child = spawn_train(&long_smoke(&dir), &runs);
    let run_dir = wait_for_training(&runs, &mut child);
    interrupt(&mut child);
    let summary = read_summary(&run_dir);
    assert_eq!(summary.status, RunStatus::Interrupted, "{summary:?}");
    assert!(summary.learner["checkpoint"].is_string(), "{summary:?}");
    // Replay's snapshot of the stop and a finished recording: a resume loses nothing.
    assert!(run_dir.join("replay/snapshot.bin").exists());
    assert!(u(&summary.replay, "snapshots") >= 1, "{summary:?}");
    assert!(armrl_tests::read_mcap(&run_dir.join("run.mcap")).complete);
    // Even interrupted, every step sent was inserted.
    for (i, a) in summary.actors.iter().enumerate() {
        assert_eq!(
            summary.replay["inserts_per_actor"][i].as_u64(),
            Some(u(a, "steps_sent")),
            "{summary:?}"
        );
    }
    assert!(
        pids_with(&run_dir.display().to_string()).is_empty(),
        "roles still running after the stop"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_failing_role_past_its_restarts_fails_the_run_and_is_named() {
    let dir = scratch("fail");
    let runs = dir.join("runs");
    // No restarts for actors: the first death is final.
    let text = std::fs::read_to_string(long_smoke(&dir)).unwrap()
        + "  restart:\n    actor:\n      max_restarts: 0\n";
    let mut child = spawn_train(&write(&dir, "long.yaml", &text), &runs);
    let run_dir = wait_for_training(&runs, &mut child);
    signal_role(&run_dir, "actor --id 1", libc::SIGKILL);
    let status = wait_exit(&mut child, Duration::from_secs(60));
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("actor-1 failed (signal 9)"), "{err}");
    let summary = read_summary(&run_dir);
    assert_eq!(summary.status, RunStatus::Failed);
    assert!(pids_with(&run_dir.display().to_string()).is_empty());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_killed_recorder_leaves_a_readable_recording_and_goes_on_in_a_new_segment() {
    let dir = scratch("recorder-kill");
    let runs = dir.join("runs");
    let text =
        std::fs::read_to_string(long_smoke(&dir)).unwrap() + "\nrecord:\n  every_episodes: 1\n";
    // The writer at training's priority: at idle priority, on a machine kept busy by the
    // other tests, its first chunks could come later than this test waits.
    let text = text + "  priority: normal\n";
    let mut child = spawn_train(&write(&dir, "long.yaml", &text), &runs);
    let run_dir = wait_for_training(&runs, &mut child);
    // Past the recorder's first flushes (every 2 s): the finished chunks hold steps and an
    // episode.
    let mcap = run_dir.join("run.mcap");
    armrl_tests::wait_until(
        "a first episode in run.mcap",
        Duration::from_secs(60),
        || {
            let read = armrl_tests::read_mcap(&mcap);
            read.count("/tf") > 100 && read.count("/episode") > 0
        },
    );
    let pid = signal_role(&run_dir, "recorder", libc::SIGKILL);
    armrl_tests::wait_until("the killed recorder's end", Duration::from_secs(10), || {
        armrl_tests::ended(pid)
    });
    // The file's finished chunks read back with the plain reader; it has no summary.
    let killed = armrl_tests::read_mcap(&mcap);
    assert!(killed.channels.is_empty() && !killed.complete, "{killed:?}");
    assert!(
        killed.count("/tf") > 100 && killed.count("/episode") > 0,
        "{:?}",
        killed.counts
    );
    // Training goes on, and the restarted recorder writes a new segment.
    let updates = learner_lines;
    let before = updates(&run_dir);
    let t0 = Instant::now();
    while updates(&run_dir) <= before + 2 || !run_dir.join("run-1.mcap").exists() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended");
        assert!(t0.elapsed() < Duration::from_secs(60), "no progress");
        std::thread::sleep(Duration::from_millis(100));
    }
    // The new recorder is subscribed once its file exists: learner statistics published
    // after that reach it.
    let since = updates(&run_dir);
    armrl_tests::wait_until(
        "learner statistics after the new segment",
        Duration::from_secs(60),
        || updates(&run_dir) >= since + 2,
    );
    let err = interrupt(&mut child);
    assert!(
        err.contains("armrl: recorder died (signal 9); restarting it"),
        "{err}"
    );
    let summary = read_summary(&run_dir);
    assert_eq!(summary.status, RunStatus::Interrupted, "{summary:?}");
    assert_eq!(summary.restarts.recorder, 1, "{summary:?}");
    assert!(summary.recorder_failure.is_none(), "{summary:?}");
    // The restarted recorder wrote a second segment, finished at the stop.
    let second = armrl_tests::read_mcap(&run_dir.join("run-1.mcap"));
    assert!(
        second.complete && second.count("/learner") > 0,
        "{:?}",
        second.counts
    );
    std::fs::remove_dir_all(dir).unwrap();
}

/// A run's stderr as it comes, read by a thread (the run's end closes it).
fn stderr_so_far(child: &mut std::process::Child) -> std::sync::Arc<std::sync::Mutex<String>> {
    let text = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let mut pipe = std::io::BufReader::new(child.stderr.take().unwrap());
    let out = text.clone();
    std::thread::spawn(move || {
        let mut line = String::new();
        while std::io::BufRead::read_line(&mut pipe, &mut line).is_ok_and(|n| n > 0) {
            out.lock().unwrap().push_str(&line);
            line.clear();
        }
    });
    text
}

#[test]
fn at_the_stop_a_recorder_gets_past_the_stop_timeout_while_it_beats_and_a_hung_one_does_not() {
    let dir = scratch("recorder-stop");
    // Two runs, each stopped while its recorder is frozen (SIGSTOP), as a recorder busy
    // writing what waits for it would hold the stop up: with a long heartbeat timeout the
    // supervisor waits for it past `stop_timeout_s` until a second Ctrl-C kills it; with a
    // short one it is killed as hung once it has been silent that long.
    for (case, heartbeat_s) in [("second-interrupt", 60.0), ("hung", 2.0)] {
        let runs = dir.join(case);
        let text = std::fs::read_to_string(long_smoke(&dir)).unwrap()
            + &format!("  stop_timeout_s: 1.0\n  heartbeat_timeout_s: {heartbeat_s}\n")
            + "record:\n  every_episodes: 1\n";
        let mut child = spawn_train(&write(&dir, "long.yaml", &text), &runs);
        let run_dir = wait_for_training(&runs, &mut child);
        let err = stderr_so_far(&mut child);
        let recorder = signal_role(&run_dir, "recorder", libc::SIGSTOP);
        let t0 = Instant::now();
        // SAFETY: signalling our own child.
        unsafe {
            libc::kill(child.id() as i32, libc::SIGINT);
        }
        let said = |what: &str| err.lock().unwrap().contains(what);
        if case == "second-interrupt" {
            armrl_tests::wait_until(
                "the supervisor waiting for the recorder",
                Duration::from_secs(60),
                || {
                    said(
                        "armrl: the recorder is writing the recorded episodes still waiting for it (Ctrl-C again",
                    )
                },
            );
            assert!(
                t0.elapsed() > Duration::from_secs(1),
                "before the stop timeout"
            );
            assert!(
                child.try_wait().unwrap().is_none(),
                "{}",
                err.lock().unwrap()
            );
            assert!(
                !armrl_tests::ended(recorder),
                "the recorder was not waited for"
            );
            // SAFETY: as above.
            unsafe {
                libc::kill(child.id() as i32, libc::SIGINT);
            }
        }
        let status = wait_exit(&mut child, Duration::from_secs(60));
        armrl_tests::wait_until("stderr's end", Duration::from_secs(10), || {
            said("armrl: interrupted; summary in")
        });
        let err = err.lock().unwrap().clone();
        assert_eq!(status.code(), Some(130), "{err}");
        let why = if case == "hung" {
            // Killed once silent for its heartbeat timeout, not before.
            assert!(t0.elapsed() > Duration::from_secs(2), "{err}");
            "armrl: recorder did not stop within"
        } else {
            "armrl: recorder stopped by a second interrupt; killing it (its recording keeps its whole chunks)"
        };
        assert!(err.contains(why), "{err}");
        assert!(armrl_tests::ended(recorder), "{err}");
        let summary = read_summary(&run_dir);
        assert_eq!(summary.status, RunStatus::Interrupted, "{summary:?}");
        assert!(
            summary
                .recorder_failure
                .as_deref()
                .is_some_and(|f| f.contains("killed")),
            "{summary:?}"
        );
        // What the recorder had not written is not left behind; its file has no summary
        // (it was killed) but is there.
        assert!(!run_dir.join("run.mcap.spool").exists());
        assert!(!armrl_tests::read_mcap(&run_dir.join("run.mcap")).complete);
        assert!(pids_with(&run_dir.display().to_string()).is_empty());
    }
    std::fs::remove_dir_all(dir).unwrap();
}

/// Sends `signal` to the one process whose command line has `role --run-dir <run_dir>`;
/// its pid.
fn signal_role(run_dir: &Path, role: &str, signal: i32) -> u32 {
    let pids = role_pids(run_dir, role);
    assert_eq!(pids.len(), 1, "{role}: {pids:?}");
    // SAFETY: signalling a process this test started (through armrl).
    unsafe {
        libc::kill(pids[0] as i32, signal);
    }
    pids[0]
}

/// The running processes of `role` (`actor --id 1`, `learner`, …) of the run in `run_dir`
/// (a restarted one has more arguments before `--run-dir`).
fn role_pids(run_dir: &Path, role: &str) -> Vec<u32> {
    let role = format!("role {role} ");
    pids_with(&format!("--run-dir {}", run_dir.display()))
        .into_iter()
        .filter(|&p| {
            std::fs::read(format!("/proc/{p}/cmdline")).is_ok_and(|c| {
                String::from_utf8_lossy(&c)
                    .replace('\0', " ")
                    .contains(&role)
            }) && !armrl_tests::ended(p)
        })
        .collect()
}

/// Lines of the run's `learner.csv` so far (its header and one per statistics message).
fn learner_lines(run_dir: &Path) -> usize {
    let path = run_dir.join("learner.csv");
    std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .count()
}

/// Waits until `role` runs in a process other than `old` and the learner has published
/// statistics `lines` more times since (the run is at work again).
fn wait_for_restart(run_dir: &Path, role: &str, old: u32, lines: usize) {
    let learner_lines = || learner_lines(run_dir);
    armrl_tests::wait_until(
        &format!("a new process of {role}"),
        Duration::from_secs(60),
        || role_pids(run_dir, role).iter().any(|&p| p != old),
    );
    let since = learner_lines();
    armrl_tests::wait_until(
        &format!("learner statistics after {role}'s restart"),
        Duration::from_secs(60),
        || learner_lines() >= since + lines,
    );
}

/// No episode id of an actor twice in the run's `episodes.csv`.
fn assert_unique_episodes(run_dir: &Path) {
    let mut seen = std::collections::HashSet::new();
    for row in records::episodes(run_dir).unwrap() {
        assert!(
            seen.insert((row.actor_id, row.episode_id)),
            "episode {} of actor {} twice",
            row.episode_id,
            row.actor_id
        );
    }
}

#[test]
fn a_run_survives_an_actor_the_learner_replay_and_the_recorder_killed_in_turn() {
    let dir = scratch("kill-each");
    let runs = dir.join("runs");
    let text = std::fs::read_to_string(smoke())
        .unwrap()
        .replace("experiment: smoke", "experiment: long")
        .replace("total_env_steps: 3000", "total_env_steps: 60000")
        .replace(
            "  error_buffer: 512.0",
            "  error_buffer: 512.0\n  snapshot_every_s: 0.5",
        )
        + "  restart:\n    actor:\n      backoff_s: 0.2\n    learner:\n      backoff_s: 0.2\n    replay:\n      backoff_s: 0.2\n    recorder:\n      backoff_s: 0.2\n";
    let mut child = spawn_train(&write(&dir, "long.yaml", &text), &runs);
    let run_dir = wait_for_training(&runs, &mut child);
    let has_checkpoint = || {
        std::fs::read_dir(run_dir.join("checkpoints"))
            .unwrap()
            .any(|e| {
                e.unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "safetensors")
            })
    };
    for role in ["actor --id 1", "learner", "replay", "recorder"] {
        let t0 = Instant::now();
        while role == "learner" && !has_checkpoint() {
            assert!(t0.elapsed() < Duration::from_secs(60), "no checkpoint");
            std::thread::sleep(Duration::from_millis(100));
        }
        let pid = signal_role(&run_dir, role, libc::SIGKILL);
        // Past the restart's backoff, with the new process at work.
        wait_for_restart(&run_dir, role, pid, 1);
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended after {role} was killed"
        );
    }
    let status = wait_exit(&mut child, Duration::from_secs(180));
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(0), "{err}");
    for role in ["actor-1", "learner", "replay", "recorder"] {
        assert!(
            err.contains(&format!(
                "armrl: {role} died (signal 9); restarting it in 0.2 s"
            )),
            "{err}"
        );
    }
    let summary = read_summary(&run_dir);
    assert_eq!(summary.status, RunStatus::Completed, "{summary:?}");
    assert_eq!(summary.restarts.actors, 1, "{summary:?}");
    assert_eq!(summary.restarts.learner, 1, "{summary:?}");
    assert_eq!(summary.restarts.recorder, 1, "{summary:?}");
    assert_eq!(summary.restarts.replay, 1, "{summary:?}");
    assert_eq!(summary.deaths.len(), 4, "{summary:?}");
    // The whole budget was taken. Every step sent is inserted once: replay acknowledged
    // only what its log had on disk, and the actors sent again what it had not; none
    // twice. The restarted actor's counter goes on from its predecessor's.
    assert_eq!(summary.env_steps, 60000, "{summary:?}");
    let replay = &summary.replay;
    let actors = &summary.actors;
    let sent: u64 = actors.iter().map(|a| u(a, "steps_sent")).sum();
    let inserted: u64 = replay["inserts_per_actor"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(u(replay, "lost_total"), 0, "{summary:?}");
    assert_eq!(inserted, sent, "{summary:?}");
    assert_eq!(u(replay, "duplicates_total"), 0, "{summary:?}");
    assert_eq!(u(replay, "rejected_total"), 0, "{summary:?}");
    assert!(replay["restored_from"].is_string(), "{summary:?}");
    for (i, a) in actors.iter().enumerate() {
        assert_eq!(u(a, "steps_acknowledged"), u(a, "steps_sent"), "{a}");
        // Per actor id too: each step it sent is stored or lost, once.
        assert_eq!(
            replay["inserts_per_actor"][i].as_u64().unwrap()
                + replay["lost_per_actor"][i].as_u64().unwrap(),
            u(a, "steps_sent"),
            "{summary:?}"
        );
    }
    // No episode id of an actor twice, and weights versions never went backwards, even
    // across the learner's restart from an older checkpoint.
    assert_unique_episodes(&run_dir);
    let versions: Vec<u64> =
        records::read_rows::<records::SacLearnerRow>(&run_dir.join("learner.csv"))
            .unwrap()
            .iter()
            .map(|r| r.weights_version)
            .collect();
    assert!(versions.windows(2).all(|w| w[0] <= w[1]), "{versions:?}");
    let log = std::fs::read_to_string(run_dir.join("logs/learner.log")).unwrap();
    assert!(log.contains("resuming from"), "{log}");
    // The recording goes on in a second segment; both read back.
    assert_eq!(summary.recording.len(), 2, "{summary:?}");
    let second = armrl_tests::read_mcap(&run_dir.join("run-1.mcap"));
    assert!(
        second.complete && second.count("/episode") > 0,
        "{:?}",
        second.counts
    );
    assert!(pids_with(&run_dir.display().to_string()).is_empty());
    std::fs::remove_dir_all(dir).unwrap();
}

/// Trains `text` (experiment `long`) and kills its replay `kills` times, each past the
/// previous restart with the run at work again (the second time while it writes a snapshot,
/// if the test catches one): the run's summary once it completed.
fn kill_replay_during(dir: &Path, text: &str, kills: usize) -> (PathBuf, armrl_tests::Summary) {
    let runs = dir.join("runs");
    let mut child = spawn_train(&write(dir, "long.yaml", text), &runs);
    let run_dir = wait_for_training(&runs, &mut child);
    for k in 0..kills {
        if k == 1 {
            // During a snapshot's write, if one shows within 5 s (they take milliseconds).
            let tmp = run_dir.join("replay/snapshot.tmp");
            let t0 = Instant::now();
            while !tmp.exists() && t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_micros(200));
            }
        }
        let pid = signal_role(&run_dir, "replay", libc::SIGKILL);
        wait_for_restart(&run_dir, "replay", pid, 1);
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended after replay was killed"
        );
    }
    let status = wait_exit(&mut child, Duration::from_secs(180));
    let err = stderr_of(&mut child);
    assert_eq!(status.code(), Some(0), "{err}");
    let summary = read_summary(&run_dir);
    assert_eq!(summary.status, RunStatus::Completed, "{summary:?}");
    assert_eq!(summary.restarts.replay, kills, "{summary:?}");
    (run_dir, summary)
}

/// Every step each actor sent is in replay once: none lost, none twice.
fn assert_every_step_inserted_once(summary: &armrl_tests::Summary) {
    let replay = &summary.replay;
    assert_eq!(u(replay, "lost_total"), 0, "{summary:?}");
    assert_eq!(u(replay, "duplicates_total"), 0, "{summary:?}");
    assert_eq!(u(replay, "rejected_total"), 0, "{summary:?}");
    for (i, a) in summary.actors.iter().enumerate() {
        assert_eq!(
            replay["inserts_per_actor"][i].as_u64().unwrap(),
            u(a, "steps_sent"),
            "{summary:?}"
        );
        assert_eq!(u(a, "steps_acknowledged"), u(a, "steps_sent"), "{a}");
    }
    assert_eq!(replay["durability"], "log", "{replay}");
}

#[test]
fn replay_killed_three_times_loses_no_step_it_acknowledged() {
    let dir = scratch("kill-replay");
    let text = std::fs::read_to_string(smoke())
        .unwrap()
        .replace("experiment: smoke", "experiment: long")
        .replace("total_env_steps: 3000", "total_env_steps: 60000")
        .replace(
            "  error_buffer: 512.0",
            "  error_buffer: 512.0\n  snapshot_every_s: 0.5",
        )
        + "  restart:\n    replay:\n      backoff_s: 0.2\n";
    let (run_dir, summary) = kill_replay_during(&dir, &text, 3);
    assert_eq!(summary.env_steps, 60000, "{summary:?}");
    assert_every_step_inserted_once(&summary);
    // Each restarted replay read its log back after its snapshot.
    let log = std::fs::read_to_string(run_dir.join("logs/replay.log")).unwrap();
    assert_eq!(log.matches("records of the log read").count(), 3, "{log}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn replay_killed_while_its_actors_wait_at_their_bound_loses_nothing() {
    // 10 KiB of unacknowledged steps per actor (37 state steps) and a limiter that never
    // binds: the actors run at their bound, one group commit of the log after another, and
    // wait there through each kill until the restarted replay has what they kept.
    let dir = scratch("kill-replay-bound");
    let text = std::fs::read_to_string(smoke())
        .unwrap()
        .replace("experiment: smoke", "experiment: long")
        .replace("total_env_steps: 3000", "total_env_steps: 20000")
        .replace(
            "  learning_starts: 400",
            "  learning_starts: 400\n  max_unacked_mib: 0.01",
        )
        .replace("samples_per_insert: 16.0", "samples_per_insert: 1.0")
        .replace(
            "  error_buffer: 512.0",
            "  error_buffer: 512.0\n  snapshot_every_s: 0.5",
        )
        + "  restart:\n    replay:\n      backoff_s: 0.2\n";
    let (_, summary) = kill_replay_during(&dir, &text, 2);
    assert_eq!(summary.env_steps, 20000, "{summary:?}");
    assert_every_step_inserted_once(&summary);
    for a in &summary.actors {
        // At least the two restarts' backoffs (0.2 s each) at the bound.
        let waited = a["unacked_wait_s"].as_f64().unwrap();
        assert!(waited > 0.3, "{a}");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_main_jobs_replay_killed_twice_keeps_its_queue_and_every_step() {
    // The main job's own file (PPO, 2 actors, the queue table of 128 fragments, batches of
    // 64), on a budget of some 30 s, snapshots every 0.5 s.
    let dir = scratch("kill-ppo-replay");
    let text = std::fs::read_to_string(
        workspace().join("deploy/experiments/pusher-cube-jointvel.yaml"),
    )
    .unwrap()
    .replace("experiment: pusher-cube-jointvel", "experiment: long")
    .replace("total_env_steps: 20000000", "total_env_steps: 600000")
    .replace(
        "  queue_fragments: 128",
        "  queue_fragments: 128\n  snapshot_every_s: 0.5",
    ) + "supervisor:\n  progress_interval_s: 1.0\n  restart:\n    replay:\n      backoff_s: 0.2\n";
    assert!(text.contains("total_env_steps: 600000") && text.contains("snapshot_every_s"));
    let (_, summary) = kill_replay_during(&dir, &text, 2);
    assert_eq!(summary.env_steps, 600000, "{summary:?}");
    assert_every_step_inserted_once(&summary);
    // Every transition in a fragment, and every fragment handed out, dropped as too old, or
    // still queued at the stop (a batch handed out just before a kill, before that was on
    // disk, may go out again: at most one per kill).
    let replay = &summary.replay;
    let queue = &replay["queue"];
    assert_eq!(u(queue, "transitions"), 600000, "{queue}");
    let fragments = u(queue, "fragments_in");
    let (out, stale, left) = (
        u(queue, "fragments_out"),
        u(queue, "fragments_stale"),
        u(replay, "queue_left"),
    );
    assert!(out + stale + left >= fragments, "{replay}");
    assert!(out + stale + left <= fragments + 2 * 64, "{replay}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_hung_actor_is_killed_and_restarted() {
    let dir = scratch("hang");
    let runs = dir.join("runs");
    let text = std::fs::read_to_string(long_smoke(&dir)).unwrap()
        + "  heartbeat_timeout_s: 1.5\n  restart:\n    actor:\n      backoff_s: 0.2\n";
    let mut child = spawn_train(&write(&dir, "long.yaml", &text), &runs);
    let run_dir = wait_for_training(&runs, &mut child);
    // A stopped process sends no heartbeats: it looks hung.
    let stopped = signal_role(&run_dir, "actor --id 0", libc::SIGSTOP);
    let t0 = Instant::now();
    loop {
        let log = std::fs::read_to_string(run_dir.join("logs/actor-0.log")).unwrap();
        if log.contains("restart 1 of actor-0") {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "not restarted: {log}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    wait_for_restart(&run_dir, "actor --id 0", stopped, 1);
    let err = interrupt(&mut child);
    assert!(
        err.contains("actor-0 died (hung: no heartbeat for"),
        "{err}"
    );
    let summary = read_summary(&run_dir);
    assert_eq!(summary.restarts.actors, 1, "{summary:?}");
    std::fs::remove_dir_all(dir).unwrap();
}

fn resume(run_dir: &Path) -> std::process::Child {
    Command::new(armrl_tests::armrl_bin())
        .arg("train")
        .arg("--resume")
        .arg(run_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The iceoryx2 node directories (this user's armrl domain) whose details name one of
/// `pids` as their process.
fn iceoryx_nodes_of(pids: &[u32]) -> Vec<PathBuf> {
    // SAFETY: getuid has no preconditions.
    let uid = unsafe { libc::getuid() };
    let nodes = PathBuf::from(format!("/tmp/armrl-{uid}/iceoryx2/nodes"));
    let mut found = Vec::new();
    for entry in std::fs::read_dir(&nodes).into_iter().flatten().flatten() {
        let details = entry.path().join(format!("armrl{uid}_node.details"));
        let Ok(text) = std::fs::read_to_string(&details) else {
            continue;
        };
        let process = text.lines().find_map(|l| {
            l.strip_prefix("process = ")
                .and_then(|v| v.trim().parse::<u32>().ok())
        });
        if process.is_some_and(|p| pids.contains(&p)) {
            found.push(entry.path());
        }
    }
    found
}

fn stderr_of(child: &mut std::process::Child) -> String {
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    err
}

#[test]
fn a_stopped_and_then_a_crashed_run_resume_to_the_end_of_its_budget() {
    let dir = scratch("resume");
    let runs = dir.join("runs");
    let text = std::fs::read_to_string(smoke())
        .unwrap()
        .replace("experiment: smoke", "experiment: long")
        .replace("total_env_steps: 3000", "total_env_steps: 40000")
        .replace(
            "  error_buffer: 512.0",
            "  error_buffer: 512.0\n  snapshot_every_s: 0.5",
        );
    let mut child = spawn_train(&write(&dir, "long.yaml", &text), &runs);
    let run_dir = wait_for_training(&runs, &mut child);
    interrupt(&mut child);
    let stopped = read_summary(&run_dir);
    assert!(stopped.env_steps < 40000, "{stopped:?}");

    // Resumed; while it runs, a second resume is refused.
    let mut child = resume(&run_dir);
    let lines = learner_lines;
    let before = lines(&run_dir);
    let t0 = Instant::now();
    while lines(&run_dir) < before + 5 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "{}",
            stderr_of(&mut child)
        );
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no progress after resuming"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = Command::new(armrl_tests::armrl_bin())
        .arg("train")
        .arg("--resume")
        .arg(&run_dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("is still being trained"),
        "{}",
        stderr(&out)
    );

    // Then the machine "crashes": every process of the run killed at once, no clean stop.
    let pids = pids_with(&run_dir.display().to_string());
    assert!(pids.len() >= 5, "{pids:?}");
    let killed = pids.clone();
    for pid in pids {
        // SAFETY: killing processes this test started (through armrl).
        unsafe {
            libc::kill(pid as i32, libc::SIGKILL);
        }
    }
    let _ = child.wait();
    // The crash cut a record of replay's log in half: the newest segment ends in a torn
    // record (never synced, so never acknowledged).
    let newest = std::fs::read_dir(run_dir.join("replay/log"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "wal"))
        .max()
        .expect("a segment of replay's log");
    let mut torn = std::fs::OpenOptions::new()
        .append(true)
        .open(&newest)
        .unwrap();
    std::io::Write::write_all(&mut torn, &[0xab; 13]).unwrap();
    drop(torn);
    // And half a row of episodes.csv.
    let mut torn = std::fs::OpenOptions::new()
        .append(true)
        .open(run_dir.join("episodes.csv"))
        .unwrap();
    std::io::Write::write_all(&mut torn, b"0,99999,0.5,").unwrap();
    drop(torn);

    // Resumed again, from the periodic snapshot, the log after it and the checkpoint: the
    // run completes, after removing the shared memory the killed processes left.
    let mut child = resume(&run_dir);
    let status = wait_exit(&mut child, Duration::from_secs(120));
    let err = stderr_of(&mut child);
    assert_eq!(status.code(), Some(0), "{err}");
    // The killed processes' shared memory is gone: removed by this start (which says so)
    // or, the clean-up being machine-wide for the user, by another run's start in between
    // (the other tests of this binary start runs at the same time).
    let left = iceoryx_nodes_of(&killed);
    assert!(
        left.is_empty(),
        "nodes of killed processes left: {left:?}\n{err}"
    );
    if !err.contains("removed stale resources of") {
        eprintln!("(the killed run's resources were removed by another run's start)");
    }
    assert!(
        err.contains("episodes.csv: a torn last line at offset"),
        "{err}"
    );
    let summary = read_summary(&run_dir);
    assert_eq!(summary.status, RunStatus::Completed, "{summary:?}");
    assert_eq!(summary.env_steps, 40000, "{summary:?}");
    assert_eq!(summary.resumes, 2, "{summary:?}");
    let replay = &summary.replay;
    assert!(replay["restored_from"].is_string(), "{summary:?}");
    let sent: u64 = summary.actors.iter().map(|a| u(a, "steps_sent")).sum();
    let inserted: u64 = replay["inserts_per_actor"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .sum();
    // No step lost in the crash: each actor goes on from what replay's log had (a step it
    // sent and replay had not acknowledged died with it, and was never counted as sent);
    // none twice.
    assert_eq!(u(replay, "lost_total"), 0, "{summary:?}");
    assert_eq!(inserted, sent, "{summary:?}");
    assert_eq!(u(replay, "duplicates_total"), 0, "{summary:?}");
    let log = std::fs::read_to_string(run_dir.join("logs/replay.log")).unwrap();
    assert!(
        log.contains("a torn last record at offset") && log.contains(".wal"),
        "{log}"
    );
    // The recording's segment the crash cut short (no index, no footer) was rewritten
    // whole: every segment opens with its index.
    assert!(
        err.contains("no index or footer (cut by a crash): rewritten whole"),
        "{err}"
    );
    assert!(summary.recording.len() >= 3, "{summary:?}");
    for segment in &summary.recording {
        let bytes = std::fs::read(segment).unwrap();
        let index = mcap::Summary::read(&bytes);
        assert!(
            index.as_ref().is_ok_and(|s| s.is_some()),
            "{}: {index:?}",
            segment.display()
        );
    }
    // Each torn file is named in the summary.
    for what in ["episodes.csv", ".mcap", ".wal"] {
        assert!(
            summary.torn_files.iter().any(|t| t.contains(what)),
            "{what}: {:?}",
            summary.torn_files
        );
    }
    let log = std::fs::read_to_string(run_dir.join("logs/learner.log")).unwrap();
    assert_eq!(log.matches("resuming from").count(), 2, "{log}");
    assert_unique_episodes(&run_dir);

    // A finished run has nothing to resume, unless given a larger budget.
    let out = Command::new(armrl_tests::armrl_bin())
        .arg("train")
        .arg("--resume")
        .arg(&run_dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("whole budget"), "{}", stderr(&out));
    std::fs::remove_dir_all(dir).unwrap();
}

/// Whether process `pid` holds a socket (a network listener or any other).
fn has_socket(pid: u32) -> bool {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .into_iter()
        .flatten()
        .flatten()
        .any(|fd| {
            std::fs::read_link(fd.path()).is_ok_and(|t| t.to_string_lossy().starts_with("socket:"))
        })
}

#[test]
fn two_runs_on_one_host_keep_apart_with_private_shared_memory_and_no_sockets() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("two-runs");
    let (runs_a, runs_b) = (dir.join("a"), dir.join("b"));
    let exp = long_smoke(&dir);
    // Killed (and their roles with them) if the test fails: two long runs left behind
    // would take the machine's cores from every later test and run.
    let mut a = armrl_tests::KillOnDrop(spawn_train(&exp, &runs_a));
    let mut b = armrl_tests::KillOnDrop(spawn_train(&exp, &runs_b));
    let (dir_a, dir_b) = (
        wait_for_training(&runs_a, &mut a.0),
        wait_for_training(&runs_b, &mut b.0),
    );
    // Shared memory is the owner's alone (in a domain named after the user), and no role
    // opened a socket.
    // SAFETY: getuid cannot fail.
    let prefix = format!("armrl{}_", unsafe { libc::getuid() });
    let mut files = 0;
    for entry in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        if entry.file_name().to_string_lossy().starts_with(&prefix) {
            // Other tests' runs end meanwhile and remove their files: a file gone between
            // the listing and its metadata is not one of these runs'.
            let mode = match entry.metadata() {
                Ok(m) => m.permissions().mode(),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => panic!("{:?}: {e}", entry.path()),
            };
            assert_eq!(mode & 0o077, 0, "{:?} is mode {mode:o}", entry.path());
            files += 1;
        }
    }
    assert!(files > 0);
    for d in [&dir_a, &dir_b] {
        let pids = pids_with(&d.display().to_string());
        assert!(pids.len() >= 5, "{pids:?}");
        for pid in pids {
            assert!(
                !has_socket(pid),
                "process {pid} of {} has a socket",
                d.display()
            );
        }
    }
    for c in [&mut a.0, &mut b.0] {
        // SAFETY: signalling our own child.
        unsafe {
            libc::kill(c.id() as i32, libc::SIGINT);
        }
    }
    // Each run's counts are its own: replay took exactly what its own actors sent.
    for (c, d) in [(&mut a.0, &dir_a), (&mut b.0, &dir_b)] {
        let status = wait_exit(c, Duration::from_secs(30));
        assert_eq!(status.code(), Some(130), "{}", stderr_of(c));
        let summary = read_summary(d);
        for (i, actor) in summary.actors.iter().enumerate() {
            assert_eq!(
                summary.replay["inserts_per_actor"][i].as_u64(),
                Some(u(actor, "steps_sent")),
                "{summary:?}"
            );
        }
    }
    let (ia, ib) = (
        read_json(&dir_a.join("run.json")),
        read_json(&dir_b.join("run.json")),
    );
    assert_ne!(ia["run_id"], ib["run_id"]);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_step_with_a_nan_is_refused_and_counted_by_replay_never_stored() {
    use armrl_proto::ipc;
    let dir = scratch("nan");
    let runs = dir.join("runs");
    let mut child = spawn_train(&long_smoke(&dir), &runs);
    let run_dir = wait_for_training(&runs, &mut child);
    // A foreign publisher on the run's steps service (as a buggy actor would be): its step
    // holds a NaN observation.
    let run_id = read_json(&run_dir.join("run.json"))["run_id"]
        .as_str()
        .unwrap()
        .to_string();
    let shape = ipc::RunShape {
        n_actors: 2,
        step_buffer: 1024,
    };
    let node = ipc::node("armrl-test-nan").unwrap();
    let publisher = ipc::steps_service(&node, &run_id, &shape)
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(1)
        .create()
        .unwrap();
    let mut step = armrl_proto::Step::zeroed();
    step.actor_id = 40;
    step.obs_dim = 21;
    step.action_dim = 6;
    step.flags = armrl_proto::step_flags::FIRST;
    step.observation[3] = f32::NAN;
    let mut sample = publisher.loan_slice_uninit(0).unwrap();
    *sample.user_header_mut() = step;
    let delivered = sample.write_from_slice(&[]).send().unwrap();
    assert_eq!(delivered, 1, "replay is subscribed");
    // Replay's status says when it has refused the step.
    let status = ipc::replay_status_service(&node, &run_id, &shape)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let mut rejected = 0;
    armrl_tests::wait_until("replay's refusal", Duration::from_secs(30), || {
        while let Ok(Some(s)) = status.receive() {
            rejected = s.rejected_total;
        }
        rejected >= 1
    });
    interrupt(&mut child);
    let summary = read_summary(&run_dir);
    let replay = &summary.replay;
    assert_eq!(u(replay, "rejected_total"), 1, "{summary:?}");
    let why = replay["first_rejection"].as_str().unwrap();
    assert!(
        why.contains("actor 40") && why.contains("non-finite observation"),
        "{why}"
    );
    // Nothing of actor 40 was stored, and the real actors' steps all were.
    let actors = &summary.actors;
    let sent: u64 = actors.iter().map(|a| u(a, "steps_sent")).sum();
    assert_eq!(u(replay, "inserts_total"), sent, "{summary:?}");
    for (i, a) in actors.iter().enumerate() {
        assert_eq!(
            replay["inserts_per_actor"][i].as_u64(),
            Some(u(a, "steps_sent")),
            "{summary:?}"
        );
    }
    std::fs::remove_dir_all(dir).unwrap();
}
