//! `armrl bench env`: env steps per second on one core for each pusher control mode and
//! object, with uniformly random actions (resets included), beside Gymnasium's MuJoCo
//! `Pusher-v5` measured in the same run when `--python` names an interpreter that has
//! `gymnasium[mujoco]`; and a contact-fidelity table that shows why the default physics
//! settings were chosen: the same scripted push under several settings, each against a
//! fine-stepped reference run in the same invocation. The visual reacher follows: env steps/s
//! with its 160×90 wrist camera rendered every step, for each safety filter, beside
//! Gymnasium's `Reacher-v5` rendering 160×90 `rgb_array` frames (software OpenGL).

use anyhow::Result;
use armrl_actor::control::safety::SafetyMode;
use armrl_actor::env::Env;
use armrl_actor::env::probe::{Physics, push_probe};
use armrl_actor::env::pusher::{ControlMode, Features, ObjectKind, Pusher, PusherConfig};
use armrl_actor::env::reacher::{Observation, Reacher, ReacherConfig};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::time::Instant;

/// Options of `armrl bench env`.
#[derive(Debug, Clone, clap::Args)]
pub struct EnvBenchArgs {
    /// Env steps per case.
    #[arg(long, default_value_t = 5000)]
    pub steps: u64,
    /// A Python interpreter with gymnasium[mujoco]: runs Pusher-v5 in the same run.
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// The baseline script.
    #[arg(long, default_value = "deploy/bench/gym_pusher_baseline.py")]
    pub script: PathBuf,
    /// Rounds of the pusher table: each round times every case and, with --python, a
    /// Pusher-v5 run right after each; a case's figures are the medians over the rounds
    /// of its steps/s and of its ratio to the Pusher-v5 run beside it.
    #[arg(long, default_value_t = 1)]
    pub rounds: usize,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

/// Steps/s of a pusher of `cfg` over `steps` random actions, on this thread.
pub(crate) fn steps_per_s(cfg: &PusherConfig, steps: u64) -> Result<f64> {
    let mut env = Pusher::new(cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(time_env(&mut env, steps))
}

/// Steps/s of `env` over `steps` uniformly random actions, resets included.
fn time_env(env: &mut dyn Env, steps: u64) -> f64 {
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
    steps as f64 / t0.elapsed().as_secs_f64()
}

/// Runs the Gymnasium baseline script, returning its steps/s.
fn gym_baseline(args: &EnvBenchArgs, extra: &[&str], steps: u64) -> Result<Option<f64>> {
    let Some(py) = &args.python else {
        return Ok(None);
    };
    let mut cmd = std::process::Command::new(py);
    cmd.arg(&args.script)
        .args(["--steps", &steps.to_string()])
        .args(extra);
    let v = super::reference_json(&mut cmd, &format!("the Gymnasium baseline {extra:?}"))?;
    Ok(v["steps_per_s"].as_f64())
}

/// The reacher rows: the image task under each safety filter, and the state variant.
fn reacher_rows(steps: u64, baseline: Option<f64>) -> Result<Vec<serde_json::Value>> {
    let mut rows = Vec::new();
    for (observation, safety) in [
        (Observation::Image, SafetyMode::None),
        (Observation::Image, SafetyMode::Reactive),
        (Observation::Image, SafetyMode::Qp),
        (Observation::State, SafetyMode::Reactive),
    ] {
        let cfg = ReacherConfig {
            observation,
            safety,
            ..Default::default()
        };
        let mut env = Reacher::new(&cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
        let sps = time_env(&mut env, steps);
        let qp = env.safety_stats();
        rows.push(serde_json::json!({
            "observation": serde_json::to_value(observation)?,
            "safety": serde_json::to_value(safety)?,
            "steps_per_s": sps,
            "vs_gym_reacher_v5_rendering": baseline.map(|b| sps / b),
            // Per physics step of the filter: model, constraints, and clarabel when needed.
            "qp_solve_us": (qp.qp_solves > 0).then(|| qp.qp_time_us / qp.qp_solves as f64),
            "qp_failures": qp.qp_failures,
            "qp_active_fraction": (qp.qp_solves > 0).then(|| qp.qp_active as f64 / qp.qp_solves as f64),
        }));
    }
    Ok(rows)
}

/// The fine-stepped reference of the contact table: 1 ms solver substeps.
const REFERENCE: Physics = Physics {
    substeps: 20,
    solver_iterations: 8,
    pgs_iterations: 1,
};

/// The contact table: the default physics beside the reference, rapier's own defaults at
/// one and four physics steps, and cheaper and dearer neighbours of the default.
fn contact_table(steps: u64, baseline: Option<f64>) -> Result<Vec<serde_json::Value>> {
    let default = Physics::of(&PusherConfig::default());
    let candidates = [
        (REFERENCE, "reference"),
        (
            Physics {
                substeps: 4,
                solver_iterations: 4,
                pgs_iterations: 1,
            },
            "rapier defaults, 4 steps",
        ),
        (
            Physics {
                substeps: 1,
                solver_iterations: 4,
                pgs_iterations: 1,
            },
            "rapier defaults, 1 step",
        ),
        (
            Physics {
                solver_iterations: 1,
                ..default
            },
            "",
        ),
        (default, "default"),
        (
            Physics {
                solver_iterations: 4,
                ..default
            },
            "",
        ),
    ];
    let reference = push_probe(REFERENCE).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut rows = Vec::new();
    for (physics, note) in candidates {
        let probe = push_probe(physics).map_err(|e| anyhow::anyhow!("{e}"))?;
        // The reference costs ~30× a step: time it on fewer steps.
        let n = if note == "reference" {
            steps / 20
        } else {
            steps
        };
        let sps = steps_per_s(&physics.apply(PusherConfig::default()), n.max(300))?;
        let label = format!(
            "{}×{}×{}{}",
            physics.substeps,
            physics.solver_iterations,
            physics.pgs_iterations,
            if note.is_empty() {
                String::new()
            } else {
                format!(" ({note})")
            }
        );
        let error = ((probe.final_xy[0] - reference.final_xy[0]).powi(2)
            + (probe.final_xy[1] - reference.final_xy[1]).powi(2))
        .sqrt();
        rows.push(serde_json::json!({
            "physics": label,
            "substeps": physics.substeps,
            "solver_iterations": physics.solver_iterations,
            "pgs_iterations": physics.pgs_iterations,
            "steps_per_s": sps,
            "vs_gym_pusher_v5": baseline.map(|b| sps / b),
            "max_penetration_mm": probe.max_penetration_m * 1e3,
            "push_error_mm": error * 1e3,
            "max_lift_mm": probe.max_lift_m * 1e3,
        }));
    }
    Ok(rows)
}

/// Runs every case and prints the tables.
pub fn run(args: &EnvBenchArgs) -> Result<()> {
    let baseline = gym_baseline(args, &[], args.steps)?;
    // Rendering makes the reacher baseline ~100× slower: fewer steps.
    let reacher_steps = (args.steps / 10).max(200);
    let reacher_baseline = gym_baseline(
        args,
        &["--env", "Reacher-v5", "--render", "160", "90"],
        (reacher_steps / 4).max(200),
    )?;
    let mut cases = Vec::new();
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
                ..Default::default()
            };
            cases.push((object, control, cfg));
        }
    }
    // Per case, its steps/s and its ratio to the Pusher-v5 run right after it, each round.
    let rounds = args.rounds.max(1);
    let mut sps = vec![Vec::new(); cases.len()];
    let mut ratios = vec![Vec::new(); cases.len()];
    for round in 0..rounds {
        if rounds > 1 && !args.json {
            eprintln!("round {} of {rounds}…", round + 1);
        }
        for (i, (_, _, cfg)) in cases.iter().enumerate() {
            let s = steps_per_s(cfg, args.steps)?;
            sps[i].push(s);
            if args.python.is_some()
                && let Some(b) = gym_baseline(args, &[], args.steps)?
            {
                ratios[i].push(s / b);
            }
        }
    }
    let med = |v: &[f64]| (!v.is_empty()).then(|| super::median(&mut v.to_vec()));
    let mut rows = Vec::new();
    for (i, (object, control, _)) in cases.iter().enumerate() {
        rows.push(serde_json::json!({
            "object": format!("{object:?}").to_lowercase(),
            "control": serde_json::to_value(control)?,
            "steps_per_s": med(&sps[i]),
            "vs_gym_pusher_v5": med(&ratios[i]),
            "steps_per_s_rounds": sps[i],
            "vs_gym_pusher_v5_rounds": ratios[i],
        }));
    }
    let contacts = contact_table(args.steps, baseline)?;
    let reacher = reacher_rows(reacher_steps, reacher_baseline)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "rounds": rounds,
                "gym_pusher_v5_steps_per_s": baseline,
                "gym_reacher_v5_rendering_steps_per_s": reacher_baseline,
                "cases": rows,
                "contacts": contacts,
                "reacher": reacher,
            })
        );
        return Ok(());
    }
    let d = Physics::of(&PusherConfig::default());
    println!(
        "pusher env steps/s on one core, random actions, default physics ({} step × {} solver substeps × {} PGS iterations per 20 ms){}:",
        d.substeps,
        d.solver_iterations,
        d.pgs_iterations,
        if rounds > 1 {
            format!(
                ", medians of {rounds} rounds (the ratio: to the Pusher-v5 run beside each case)"
            )
        } else {
            String::new()
        }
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
    println!();
    println!(
        "contacts: a scripted 7 cm push of the cube (joint velocity control), against the reference {}×{}×{}:",
        REFERENCE.substeps, REFERENCE.solver_iterations, REFERENCE.pgs_iterations
    );
    println!(
        "{:<34} {:>10} {:>12} {:>16} {:>14} {:>8}",
        "physics", "steps/s", "× Pusher-v5", "penetration mm", "push error mm", "lift mm"
    );
    for r in &contacts {
        println!(
            "{:<34} {:>10.0} {:>12} {:>16.2} {:>14.2} {:>8.2}",
            r["physics"].as_str().unwrap_or(""),
            r["steps_per_s"].as_f64().unwrap_or(0.0),
            r["vs_gym_pusher_v5"]
                .as_f64()
                .map_or("-".into(), |x| format!("{x:.2}")),
            r["max_penetration_mm"].as_f64().unwrap_or(0.0),
            r["push_error_mm"].as_f64().unwrap_or(0.0),
            r["max_lift_mm"].as_f64().unwrap_or(0.0),
        );
    }
    println!();
    println!(
        "visual reacher env steps/s on one core, random torques, 160×90 camera rendered every step:"
    );
    println!(
        "{:<12} {:<10} {:>10} {:>22} {:>18} {:>12}",
        "observation",
        "safety",
        "steps/s",
        "× Reacher-v5 + render",
        "QP µs/physics step",
        "QP solved %"
    );
    for r in &reacher {
        println!(
            "{:<12} {:<10} {:>10.0} {:>22} {:>18} {:>12}",
            r["observation"].as_str().unwrap_or(""),
            r["safety"].as_str().unwrap_or(""),
            r["steps_per_s"].as_f64().unwrap_or(0.0),
            r["vs_gym_reacher_v5_rendering"]
                .as_f64()
                .map_or("-".into(), |x| format!("{x:.1}")),
            r["qp_solve_us"]
                .as_f64()
                .map_or("-".into(), |x| format!("{x:.0}")),
            r["qp_active_fraction"]
                .as_f64()
                .map_or("-".into(), |x| format!("{:.0}", 100.0 * x)),
        );
    }
    if let Some(b) = reacher_baseline {
        println!(
            "Gymnasium MuJoCo Reacher-v5 rendering 160×90 rgb_array (MUJOCO_GL=egl), same run: {b:.0} steps/s"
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
