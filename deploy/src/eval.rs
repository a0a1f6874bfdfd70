//! `armrl eval RUN_DIR`: the deterministic policy (the mean action, squashed) of a run's
//! newest or a named checkpoint on fresh episode seeds; reports the task metric the way the
//! pusher paper does — final object-to-goal distance — as median, p90 and success rates.

use crate::rundir::{RunDir, write_json};
use anyhow::{Context, Result};
use armrl_actor::env::StepType;
use armrl_actor::env::pusher::{IkMethod, mix_seed};
use armrl_actor::runner::FrameStack;
use armrl_learner::network::{PolicyInference, PolicyShape};
use std::path::{Path, PathBuf};

/// Options of `armrl eval`.
#[derive(Debug, Clone)]
pub struct EvalArgs {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Episodes to run.
    pub episodes: u64,
    /// A checkpoint file; the run's newest if `None`.
    pub checkpoint: Option<PathBuf>,
    /// Evaluate an end-effector policy under this inverse kinematics instead of the one it
    /// was trained with: the same policy's joint-limit and singularity figures under `dls`
    /// and `qp`.
    pub ik: Option<IkMethod>,
    /// Record every episode as MCAP beside the report.
    pub mcap: bool,
}

/// The newest `checkpoints/sac-*.safetensors` of a run.
pub fn newest_checkpoint(run_dir: &Path) -> Result<PathBuf> {
    let dir = run_dir.join("checkpoints");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("{} has no checkpoints folder", run_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    files
        .pop()
        .with_context(|| format!("no checkpoint in {}", dir.display()))
}

/// The q-quantile (0..=1) of sorted values, by linear interpolation.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = q * (sorted.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] * (1.0 - f) + sorted[j] * f
}

