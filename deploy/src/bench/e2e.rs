//! `armrl bench e2e`: the whole loop against Stable-Baselines3's, in alternating rounds of
//! one run, env steps/s of each and the ratio.
//!
//! - `--algorithm sac` (the default): the real `armrl train` of
//!   `deploy/experiments/sac-pusher-cube-jointvel.yaml` (2 actors, replay, learner; 128-128
//!   MLPs, batch 128, one update per env step) beside `python/bench/sb3_baseline.py --like
//!   pusher-sac` (SB3's SAC `learn()` on `armrl/Pusher-v0` with the same network, batch,
//!   update ratio and random steps; one env, one torch thread).
//! - `--algorithm ppo`: the main job's file, `deploy/experiments/pusher-cube-jointvel.yaml`
//!   (2 actors, one env each, replay, the PPO learner on one thread; 64-64 policy and value,
//!   batches of 8,192, 10 epochs of minibatch 256) beside `sb3_baseline.py --like pusher-ppo
//!   --envs 2`: SB3's PPO `learn()` with the same network, batch and epochs over a
//!   `SubprocVecEnv` of as many env processes as the file has actors (SB3's way of running
//!   envs in processes), one torch thread.

use super::median;
use anyhow::{Context, Result};
use std::path::PathBuf;

/// The SAC pusher experiment (its budget replaced).
const SAC_EXPERIMENT: &str = include_str!("../../experiments/sac-pusher-cube-jointvel.yaml");
/// The main job (its budget replaced).
const PPO_EXPERIMENT: &str = include_str!("../../experiments/pusher-cube-jointvel.yaml");

/// The loop `armrl bench e2e` compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Algorithm {
    /// SAC: sac-pusher-cube-jointvel.yaml against SB3's SAC.
    Sac,
    /// PPO: the main job's file against SB3's PPO over a SubprocVecEnv.
    Ppo,
}

impl Algorithm {
    fn experiment(self) -> (&'static str, &'static str) {
        match self {
            Algorithm::Sac => ("sac-pusher-cube-jointvel", SAC_EXPERIMENT),
            Algorithm::Ppo => ("pusher-cube-jointvel", PPO_EXPERIMENT),
        }
    }

    fn default_steps(self) -> u64 {
        match self {
            Algorithm::Sac => 20_000,
            Algorithm::Ppo => 262_144,
        }
    }
}

/// Options of `armrl bench e2e`.
#[derive(Debug, Clone, clap::Args)]
pub struct E2eBenchArgs {
    /// The loop: SAC (sac-pusher-cube-jointvel.yaml) or PPO (the main job's file).
    #[arg(long, value_enum, default_value = "sac")]
    pub algorithm: Algorithm,
    /// Env steps of each run [default: 20000 for SAC (5000 of them random, as the
    /// experiment's learning_starts), 262144 (32 batches) for PPO].
    #[arg(long)]
    pub steps: Option<u64>,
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

fn armrl_loop(algorithm: Algorithm, steps: u64) -> Result<Rates> {
    let (name, text) = algorithm.experiment();
    super::train_scratch("e2e", name, text, steps, |run| {
        let s = super::read_summary(run)?;
        let wall = s["wall_time_s"].as_f64().unwrap_or(f64::NAN);
        Ok(Rates {
            env_steps_per_s: s["env_steps"].as_f64().unwrap_or(f64::NAN) / wall,
            updates_per_s: s["updates"].as_f64().unwrap_or(f64::NAN) / wall,
        })
    })
}

/// The actors of the experiment `algorithm` runs: SB3's PPO gets as many env processes.
fn actors(algorithm: Algorithm) -> Result<usize> {
    let (name, text) = algorithm.experiment();
    let exp =
        crate::config::Experiment::from_text(text, std::path::Path::new(&format!("{name}.yaml")))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(exp.actors.count)
}

fn sb3_loop(algorithm: Algorithm, python: &PathBuf, script: &PathBuf, steps: u64) -> Result<Rates> {
    let out = std::env::temp_dir().join(format!("armrl-bench-e2e-sb3-{}.json", std::process::id()));
    let like: Vec<String> = match algorithm {
        Algorithm::Sac => vec!["--like".into(), "pusher-sac".into()],
        // One env process per actor of the main job's file.
        Algorithm::Ppo => vec![
            "--like".into(),
            "pusher-ppo".into(),
            "--envs".into(),
            actors(algorithm)?.to_string(),
        ],
    };
    let status = std::process::Command::new(python)
        .arg(script)
        .args(&like)
        .args(["--steps", &steps.to_string()])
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
    let algorithm = args.algorithm;
    let steps = args.steps.unwrap_or(algorithm.default_steps());
    let (name, _) = algorithm.experiment();
    let sb3 = match algorithm {
        Algorithm::Sac => "SAC",
        Algorithm::Ppo => "PPO",
    };
    let (mut ours, mut theirs) = (Vec::new(), Vec::new());
    for r in 0..rounds {
        if !args.json {
            eprintln!(
                "round {} of {rounds}: armrl train {name} ({steps} env steps)…",
                r + 1
            );
        }
        ours.push(armrl_loop(algorithm, steps)?);
        if let Some(python) = &args.python {
            if !args.json {
                eprintln!("round {} of {rounds}: Stable-Baselines3's {sb3}…", r + 1);
            }
            theirs.push(sb3_loop(algorithm, python, &args.script, steps)?);
        }
    }
    let med = |v: &[Rates], f: fn(&Rates) -> f64| median(&mut v.iter().map(f).collect::<Vec<_>>());
    let ratios: Vec<f64> = ours
        .iter()
        .zip(&theirs)
        .map(|(o, t)| o.env_steps_per_s / t.env_steps_per_s)
        .collect();
    let report = serde_json::json!({
        "algorithm": sb3.to_lowercase(),
        "experiment": name,
        "env_steps_per_run": steps,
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
    let shape = match algorithm {
        Algorithm::Sac => "128-128, batch 128, one update per env step",
        Algorithm::Ppo => "64-64 policy and value, batches of 8,192, 10 epochs of minibatch 256",
    };
    println!(
        "the whole {sb3} loop, armrl/Pusher-v0 ({name}: {shape}), {steps} env steps per run, median of {rounds} round(s):"
    );
    println!(
        "  armrl ({} actors, replay, learner; wall time from start to stop): {:.0} env steps/s, {:.0} updates/s",
        actors(algorithm)?,
        f("armrl_env_steps_per_s"),
        f("armrl_updates_per_s")
    );
    if theirs.is_empty() {
        println!(
            "  Stable-Baselines3 beside it: armrl bench e2e --python PYTHON (a Python with torch, stable-baselines3 and ./python)"
        );
    } else {
        let how = match algorithm {
            Algorithm::Sac => "one env".to_string(),
            Algorithm::Ppo => format!("a SubprocVecEnv of {} env processes", actors(algorithm)?),
        };
        println!(
            "  Stable-Baselines3 {sb3} learn() ({how}, one torch thread; training time): {:.0} env steps/s, {:.0} updates/s",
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
