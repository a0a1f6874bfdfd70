//! `armrl bench hosts`: the main job split across two simulated hosts — the learner host
//! (replay, learner, recorder; no local actors) and an actor host running the actors,
//! joined by Zenoh over a veth pair — beside the same job on one host, in env steps/s, in
//! one run. Both cases run in the same network namespace setup with private shared memory
//! (see [`crate::hosts`]), so they differ only in where the actors are.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What `armrl bench hosts` was asked.
#[derive(Debug, Clone, clap::Args)]
pub struct HostsBenchArgs {
    /// Env steps of each run.
    #[arg(long, default_value_t = 2_000_000)]
    pub steps: u64,
    /// Delay added on the link each way, ms (through a forwarder; 0: none).
    #[arg(long, default_value_t = 0)]
    pub delay_ms: u64,
    /// Print JSON only.
    #[arg(long)]
    pub json: bool,
}

const EXPERIMENT: &str = include_str!("../../experiments/pusher-cube-jointvel.yaml");

fn summary_of(runs: &Path) -> Result<serde_json::Value> {
    let dir = runs.join("pusher-cube-jointvel");
    let run = std::fs::read_dir(&dir)
        .with_context(|| format!("{} has no run", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .max()
        .context("no run directory")?;
    super::read_summary(&run)
}

/// `, N ms added each way` with a delay on the link; empty without.
fn delay_text(args: &HostsBenchArgs) -> String {
    if args.delay_ms > 0 {
        format!(", {} ms added each way", args.delay_ms)
    } else {
        String::new()
    }
}

/// Env steps per second in a run's summary.
fn steps_rate(summary: &serde_json::Value) -> f64 {
    summary["env_steps_per_s"].as_f64().unwrap_or(f64::NAN)
}

/// Updates per second in a run's summary.
fn updates_rate(summary: &serde_json::Value) -> f64 {
    summary["updates_per_s"].as_f64().unwrap_or(f64::NAN)
}

/// Steps that came over the link, in the two-host run's summary.
fn steps_over_link(split: &serde_json::Value) -> u64 {
    split["actor_hosts"]["steps_in"].as_u64().unwrap_or(0)
}

/// The endpoint the actor host joins: the learner host's own, or with `--delay-ms` that of
/// a forwarder adding the delay each way, started here and returned to be stopped.
fn join_endpoint(
    args: &HostsBenchArgs,
    hosts: &armrl::hosts::Hosts,
    bin: &Path,
    dir: &Path,
) -> Result<(String, Option<std::process::Child>)> {
    if args.delay_ms > 0 {
        let link = armrl::hosts::Link {
            delay_ms: args.delay_ms,
            ..Default::default()
        };
        let (mut forwarder, endpoint) = hosts.forwarder(bin, 1, &link, &dir.join("proxy.log"));
        let proxy = forwarder.spawn()?;
        Ok((endpoint, Some(proxy)))
    } else {
        Ok((format!("tcp/{}:7447", hosts.learner_address(1)), None))
    }
}

/// The report as JSON: both runs' rates, the two-host run's link.
fn report_of(
    args: &HostsBenchArgs,
    actors: usize,
    one_summary: &serde_json::Value,
    split_summary: &serde_json::Value,
) -> serde_json::Value {
    let link = &split_summary["actor_hosts"];
    serde_json::json!({
        "experiment": "deploy/experiments/pusher-cube-jointvel.yaml",
        "env_steps": args.steps,
        "actors": actors,
        "delay_ms_each_way": args.delay_ms,
        "one_host": {
            "env_steps_per_s": steps_rate(one_summary),
            "updates_per_s": updates_rate(one_summary),
            "wall_time_s": one_summary["wall_time_s"],
        },
        "two_hosts": {
            "env_steps_per_s": steps_rate(split_summary),
            "updates_per_s": updates_rate(split_summary),
            "wall_time_s": split_summary["wall_time_s"],
            "steps_over_the_link": steps_over_link(split_summary),
            "lost": split_summary["replay"]["lost_total"],
            "link": link,
        },
        "two_hosts_over_one_host": steps_rate(split_summary) / steps_rate(one_summary),
    })
}

/// Prints both runs' rates as text.
fn print_text(
    args: &HostsBenchArgs,
    actors: usize,
    one_summary: &serde_json::Value,
    split_summary: &serde_json::Value,
) {
    println!(
        "main job, {} env steps, {} actors{}:\n  one host:  {:>8.0} env steps/s, {:>7.1} updates/s\n  two hosts: {:>8.0} env steps/s, {:>7.1} updates/s  ({:.2}× one host; {} steps over the link, {} lost)",
        args.steps,
        actors,
        delay_text(args),
        steps_rate(one_summary),
        updates_rate(one_summary),
        steps_rate(split_summary),
        updates_rate(split_summary),
        steps_rate(split_summary) / steps_rate(one_summary),
        steps_over_link(split_summary),
        split_summary["replay"]["lost_total"],
    );
}

/// Runs the benchmark and prints its report.
pub fn run(args: &HostsBenchArgs) -> Result<()> {
    let (hosts, dir, secret) = super::across_hosts("hosts", 40, "armrl bench hosts")?;
    let bin = std::env::current_exe()?;
    let file = dir.join("pusher-cube-jointvel.yaml");
    std::fs::write(&file, EXPERIMENT)?;
    let exp = crate::config::Experiment::from_text(EXPERIMENT, &file)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let actors = exp.actors.count.to_string();
    let steps = args.steps.to_string();
    let s = |p: &PathBuf| p.display().to_string();
    let limit = Duration::from_secs(3600);
    let common = [
        "--total-env-steps",
        steps.as_str(),
        "--quiet",
        "--eval-episodes",
        "0",
    ];

    // One host: everything in the learner's namespace.
    if !args.json {
        eprintln!("one host: the main job for {} env steps…", args.steps);
    }
    let one = dir.join("one-host");
    let (file_s, one_s) = (s(&file), s(&one));
    let mut a = vec!["train", &file_s, "--runs-dir", &one_s];
    a.extend_from_slice(&common);
    let child = hosts
        .armrl(&bin, &hosts.learner, &a, &dir.join("one-host.log"))
        .spawn()?;
    super::wait_child(child, "the one-host run", limit, None)?;
    let one_summary = summary_of(&one)?;

    // Two hosts: no actor on the learner host; the actors join from the other.
    if !args.json {
        eprintln!(
            "two hosts: the learner host and an actor host with {actors} actors{}…",
            delay_text(args)
        );
    }
    let split = dir.join("two-hosts");
    let split_s = s(&split);
    let secret_s = s(&secret);
    let mut a = vec![
        "train",
        &file_s,
        "--runs-dir",
        &split_s,
        "--actors",
        "0",
        "--listen",
        "tcp/0.0.0.0:7447",
        "--insecure-plaintext",
        "--secret-file",
        &secret_s,
    ];
    a.extend_from_slice(&common);
    let learner = hosts
        .armrl(&bin, &hosts.learner, &a, &dir.join("learner-host.log"))
        .spawn()?;
    let (endpoint, proxy) = join_endpoint(args, &hosts, &bin, &dir)?;
    let host_runs = s(&dir.join("actor-host"));
    let joiner = hosts
        .armrl(
            &bin,
            &hosts.actors[0],
            &[
                "join",
                &endpoint,
                "--insecure-plaintext",
                "--secret-file",
                &secret_s,
                "--actors",
                &actors,
                "--runs-dir",
                &host_runs,
                "--quiet",
            ],
            &dir.join("actor-host.log"),
        )
        .spawn()?;
    super::wait_child(learner, "the learner host", limit, None)?;
    super::wait_child(joiner, "the actor host", Duration::from_secs(120), None)?;
    if let Some(mut p) = proxy {
        let _ = p.kill();
        let _ = p.wait();
    }
    let split_summary = summary_of(&split)?;

    let report = report_of(args, exp.actors.count, &one_summary, &split_summary);
    if args.json {
        println!("{report}");
    } else {
        print_text(args, exp.actors.count, &one_summary, &split_summary);
        println!("{report}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
