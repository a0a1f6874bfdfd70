//! `armrl bench churn`: many actor hosts joining and leaving while the learner host trains.
//! Simulated hosts (see [`armrl::hosts`]): the learner host and N actor hosts, each with
//! one real-time actor, joined over QUIC with the run's certificates. At random times a
//! host that is away joins and one that is there leaves — by Ctrl-C (it sends what it kept
//! and says goodbye) or killed outright. Every few seconds the learner host's resident
//! memory and thread count are sampled. At the end the learner host stops the run, and each
//! host session that left in good order must have had every step it sent acknowledged and
//! inserted into replay.

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

/// What `armrl bench churn` was asked.
#[derive(Debug, Clone, clap::Args)]
pub struct ChurnArgs {
    /// Actor hosts (namespaces), one real-time actor each.
    #[arg(long, default_value_t = 8)]
    pub hosts: usize,
    /// How long the hosts come and go, minutes.
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// Mean time between two joins or leaves, s (drawn uniformly from half to 1.5 times).
    #[arg(long, default_value_t = 10.0)]
    pub event_every_s: f64,
    /// The share of leaves that kill the host outright instead of a Ctrl-C, %.
    #[arg(long, default_value_t = 25.0)]
    pub kill_percent: f64,
    /// Seed of the joins and leaves.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also write the report to this JSON file.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One host session: a `armrl join` from its start to its end.
struct Session {
    host: usize,
    runs: PathBuf,
    child: Child,
    started: f64,
    ended: Option<(f64, &'static str)>,
}

/// Resident memory (KiB) and threads of the processes of namespace `ns`; of the first one
/// (the supervisor, which holds the Zenoh session) and all together.
fn sample(ns: &str, supervisor: u32) -> ((u64, u64), (u64, u64)) {
    let of = |pid: &str| {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        let field = |name: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .and_then(|v| v.split_whitespace().next()?.parse::<u64>().ok())
                .unwrap_or(0)
        };
        (field("VmRSS:"), field("Threads:"))
    };
    let pids = std::process::Command::new("ip")
        .args(["netns", "pids", ns])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default();
    let all = pids
        .split_whitespace()
        .map(of)
        .fold((0, 0), |(r, t), (r1, t1)| (r + r1, t + t1));
    (of(&supervisor.to_string()), all)
}

/// Sends `signal` to the process group of `child` (as a terminal's Ctrl-C reaches every
/// process of the foreground job).
fn signal_group(child: &Child, signal: i32) {
    // SAFETY: kill(2) on the process group this benchmark started.
    unsafe {
        libc::kill(-(child.id() as i32), signal);
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Runs the benchmark and prints its report.
pub fn run(args: &ChurnArgs) -> Result<()> {
    anyhow::ensure!(
        (1..=60).contains(&args.hosts),
        "--hosts {}: between 1 and 60 (a run gives at most 64 actor ids)",
        args.hosts
    );
    anyhow::ensure!(
        args.minutes > 0.0 && args.event_every_s > 0.0,
        "--minutes and --event-every-s must be positive"
    );
    let hosts = armrl::hosts::Hosts::new("churn", 41, args.hosts).map_err(|e| {
        anyhow::anyhow!("{e}; `armrl bench churn` simulates hosts with network namespaces")
    })?;
    let (dir, secret) = super::scratch_with_secret("churn")?;
    let bin = std::env::current_exe()?;
    let s = |p: &Path| p.display().to_string();

    // The main job's file, its actors on the hosts, real time (50 Hz each).
    let text = include_str!("../../experiments/pusher-cube-jointvel.yaml")
        .replace("mode: simulation", "mode: realtime");
    let file = dir.join("churn.yaml");
    std::fs::write(&file, text)?;
    let certs = dir.join("certs");
    let mut new = std::process::Command::new(&bin);
    new.args(["certs", "new", &s(&certs)]);
    for k in 1..=args.hosts {
        new.args(["--name", &hosts.learner_address(k)]);
    }
    let out = new.output()?;
    anyhow::ensure!(
        out.status.success(),
        "armrl certs new: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let runs = dir.join("learner-host");
    let learner = hosts
        .armrl(
            &bin,
            &hosts.learner,
            &[
                "train",
                &s(&file),
                "--runs-dir",
                &s(&runs),
                "--actors",
                "0",
                "--listen",
                "quic/0.0.0.0:7447",
                "--certs",
                &s(&certs),
                "--secret-file",
                &s(&secret),
                "--eval-episodes",
                "0",
            ],
            &dir.join("learner-host.log"),
        )
        .spawn()?;
    let supervisor = learner.id();
    let join = |k: usize, n: usize| -> Result<Session> {
        let runs = dir.join(format!("host{k}-{n}"));
        let child = hosts
            .armrl(
                &bin,
                &hosts.actors[k - 1],
                &[
                    "join",
                    &format!("quic/{}:7447", hosts.learner_address(k)),
                    "--certs",
                    &s(&certs),
                    "--secret-file",
                    &s(&secret),
                    "--actors",
                    "1",
                    "--host",
                    &format!("host{k}"),
                    "--runs-dir",
                    &s(&runs),
                    "--quiet",
                ],
                &dir.join(format!("host{k}-{n}.log")),
            )
            .spawn()?;
        Ok(Session {
            host: k,
            runs,
            child,
            started: 0.0,
            ended: None,
        })
    };

    let t0 = Instant::now();
    let now = || t0.elapsed().as_secs_f64();
    let mut rng = rand::rngs::StdRng::seed_from_u64(args.seed);
    let mut sessions: Vec<Session> = Vec::new();
    // Half the hosts join at the start.
    for k in 1..=args.hosts.div_ceil(2) {
        let mut j = join(k, sessions.len())?;
        j.started = now();
        sessions.push(j);
    }
    let mut samples: Vec<serde_json::Value> = Vec::new();
    let (mut next_event, mut next_sample, mut next_line) = (args.event_every_s, 0.0, 30.0);
    let end = args.minutes * 60.0;
    eprintln!(
        "armrl bench churn: {} hosts coming and going for {} min over QUIC ({}); logs in {}",
        args.hosts,
        args.minutes,
        super::cpu_name(),
        dir.display()
    );
    while now() < end {
        let t = now();
        for j in sessions.iter_mut().filter(|j| j.ended.is_none()) {
            if let Some(st) = j.child.try_wait()? {
                j.ended = Some((t, if st.success() { "exited" } else { "failed" }));
            }
        }
        if t >= next_event {
            next_event = t + args.event_every_s * rng.random_range(0.5..1.5);
            let k = rng.random_range(1..=args.hosts);
            let open = sessions
                .iter_mut()
                .find(|j| j.host == k && j.ended.is_none());
            match open {
                // A host leaves once it has had time to join.
                Some(j) if t - j.started < 5.0 => {}
                Some(j) if rng.random_bool(args.kill_percent / 100.0) => {
                    hosts.kill_host(k);
                    let _ = j.child.wait();
                    j.ended = Some((now(), "killed"));
                }
                Some(j) => {
                    signal_group(&j.child, libc::SIGINT);
                    let _ = j.child.wait();
                    j.ended = Some((now(), "left"));
                }
                None => {
                    let mut j = join(k, sessions.len())?;
                    j.started = now();
                    sessions.push(j);
                }
            }
        }
        if t >= next_sample {
            next_sample = t + 5.0;
            let ((rss, threads), (all_rss, all_threads)) = sample(&hosts.learner, supervisor);
            let up = sessions.iter().filter(|j| j.ended.is_none()).count();
            samples.push(serde_json::json!({
                "t_s": t, "hosts_up": up,
                "supervisor_rss_kib": rss, "supervisor_threads": threads,
                "learner_host_rss_kib": all_rss, "learner_host_threads": all_threads,
            }));
            if t >= next_line {
                next_line = t + 30.0;
                eprintln!(
                    "[{t:>5.0}s] hosts up {up:>2}, sessions {:>3} | supervisor {:.1} MB, {threads} threads | learner host {:.1} MB, {all_threads} threads",
                    sessions.len(),
                    rss as f64 / 1024.0,
                    all_rss as f64 / 1024.0,
                );
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }

    // The learner host ends the run: the hosts still there stop their actors and leave.
    signal_group(&learner, libc::SIGINT);
    super::wait_child(learner, "the learner host", Duration::from_secs(300), None).ok();
    for j in sessions.iter_mut().filter(|j| j.ended.is_none()) {
        let t = Instant::now();
        while j.child.try_wait()?.is_none() && t.elapsed() < Duration::from_secs(120) {
            std::thread::sleep(Duration::from_millis(100));
        }
        let how = match j.child.try_wait()? {
            Some(st) if st.success() => "stopped by the learner host",
            Some(_) => "failed",
            None => {
                let _ = j.child.kill();
                "hung"
            }
        };
        j.ended = Some((now(), how));
    }

    let run = std::fs::read_dir(runs.join("pusher-cube-jointvel"))
        .context("the learner host left no run")?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .max()
        .context("the learner host left no run")?;
    let summary = super::read_summary(&run)?;
    let inserted = summary["replay"]["inserts_per_actor"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let mut rows = Vec::new();
    let mut mismatched = 0;
    for j in &sessions {
        // `joined/<run>-<host>-<first id>`, made as the host joined (killed or not).
        let joined = std::fs::read_dir(j.runs.join("joined"))
            .ok()
            .and_then(|mut d| d.next())
            .and_then(|e| e.ok())
            .map(|e| e.path());
        let host = joined
            .as_ref()
            .and_then(|p| super::read_summary(p).ok())
            .unwrap_or_default();
        let ids: Vec<usize> = joined
            .as_ref()
            .and_then(|p| p.file_name()?.to_str()?.rsplit('-').next()?.parse().ok())
            .into_iter()
            .collect();
        let ins: u64 = ids.iter().filter_map(|&i| inserted.get(i)?.as_u64()).sum();
        let (sent, acked) = (
            host["steps_sent"].as_u64(),
            host["steps_acknowledged"].as_u64(),
        );
        let (ended, how) = j.ended.unwrap_or((f64::NAN, "?"));
        // A host killed outright writes no summary; its unacknowledged steps died with it.
        let whole = how != "killed";
        if whole && !(sent.is_some() && sent == acked && acked == Some(ins)) {
            mismatched += 1;
        }
        rows.push(serde_json::json!({
            "host": j.host, "from_s": j.started, "to_s": ended, "ended": how,
            "actor_ids": ids, "status": host["status"],
            "steps_sent": sent, "steps_acknowledged": acked, "steps_inserted": ins,
        }));
    }
    let over = |key: &str, from: f64, to: f64| {
        median(
            samples
                .iter()
                .filter(|s| (from..to).contains(&s["t_s"].as_f64().unwrap_or(-1.0)))
                .filter_map(|s| s[key].as_f64())
                .collect(),
        )
    };
    let flat = |key: &str| {
        serde_json::json!({
            "first_2_min_median": over(key, 60.0, 180.0),
            "last_2_min_median": over(key, end - 120.0, end),
            "max": samples.iter().filter_map(|s| s[key].as_f64()).fold(0.0, f64::max),
        })
    };
    let count = |how: &str| {
        sessions
            .iter()
            .filter(|j| j.ended.map(|e| e.1) == Some(how))
            .count()
    };
    let report = serde_json::json!({
        "cpu": super::cpu_name(),
        "command": format!(
            "armrl bench churn --hosts {} --minutes {} --event-every-s {} --kill-percent {} --seed {}",
            args.hosts, args.minutes, args.event_every_s, args.kill_percent, args.seed
        ),
        "link": "QUIC (mutual TLS), one veth pair per host",
        "experiment": "deploy/experiments/pusher-cube-jointvel.yaml, actors real time (50 Hz) on the hosts",
        "sessions": sessions.len(),
        "left_by_ctrl_c": count("left"),
        "killed": count("killed"),
        "stopped_by_the_learner_host": count("stopped by the learner host"),
        "failed": count("failed") + count("hung"),
        "sessions_whose_counts_differ": mismatched,
        "run_status": summary["status"],
        "env_steps": summary["env_steps"],
        "lost_total": summary["replay"]["lost_total"],
        "duplicates_total": summary["replay"]["duplicates_total"],
        "hosts_in_summary": summary["actor_hosts"]["hosts"].as_array().map_or(0, Vec::len),
        "supervisor_rss_kib": flat("supervisor_rss_kib"),
        "supervisor_threads": flat("supervisor_threads"),
        "learner_host_rss_kib": flat("learner_host_rss_kib"),
        "learner_host_threads": flat("learner_host_threads"),
        "rows": rows,
        "samples": samples,
    });
    let text = serde_json::to_string_pretty(&report)?;
    if let Some(out) = &args.out {
        std::fs::write(out, &text).with_context(|| format!("cannot write {}", out.display()))?;
    }
    println!("{text}");
    anyhow::ensure!(
        mismatched == 0 && count("failed") + count("hung") == 0,
        "{mismatched} host sessions' counts differ, {} failed (logs in {})",
        count("failed") + count("hung"),
        dir.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
