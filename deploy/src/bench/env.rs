//! `armrl bench env`: env steps per second on one core for each pusher control mode and
//! object, with uniformly random actions (resets included), beside Gymnasium's MuJoCo
//! `Pusher-v5` measured in the same run when `--python` names an interpreter that has
//! `gymnasium[mujoco]`.

use anyhow::{Context, Result};
use armrl_actor::env::Env;
use armrl_actor::env::pusher::{ControlMode, Features, ObjectKind, Pusher, PusherConfig};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::time::Instant;

/// Options of `armrl bench env`.
#[derive(Debug, Clone)]
pub struct EnvBenchArgs {
    /// Env steps per case.
    pub steps: u64,
    /// Physics steps per control step.
    pub substeps: u32,
    /// A Python with gymnasium[mujoco], for the baseline.
    pub python: Option<PathBuf>,
    /// The baseline script.
    pub script: PathBuf,
    /// Print JSON only.
    pub json: bool,
}

fn steps_per_s(cfg: &PusherConfig, steps: u64) -> Result<f64> {
    let mut env = Pusher::new(cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
    let dim = env.spec().action_dim;
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let actions: Vec<f32> = (0..1024 * dim)
        .map(|_| rng.random_range(-1.0..=1.0))
        .collect();
    env.reset(0);
    let mut episode = 0;
    let t0 = Instant::now();
    for i in 0..steps as usize {
        let k = (i % 1024) * dim;
        if env.step(&actions[k..k + dim]).step_type == armrl_actor::env::StepType::Last {
            episode += 1;
            env.reset(episode);
        }
    }
    Ok(steps as f64 / t0.elapsed().as_secs_f64())
}

/// Runs every case and prints the table.
pub fn run(args: &EnvBenchArgs) -> Result<()> {
    let baseline = match &args.python {
        Some(py) => {
            let out = std::process::Command::new(py)
                .arg(&args.script)
                .args(["--steps", &args.steps.to_string()])
                .output()
                .with_context(|| format!("cannot run {}", py.display()))?;
            anyhow::ensure!(
                out.status.success(),
                "the Gymnasium baseline failed:\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let text = String::from_utf8_lossy(&out.stdout);
            let v: serde_json::Value =
                serde_json::from_str(text.trim().lines().last().unwrap_or(""))
                    .context("the Gymnasium baseline printed no JSON")?;
            v["steps_per_s"].as_f64()
        }
        None => None,
    };
    let mut rows = Vec::new();
    for object in [ObjectKind::Cube, ObjectKind::Sphere] {
        for control in [
            ControlMode::JointVelocity,
            ControlMode::JointPosition,
            ControlMode::EeVelocity,
            ControlMode::EePosition,
        ] {
            let cfg = PusherConfig {
                object,
                control,
                features: if control.is_end_effector() {
                    Features::Full
                } else {
                    Features::Simple
                },
                physics_substeps: args.substeps,
                ..Default::default()
            };
            let sps = steps_per_s(&cfg, args.steps)?;
            rows.push(serde_json::json!({
                "object": format!("{object:?}").to_lowercase(),
                "control": serde_json::to_value(control)?,
                "substeps": args.substeps,
                "steps_per_s": sps,
                "vs_gym_pusher_v5": baseline.map(|b| sps / b),
            }));
        }
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({"gym_pusher_v5_steps_per_s": baseline, "cases": rows})
        );
        return Ok(());
    }
    println!(
        "pusher env steps/s on one core, random actions, {} physics substeps per 20 ms step:",
        args.substeps
    );
    println!(
        "{:<8} {:<16} {:>12} {:>14}",
        "object", "control", "steps/s", "× Pusher-v5"
    );
    for r in &rows {
        println!(
            "{:<8} {:<16} {:>12.0} {:>14}",
            r["object"].as_str().unwrap_or(""),
            r["control"].as_str().unwrap_or(""),
            r["steps_per_s"].as_f64().unwrap_or(0.0),
            r["vs_gym_pusher_v5"]
                .as_f64()
                .map_or("-".into(), |x| format!("{x:.2}")),
        );
    }
    match baseline {
        Some(b) => println!("Gymnasium MuJoCo Pusher-v5, same machine, same run: {b:.0} steps/s"),
        None => println!(
            "baseline: armrl bench env --python .venv/bin/python (a Python with gymnasium[mujoco]; script {})",
            args.script.display()
        ),
    }
    Ok(())
}
