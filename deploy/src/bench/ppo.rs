//! `armrl bench ppo`: the PPO learner's minibatch step beside the PyTorch reference written
//! for the golden test (`learner/tests/golden/ppo.py --bench`, same shapes, same loss), and
//! the whole loop — the real `armrl train` of the PPO pusher file, actors, queue table and
//! learner as separate processes, the main job's file — in env steps/s beside the bare environment on one core
//! measured in the same run, with where the time goes (actors held back by the queue,
//! learner waiting for fragments).

use super::median;
use anyhow::{Context, Result};
use armrl_learner::ppo::{Minibatch, Ppo, PpoNets, PpoParams};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::time::Instant;

/// Options of `armrl bench ppo`.
#[derive(Debug, Clone, clap::Args)]
pub struct PpoBenchArgs {
    /// State vector length.
    #[arg(long, default_value_t = 21)]
    pub obs: usize,
    /// Action length.
    #[arg(long, default_value_t = 6)]
    pub act: usize,
    /// Width of the two hidden layers of each network.
    #[arg(long, default_value_t = 64)]
    pub hidden: usize,
    /// Transitions per minibatch step.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Steps per timed repetition.
    #[arg(long, default_value_t = 200)]
    pub updates: usize,
    /// A Python interpreter with torch: runs the PyTorch reference in the same run.
    #[arg(long)]
    pub torch: Option<PathBuf>,
    /// With --torch: alternate this many armrl and PyTorch measurements; the speed-up
    /// is the median of the rounds' ratios.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// The PyTorch reference script.
    #[arg(long, default_value = crate::PPO_REFERENCE)]
    pub torch_script: PathBuf,
    /// Env steps of the whole-loop run (0 skips it).
    #[arg(long, default_value_t = 300_000)]
    pub loop_steps: u64,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

/// The PPO pusher experiment the loop runs (its budget replaced).
const LOOP_EXPERIMENT: &str = include_str!("../../experiments/pusher-cube-jointvel.yaml");

fn minibatch_step_ms(args: &PpoBenchArgs) -> impl FnMut() -> f64 {
    let nets = PpoNets::seeded(args.obs, &[args.hidden, args.hidden], args.act, 0.0, 0);
    let mut ppo = Ppo::new(PpoParams::default(), nets, 3e-4);
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let (b, o, a) = (args.batch, args.obs, args.act);
    let mut normal = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| rng.random_range(-1.0f32..1.0) + rng.random_range(-1.0f32..1.0))
            .collect()
    };
    let obs = normal(b * o);
    let mu_old = ppo.means(&obs, b);
    let action: Vec<f32> = mu_old
        .iter()
        .zip(normal(b * a))
        .map(|(m, n)| m + n)
        .collect();
    let log_sigma_old = vec![0.0f32; a];
    let log_pi_old: Vec<f32> = (0..b)
        .map(|i| {
            armrl_policy::gaussian::log_prob(
                &action[i * a..(i + 1) * a],
                &mu_old[i * a..(i + 1) * a],
                &log_sigma_old,
            )
        })
        .collect();
    let (advantage, v_target) = (normal(b), normal(b));
    let updates = args.updates;
    move || {
        let mb = Minibatch {
            obs: &obs,
            action: &action,
            log_pi_old: &log_pi_old,
            mu_old: &mu_old,
            log_sigma_old: &log_sigma_old,
            advantage: &advantage,
            v_target: &v_target,
        };
        for _ in 0..20 {
            ppo.step(&mb);
        }
        let mut reps: Vec<f64> = (0..5)
            .map(|_| {
                let t0 = Instant::now();
                for _ in 0..updates {
                    ppo.step(&mb);
                }
                t0.elapsed().as_secs_f64() * 1e3 / updates as f64
            })
            .collect();
        median(&mut reps)
    }
}

fn reference(args: &PpoBenchArgs, python: &PathBuf) -> Result<serde_json::Value> {
    let mut cmd = std::process::Command::new(python);
    cmd.arg(&args.torch_script)
        .arg("--bench")
        .args([
            "--obs",
            &args.obs.to_string(),
            "--act",
            &args.act.to_string(),
        ])
        .args(["--hidden", &args.hidden.to_string()])
        .args(["--batch", &args.batch.to_string(), "--threads", "1"])
        .args(["--updates", &args.updates.to_string()]);
    super::reference_json(&mut cmd, "the PyTorch reference")
}

/// The whole loop: `armrl train` of the PPO pusher file for `steps` env steps in a scratch
/// directory; its summary.
fn whole_loop(steps: u64) -> Result<serde_json::Value> {
    super::train_scratch(
        "ppo",
        "pusher-cube-jointvel",
        LOOP_EXPERIMENT,
        steps,
        super::read_summary,
    )
}

