//! `armrl bench durability`: what durable acknowledgements cost. The real `armrl train` of
//! the main job (deploy/experiments/pusher-cube-jointvel.yaml: PPO, 2 actors, the queue
//! table) and of the paper's visual reacher (camera steps, within its random steps), each
//! with `replay.durability: none` (acknowledged once received) and `log` (once in replay's
//! write-ahead log on disk), in alternating rounds: env steps/s of each and the ratio, with
//! the log's bytes and syncs per second. Then the recovery time of a restarted replay: a
//! snapshot of a full ring of the main job's steps and a log of as many steps after it,
//! restored as a restarted replay restores them.

use super::median;
use anyhow::{Context, Result};
use armrl_proto::{Step, step_flags};
use std::path::Path;
use std::time::Instant;

const MAIN_JOB: &str = include_str!("../../experiments/pusher-cube-jointvel.yaml");
const REACHER: &str = include_str!("../../experiments/reacher-torque-visual-paper.yaml");

/// Options of `armrl bench durability`.
#[derive(Debug, Clone, clap::Args)]
pub struct DurabilityBenchArgs {
    /// Env steps of each run of the main job.
    #[arg(long, default_value_t = 1_000_000)]
    pub steps: u64,
    /// Camera steps of each run of the visual reacher (random actions, as its first
    /// learning_starts steps); 0 leaves the reacher out.
    #[arg(long, default_value_t = 4_000)]
    pub image_steps: u64,
    /// Rounds: each runs every task with `none`, then `log` (the ratio is the median of
    /// the rounds').
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Steps in the ring of the recovery test, and as many in its log after the snapshot;
    /// 0 leaves it out.
    #[arg(long, default_value_t = 1_000_000)]
    pub recovery_steps: usize,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

/// The experiment `text` with `replay.durability: mode` (its replay section has other keys).
fn with_durability(text: &str, mode: &str) -> Result<String> {
    anyhow::ensure!(
        text.contains("\nreplay:\n"),
        "the experiment has no replay section"
    );
    Ok(text.replacen(
        "\nreplay:\n",
        &format!("\nreplay:\n  durability: {mode}\n"),
        1,
    ))
}

/// One run's figures.
#[derive(Debug, Clone, serde::Serialize)]
struct Run {
    mode: &'static str,
    env_steps_per_s: f64,
    log_bytes_per_s: f64,
    log_syncs_per_s: f64,
}

fn train(tag: &str, name: &str, text: &str, mode: &'static str, steps: u64) -> Result<Run> {
    let text = with_durability(text, mode)?;
    super::train_scratch(&format!("durability-{tag}"), name, &text, steps, |run| {
        let s = super::read_summary(run)?;
        let wall = s["wall_time_s"].as_f64().unwrap_or(f64::NAN);
        let replay = &s["replay"];
        anyhow::ensure!(
            replay["durability"] == mode,
            "the run's replay says durability {}, not {mode}",
            replay["durability"]
        );
        let per_s = |k: &str| replay[k].as_f64().unwrap_or(0.0) / wall;
        Ok(Run {
            mode,
            env_steps_per_s: s["env_steps"].as_f64().unwrap_or(f64::NAN) / wall,
            log_bytes_per_s: per_s("log_bytes"),
            log_syncs_per_s: per_s("log_syncs"),
        })
    })
}

/// The rounds of one task: its runs in order, and the median ratio log / none.
fn task_rounds(
    args: &DurabilityBenchArgs,
    tag: &str,
    name: &str,
    text: &str,
    steps: u64,
) -> Result<serde_json::Value> {
    let (mut runs, mut ratios) = (Vec::new(), Vec::new());
    for r in 0..args.rounds.max(1) {
        if !args.json {
            eprintln!("{name}, round {} of {}…", r + 1, args.rounds.max(1));
        }
        let none = train(tag, name, text, "none", steps)?;
        let log = train(tag, name, text, "log", steps)?;
        ratios.push(log.env_steps_per_s / none.env_steps_per_s);
        runs.push(none);
        runs.push(log);
    }
    let of = |mode: &str, f: fn(&Run) -> f64| {
        median(
            &mut runs
                .iter()
                .filter(|r| r.mode == mode)
                .map(f)
                .collect::<Vec<_>>(),
        )
    };
    Ok(serde_json::json!({
        "experiment": name,
        "env_steps": steps,
        "env_steps_per_s_none": of("none", |r| r.env_steps_per_s),
        "env_steps_per_s_log": of("log", |r| r.env_steps_per_s),
        "log_over_none": median(&mut ratios.clone()),
        "log_over_none_rounds": ratios,
        "log_bytes_per_s": of("log", |r| r.log_bytes_per_s),
        "log_syncs_per_s": of("log", |r| r.log_syncs_per_s),
        "runs": runs,
    }))
}

/// Step `i` of actor 0 in the main job's shapes: episodes of 100.
fn step(obs: usize, act: usize, i: u64) -> Step {
    let t = (i % 100) as u32;
    let mut s = Step::zeroed();
    s.episode_id = i / 100;
    s.t = t;
    s.seq = i as u32;
    s.obs_dim = obs as u16;
    s.action_dim = act as u16;
    s.flags = match t {
        0 => step_flags::FIRST,
        99 => step_flags::LAST,
        _ => 0,
    };
    s.reward = -0.1;
    s.discount = 1.0;
    s.observation[..obs].fill(0.01 * t as f32);
    s.action[..act].fill(0.1);
    s
}

/// A snapshot of `n` steps of the main job's shapes (SAC's uniform table) and a log of `n`
/// more after it, in batches of 32 as actors send them, in `dir`; then the restore.
fn recovery(n: usize, dir: &Path) -> Result<serde_json::Value> {
    let mut exp =
        crate::config::Experiment::from_text(MAIN_JOB, Path::new("pusher-cube-jointvel.yaml"))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    exp.learner.algorithm = armrl_proto::Algorithm::Sac;
    exp.replay.capacity = n;
    let spec = armrl_actor::make_env(&exp.env)?.spec();
    let (obs, act) = (spec.obs_dim, spec.action_dim);
    let info = crate::rundir::RunInfo {
        run_id: format!("bench-durability-{}", std::process::id()),
        protocol_version: armrl_proto::PROTOCOL_VERSION,
        obs_dim: obs,
        action_dim: act,
        frame: [0, 0, 0],
        resumes: 0,
        shared_budget: false,
    };
    let ctx = crate::rundir::context(&exp, &info);
    let mut ring = armrl_replay::buffer::StepRing::with_frames(n, obs, act, 0);
    for i in 0..n as u64 {
        ring.insert_with_frame(&step(obs, act, i), &[])
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let log_id = armrl_replay::durable::new_log_id();
    let mut counts = armrl_replay::snapshot::Counts {
        inserts: n as u64,
        log_id,
        ..Default::default()
    };
    counts.per_actor[0] = n as u64;
    counts.next_seq[0] = n as u64;
    let snapshot = dir.join("snapshot.bin");
    let t0 = Instant::now();
    armrl_replay::snapshot::write(&snapshot, &ring, None, &counts)
        .map_err(|e| anyhow::anyhow!(e))?;
    let snapshot_write_s = t0.elapsed().as_secs_f64();
    drop(ring);
    let mut log = armrl_replay::log::Log::create(
        &dir.join("log"),
        log_id,
        0,
        armrl_replay::log::Commit::default(),
    )?;
    let size = size_of::<Step>();
    let mut payload = Vec::with_capacity(32 * size);
    let mut i = n as u64;
    while i < 2 * n as u64 {
        payload.clear();
        let mut head = step(obs, act, i);
        let more = (2 * n as u64 - i - 1).min(31);
        if more > 0 {
            head.flags |= step_flags::MORE;
        }
        payload.extend_from_slice(bytemuck::bytes_of(&head));
        for k in 1..=more {
            payload.extend_from_slice(bytemuck::bytes_of(&step(obs, act, i + k)));
        }
        log.append(armrl_replay::log::Kind::Steps, &payload);
        let _ = log.pump(false);
        i += more + 1;
    }
    anyhow::ensure!(
        log.sync(std::time::Duration::from_secs(120)),
        "the recovery test's log was not written within 120 s"
    );
    let log_bytes = log.next_lsn();
    drop(log);
    let persist = armrl_replay::Persist {
        snapshot: Some(snapshot),
        restore: true,
        background: true,
    };
    let summary =
        armrl_replay::restore(&exp.replay, &ctx, &persist).map_err(|e| anyhow::anyhow!("{e}"))?;
    anyhow::ensure!(
        summary.restored_log_steps == n as u64,
        "the restore read {} of the log's {n} steps",
        summary.restored_log_steps
    );
    Ok(serde_json::json!({
        "ring_steps": n,
        "log_steps": n,
        "snapshot_bytes": std::fs::metadata(dir.join("snapshot.bin"))?.len(),
        "snapshot_write_s": snapshot_write_s,
        "log_bytes": log_bytes,
        "log_records": summary.restored_log_records,
        "restore_s": summary.restore_s,
    }))
}

/// Runs the benchmark and prints its report.
pub fn run(args: &DurabilityBenchArgs) -> Result<()> {
    anyhow::ensure!(args.steps > 0, "--steps must be at least 1");
    let main_job = task_rounds(args, "main", "pusher-cube-jointvel", MAIN_JOB, args.steps)?;
    let reacher = match args.image_steps {
        0 => serde_json::Value::Null,
        n => {
            // Within its random steps, and its learner never starts (a run shorter than
            // replay's minimum is refused): the minimum becomes the run's length.
            let exp = crate::config::Experiment::from_text(
                REACHER,
                Path::new("reacher-torque-visual-paper.yaml"),
            )
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            anyhow::ensure!(
                n <= exp.actors.learning_starts,
                "--image-steps {n}: the reacher's runs stay within actors.learning_starts ({})",
                exp.actors.learning_starts
            );
            let from = format!("min_size_to_sample: {}", exp.replay.min_size_to_sample);
            anyhow::ensure!(REACHER.contains(&from), "no `{from}` to shorten");
            let text = REACHER.replace(&from, &format!("min_size_to_sample: {n}"));
            task_rounds(args, "reacher", "reacher-torque-visual-paper", &text, n)?
        }
    };
    let recovery = match args.recovery_steps {
        0 => serde_json::Value::Null,
        n => {
            if !args.json {
                eprintln!("recovery: a snapshot of {n} steps and a log of {n} more…");
            }
            let dir =
                std::env::temp_dir().join(format!("armrl-bench-durability-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            let r = recovery(n, &dir);
            let _ = std::fs::remove_dir_all(&dir);
            r?
        }
    };
    let report = serde_json::json!({
        "main_job": main_job,
        "visual_reacher": reacher,
        "recovery": recovery,
    });
    if args.json {
        println!("{report}");
        return Ok(());
    }
    let line = |t: &serde_json::Value| {
        println!(
            "  {}: {:.0} env steps/s with the log, {:.0} without: {:.3}× (median of {} rounds; the log {:.1} MB/s, {:.0} syncs/s)",
            t["experiment"].as_str().unwrap_or(""),
            t["env_steps_per_s_log"].as_f64().unwrap_or(f64::NAN),
            t["env_steps_per_s_none"].as_f64().unwrap_or(f64::NAN),
            t["log_over_none"].as_f64().unwrap_or(f64::NAN),
            args.rounds.max(1),
            t["log_bytes_per_s"].as_f64().unwrap_or(0.0) / 1e6,
            t["log_syncs_per_s"].as_f64().unwrap_or(0.0),
        );
    };
    println!("durable acknowledgements (replay.durability: log against none):");
    line(&main_job);
    if !reacher.is_null() {
        line(&reacher);
    }
    if !recovery.is_null() {
        println!(
            "  recovery of a restarted replay: a snapshot of {} steps ({:.0} MB) and a log of {} more ({:.0} MB) read back in {:.2} s",
            recovery["ring_steps"],
            recovery["snapshot_bytes"].as_f64().unwrap_or(0.0) / 1e6,
            recovery["log_steps"],
            recovery["log_bytes"].as_f64().unwrap_or(0.0) / 1e6,
            recovery["restore_s"].as_f64().unwrap_or(f64::NAN),
        );
    }
    Ok(())
}
