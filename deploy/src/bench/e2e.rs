//! `armrl bench e2e`: the whole SAC loop against Stable-Baselines3's. The real `armrl train`
//! of `deploy/experiments/sac-pusher-cube-jointvel.yaml` (2 actors, replay, learner;
//! 128-128 MLPs, batch 128, one update per env step) for a number of env steps, beside
//! `python/bench/sb3_baseline.py --like pusher-sac` (SB3's SAC `learn()` on
//! `armrl/Pusher-v0` with the same network, batch, update ratio and random steps; one torch
//! thread) for as many, in alternating rounds: env steps/s and updates/s of each, and the
//! ratio.

use super::median;
use anyhow::{Context, Result};
use std::path::PathBuf;

/// The SAC pusher experiment the loop runs (its budget replaced).
const EXPERIMENT: &str = include_str!("../../experiments/sac-pusher-cube-jointvel.yaml");

/// Options of `armrl bench e2e`.
#[derive(Debug, Clone, clap::Args)]
pub struct E2eBenchArgs {
    /// Env steps of each run (5000 of them random, as the experiment's learning_starts).
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// A Python with torch, stable-baselines3 and this package (`pip install torch
    /// stable-baselines3 ./python`): runs Stable-Baselines3 beside armrl.
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// The Stable-Baselines3 script.
    #[arg(long, default_value = "python/bench/sb3_baseline.py")]
    pub script: PathBuf,
    /// Alternating rounds (the speed-up is the median of the rounds').
    #[arg(long, default_value_t = 1)]
    pub rounds: usize,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

struct Rates {
    env_steps_per_s: f64,
    updates_per_s: f64,
}

fn armrl_loop(steps: u64) -> Result<Rates> {
    super::train_scratch(
        "e2e",
        "sac-pusher-cube-jointvel",
        EXPERIMENT,
        steps,
        |run| {
            let s = super::read_summary(run)?;
            let wall = s["wall_time_s"].as_f64().unwrap_or(f64::NAN);
            Ok(Rates {
                env_steps_per_s: s["env_steps"].as_f64().unwrap_or(f64::NAN) / wall,
                updates_per_s: s["updates"].as_f64().unwrap_or(f64::NAN) / wall,
            })
        },
    )
}

fn sb3_loop(python: &PathBuf, script: &PathBuf, steps: u64) -> Result<Rates> {
    let out = std::env::temp_dir().join(format!("armrl-bench-e2e-sb3-{}.json", std::process::id()));
    let status = std::process::Command::new(python)
        .arg(script)
        .args(["--like", "pusher-sac", "--steps", &steps.to_string()])
        .args(["--eval-episodes", "0", "-o"])
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .status()
        .with_context(|| format!("cannot run {}", python.display()))?;
    anyhow::ensure!(
        status.success(),
        "{} {} failed ({status}); it needs torch, stable-baselines3 and this package: \
         pip install torch stable-baselines3 ./python",
        python.display(),
        script.display()
    );
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out)?)
        .context("the SB3 script's report does not parse")?;
    let _ = std::fs::remove_file(&out);
    let wall = r["train_wall_s"].as_f64().unwrap_or(f64::NAN);
    Ok(Rates {
        env_steps_per_s: r["env_steps_per_s"].as_f64().unwrap_or(f64::NAN),
        updates_per_s: r["updates"].as_f64().unwrap_or(f64::NAN) / wall,
    })
}

/// Runs the benchmark and prints its report.
pub fn run(args: &E2eBenchArgs) -> Result<()> {
    let rounds = args.rounds.max(1);
    let (mut ours, mut theirs) = (Vec::new(), Vec::new());
    for r in 0..rounds {
        if !args.json {
            eprintln!(
                "round {} of {rounds}: armrl train ({} env steps)…",
                r + 1,
                args.steps
            );
        }
        ours.push(armrl_loop(args.steps)?);
        if let Some(python) = &args.python {
            if !args.json {
                eprintln!("round {} of {rounds}: Stable-Baselines3's SAC…", r + 1);
            }
            theirs.push(sb3_loop(python, &args.script, args.steps)?);
        }
    }
    let med = |v: &[Rates], f: fn(&Rates) -> f64| median(&mut v.iter().map(f).collect::<Vec<_>>());
    let ratios: Vec<f64> = ours
        .iter()
        .zip(&theirs)
        .map(|(o, t)| o.env_steps_per_s / t.env_steps_per_s)
        .collect();
    let report = serde_json::json!({
        "experiment": "sac-pusher-cube-jointvel",
        "env_steps_per_run": args.steps,
        "rounds": rounds,
        "armrl_env_steps_per_s": med(&ours, |r| r.env_steps_per_s),
        "armrl_updates_per_s": med(&ours, |r| r.updates_per_s),
        "sb3_env_steps_per_s": (!theirs.is_empty()).then(|| med(&theirs, |r| r.env_steps_per_s)),
        "sb3_updates_per_s": (!theirs.is_empty()).then(|| med(&theirs, |r| r.updates_per_s)),
        "speedup_rounds": ratios,
        "speedup": (!ratios.is_empty()).then(|| median(&mut ratios.clone())),
    });
    if args.json {
        println!("{report}");
        return Ok(());
    }
    let f = |k: &str| report[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "the whole SAC loop, armrl/Pusher-v0 (sac-pusher-cube-jointvel: 128-128, batch 128, one update per env step), {} env steps per run, median of {rounds} round(s):",
        args.steps
    );
    println!(
        "  armrl (2 actors, replay, learner; wall time from start to stop): {:.0} env steps/s, {:.0} updates/s",
        f("armrl_env_steps_per_s"),
        f("armrl_updates_per_s")
    );
    if theirs.is_empty() {
        println!(
            "  Stable-Baselines3 beside it: armrl bench e2e --python PYTHON (a Python with torch, stable-baselines3 and ./python)"
        );
    } else {
        println!(
            "  Stable-Baselines3 SAC learn() (one env, one torch thread; training time): {:.0} env steps/s, {:.0} updates/s",
            f("sb3_env_steps_per_s"),
            f("sb3_updates_per_s")
        );
        let r: Vec<String> = ratios.iter().map(|r| format!("{r:.2}")).collect();
        println!(
            "  armrl is {:.2}× its env steps/s (rounds {})",
            f("speedup"),
            r.join(", ")
        );
    }
    Ok(())
}