/// Runs the benchmark and prints its report.
pub fn run(args: &PpoBenchArgs) -> Result<()> {
    let mut ours_step = minibatch_step_ms(args);
    let rounds = if args.torch.is_some() {
        args.rounds.max(1)
    } else {
        1
    };
    let (mut ours, mut theirs, mut torch) = (Vec::new(), Vec::new(), None);
    for r in 0..rounds {
        if rounds > 1 && !args.json {
            eprintln!("round {} of {rounds}", r + 1);
        }
        ours.push(ours_step());
        if let Some(python) = &args.torch {
            let t = reference(args, python)?;
            theirs.push(
                t["ms_per_update_median"]
                    .as_f64()
                    .context("the PyTorch reference gave no ms_per_update_median")?,
            );
            torch = Some(t);
        }
    }
    let ratios: Vec<f64> = theirs.iter().zip(&ours).map(|(t, o)| t / o).collect();
    let ms = median(&mut ours.clone());
    let speedup = (!ratios.is_empty()).then(|| median(&mut ratios.clone()));

    // The whole loop beside the bare environment on one core.
    let mut whole = serde_json::Value::Null;
    if args.loop_steps > 0 {
        let exp = crate::config::Experiment::from_text(
            LOOP_EXPERIMENT,
            std::path::Path::new("pusher-cube-jointvel.yaml"),
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        let env_one_core = super::env::steps_per_s(&exp.env.pusher, 20_000)?;
        if !args.json {
            eprintln!(
                "the bare env: {env_one_core:.0} steps/s on one core; now the whole loop ({} env steps)…",
                args.loop_steps
            );
        }
        let s = whole_loop(args.loop_steps)?;
        let wall = s["wall_time_s"].as_f64().unwrap_or(f64::NAN);
        let loop_rate = s["env_steps_per_s"].as_f64().unwrap_or(f64::NAN);
        let actors = s["actors"].as_array().cloned().unwrap_or_default();
        let held: Vec<f64> = actors
            .iter()
            .map(|a| a["rate_limited_s"].as_f64().unwrap_or(0.0) / wall)
            .collect();
        let learner = &s["learner"];
        whole = serde_json::json!({
            "env_steps": s["env_steps"],
            "wall_time_s": wall,
            "env_steps_per_s": loop_rate,
            "env_steps_per_s_bare_one_core": env_one_core,
            "loop_over_bare_one_core": loop_rate / env_one_core,
            "updates": learner["updates"],
            "updates_per_s": learner["updates_per_s"],
            "learner_waiting_fraction": learner["waiting_s"].as_f64().unwrap_or(0.0) / wall,
            "actors_held_back_fraction": held,
            "fragments_stale": s["replay"]["queue"]["fragments_stale"],
            "fragments_out": s["replay"]["queue"]["fragments_out"],
        });
    }
    let report = serde_json::json!({
        "obs": args.obs,
        "act": args.act,
        "hidden": [args.hidden, args.hidden],
        "minibatch": args.batch,
        "ms_per_update_median": ms,
        "updates_per_s": 1e3 / ms,
        "ms_per_update_rounds": ours,
        "torch": torch,
        "torch_ms_per_update_rounds": theirs,
        "speedup_vs_torch_rounds": ratios,
        "speedup_vs_torch": speedup,
        "whole_loop": whole,
    });
    if args.json {
        println!("{report}");
        return Ok(());
    }
    println!(
        "armrl PPO minibatch step (obs {}, action {}, policy and value MLPs {}-{}, minibatch {}, 1 thread):",
        args.obs, args.act, args.hidden, args.hidden, args.batch
    );
    println!(
        "  {ms:.3} ms per step (median of 5 × {}), {:.0} steps/s",
        args.updates,
        1e3 / ms
    );
    match speedup {
        Some(x) => println!(
            "  PyTorch reference: {:.3} ms per step; armrl is {x:.2}× its speed (median of {rounds} round(s))",
            median(&mut theirs.clone())
        ),
        None => println!(
            "  PyTorch beside it: armrl bench ppo --torch .venv/bin/python (the script: {})",
            args.torch_script.display()
        ),
    }
    if !whole.is_null() {
        let w = &whole;
        let f = |k: &str| w[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "whole loop (2 actors, queue table, learner; {} env steps in {:.1} s):",
            w["env_steps"],
            f("wall_time_s")
        );
        println!(
            "  {:.0} env steps/s = {:.2}× the bare env on one core ({:.0} steps/s); {:.0} learner steps/s",
            f("env_steps_per_s"),
            f("loop_over_bare_one_core"),
            f("env_steps_per_s_bare_one_core"),
            f("updates_per_s")
        );
        let held: Vec<String> = w["actors_held_back_fraction"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|v| format!("{:.0}%", 100.0 * v.as_f64().unwrap_or(0.0)))
            .collect();
        println!(
            "  where the time goes: actors held back by the full queue {} of the run; learner waiting for fragments {:.0}%; {} fragments trained on, {} dropped as stale",
            held.join(" / "),
            100.0 * f("learner_waiting_fraction"),
            w["fragments_out"],
            w["fragments_stale"]
        );
    }
    Ok(())
}