/// Runs the evaluation and prints and writes its report.
pub fn run(args: &EvalArgs) -> Result<i32> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .ok();
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let run_dir = RunDir(args.run_dir.clone());
    // Evaluation reads the config and a checkpoint and runs the env in this process: the
    // message protocol of the run does not matter.
    let (mut exp, info) = run_dir.read_any_protocol()?;
    let trained_ik = exp.env.pusher.ik;
    let ee = exp.env.task == armrl_actor::Task::Pusher && exp.env.pusher.control.is_end_effector();
    if let Some(ik) = args.ik {
        anyhow::ensure!(
            ee,
            "--ik applies to the pusher's end-effector control only; {} is {}",
            run_dir.0.display(),
            match exp.env.task {
                armrl_actor::Task::Pusher => format!(
                    "{} control",
                    serde_json::to_value(exp.env.pusher.control)?
                        .as_str()
                        .unwrap_or("?")
                ),
                armrl_actor::Task::Reacher => "the reacher".into(),
            }
        );
        exp.env.pusher.ik = ik;
    }
    let ik_name = |ik: IkMethod| match ik {
        IkMethod::Dls => "dls",
        IkMethod::Qp => "qp",
    };
    let ckpt = match &args.checkpoint {
        Some(p) => p.clone(),
        None => newest_checkpoint(&run_dir.0)?,
    };
    let shape = PolicyShape::of_run(&crate::rundir::context(&exp, &info))?;
    let flat = armrl_learner::load_policy_checkpoint(&ckpt, &shape)?;
    let mut policy = PolicyInference::new(&shape)?;
    policy.load_flat(&flat)?;
    let mut env = armrl_actor::make_env(&exp.env).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut frames = FrameStack::for_policy(&shape);
    let stem = ckpt
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("checkpoint")
        .to_string();
    let suffix = match args.ik {
        Some(ik) if ik != trained_ik => format!("-{}", ik_name(ik)),
        _ => String::new(),
    };
    let mut recorder = if args.mcap {
        Some(crate::record::Recorder::create(
            &run_dir.0.join(format!("eval-{stem}{suffix}.mcap")),
        )?)
    } else {
        None
    };
    // Recorded time: simulated time, episodes one after another, from now.
    let (t0_ns, dt_ns) = (
        crate::record::now_ns(),
        (f64::from(env.control_dt_s()) * 1e9) as u64,
    );
    let mut t_ns = t0_ns;
    let record_step = |rec: &mut crate::record::Recorder,
                       env: &dyn armrl_actor::env::Env,
                       t_ns: u64,
                       ep: u64,
                       step: u32,
                       reward: f32|
     -> Result<()> {
        let stats = armrl_actor::env::scene::step_stats(env, ep, step, reward);
        let image = env
            .camera()
            .map(|(rgb, width, height)| crate::record::Image { rgb, width, height });
        rec.step(0, t_ns, &env.scene(), image, &stats)
    };

    let (mut mean, mut log_std) = (vec![0.0; info.action_dim], vec![0.0; info.action_dim]);
    let mut action = vec![0.0; info.action_dim];
    let mut distances = Vec::new();
    let mut returns = Vec::new();
    let (mut steps, mut limit_steps, mut singular_steps, mut box_exits) = (0u64, 0u64, 0u64, 0u64);
    for ep in 0..args.episodes {
        // Evaluation seeds: a stream of their own, apart from the actors' training seeds.
        let mut obs = env
            .reset(mix_seed(0xe7a1_0000_0000 + ep))
            .observation
            .to_vec();
        frames.reset(env.image().unwrap_or(&[]));
        if let Some(rec) = recorder.as_mut() {
            record_step(rec, env.as_ref(), t_ns, ep, 0, 0.0)?;
        }
        let mut ret = 0.0f64;
        let mut step = 0u32;
        loop {
            policy.distribution(&obs, frames.as_slice(), &mut mean, &mut log_std);
            for (a, m) in action.iter_mut().zip(&mean) {
                *a = m.tanh();
            }
            let ts = env.step(&action);
            let reward = ts.reward;
            ret += f64::from(reward);
            obs.copy_from_slice(ts.observation);
            let last = ts.step_type == StepType::Last;
            frames.push(env.image().unwrap_or(&[]));
            step += 1;
            t_ns += dt_ns;
            if let Some(rec) = recorder.as_mut() {
                record_step(rec, env.as_ref(), t_ns, ep, step, reward)?;
            }
            if last {
                break;
            }
        }
        let m = env.metrics();
        if let Some(rec) = recorder.as_mut() {
            rec.episode(
                t_ns,
                &serde_json::json!({
                    "episode": ep,
                    "return": ret,
                    "final_distance_m": m.object_goal_distance_m,
                    "steps": m.steps,
                    "joint_limit_steps": m.joint_limit_steps,
                    "near_singular_steps": m.near_singular_steps,
                    "box_exits": m.box_exits,
                }),
            )?;
        }
        // A gap of one second between episodes on the recording's time line.
        t_ns += 1_000_000_000;
        distances.push(f64::from(m.object_goal_distance_m));
        returns.push(ret);
        steps += u64::from(m.steps);
        limit_steps += u64::from(m.joint_limit_steps);
        singular_steps += u64::from(m.near_singular_steps);
        box_exits += u64::from(m.box_exits);
    }
    let distance_name = match exp.env.task {
        armrl_actor::Task::Pusher => "object to goal",
        armrl_actor::Task::Reacher => "end-effector to target",
    };
    let mut sorted = distances.clone();
    sorted.sort_by(f64::total_cmp);
    let n = distances.len() as f64;
    let within = |m: f64| distances.iter().filter(|d| **d <= m).count() as f64 / n;
    let report = serde_json::json!({
        "run_dir": run_dir.0,
        "checkpoint": ckpt,
        "episodes": args.episodes,
        "task": exp.env.task,
        "control": (exp.env.task == armrl_actor::Task::Pusher).then_some(exp.env.pusher.control),
        "ik": ee.then(|| ik_name(exp.env.pusher.ik)),
        "trained_with_ik": ee.then(|| ik_name(trained_ik)),
        "final_distance_m": {
            "median": quantile(&sorted, 0.5),
            "p90": quantile(&sorted, 0.9),
            "mean": distances.iter().sum::<f64>() / n,
        },
        "success_rate": { "within_1cm": within(0.01), "within_2cm": within(0.02) },
        "mean_return": returns.iter().sum::<f64>() / n,
        "joint_limit_step_fraction": limit_steps as f64 / steps.max(1) as f64,
        "near_singular_step_fraction": singular_steps as f64 / steps.max(1) as f64,
        "box_exits_per_episode": box_exits as f64 / n,
        "distance": distance_name,
        "distances_m": distances,
    });
    let out = run_dir.0.join(format!("eval-{stem}{suffix}.json"));
    write_json(&out, &report)?;
    let recording = match recorder {
        Some(rec) => format!(
            "\n  episodes recorded in {} (open it in Foxglove)",
            rec.finish()?.display()
        ),
        None => String::new(),
    };
    println!(
        "{} episodes of {} (deterministic policy{}):\n  final {} distance: median {:.1} cm, p90 {:.1} cm\n  success: {:.0}% within 1 cm, {:.0}% within 2 cm; mean return {:.1}\n  steps at a joint limit {:.1}%, near a singularity {:.1}%; safety box exits per episode {:.2}\n  written to {}{recording}",
        args.episodes,
        ckpt.display(),
        if ee {
            format!(", {} inverse kinematics", ik_name(exp.env.pusher.ik))
        } else {
            String::new()
        },
        distance_name,
        100.0 * quantile(&sorted, 0.5),
        100.0 * quantile(&sorted, 0.9),
        100.0 * within(0.01),
        100.0 * within(0.02),
        returns.iter().sum::<f64>() / n,
        100.0 * limit_steps as f64 / steps.max(1) as f64,
        100.0 * singular_steps as f64 / steps.max(1) as f64,
        box_exits as f64 / n,
        out.display()
    );
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 5.0);
        assert!((quantile(&v, 0.9) - 4.6).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
    }
}
