//! The actor role, for both kinds of actor process: `armrl role actor` (the Rust tasks) and
//! the Python actor of the `gymnasium` task (`python -m armrl.gym_actor`, through the
//! Python package's extension), which hands in the environment it built. And what the
//! supervisor and `armrl check` learn of a Gymnasium environment before any process starts.

use crate::rundir::{RunDir, context};
use anyhow::{Context, Result};
use armrl_actor::GymnasiumConfig;
use armrl_actor::env::Env;
use armrl_proto::{EnvSpec, FrameShape, MAX_ACTION_DIM, MAX_OBS_DIM};
use std::process::Command;
use std::sync::atomic::AtomicBool;

/// Runs actor `id` of the run in `run_dir`, its start `incarnation`: with `env` if given
/// (a Python actor's), else the run's own task's.
pub fn actor(
    run_dir: &RunDir,
    id: u32,
    incarnation: armrl_actor::Incarnation,
    shutdown: &AtomicBool,
    env: Option<Box<dyn Env + '_>>,
) -> Result<()> {
    // Actors use one thread: on a small machine every process shares the same cores.
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .context("cannot size the thread pool")?;
    let (exp, info) = run_dir.read()?;
    // An actor host's run directory counts its ids up to its last (`armrl join`).
    if id as usize >= exp.actors.count {
        anyhow::bail!(
            "actor id {id} is out of range: the run has {} actors",
            exp.actors.count
        );
    }
    let ctx = context(&exp, &info);
    let seed = armrl_actor::env::mix_seed(exp.seed ^ (u64::from(id) << 32) ^ 0xac70);
    let budget = if info.shared_budget {
        u64::MAX
    } else {
        exp.actor_budget(id as usize)
    };
    let env = match env {
        Some(env) => env,
        None => armrl_actor::make_env(&exp.env)?,
    };
    let summary = armrl_actor::run_env(
        env,
        &exp.actors,
        &exp.record,
        &ctx,
        id,
        incarnation,
        budget,
        seed,
        shutdown,
    )?;
    run_dir.write_role_summary(&format!("actor-{id}"), &summary)
}

/// What the Python package reports of a Gymnasium environment's spaces
/// (`python -m armrl.gym_actor inspect`).
#[derive(Debug, Clone, serde::Deserialize)]
struct GymnasiumSpaces {
    /// Length of the flattened observation.
    obs_dim: usize,
    /// Length of the action.
    action_dim: usize,
}

/// The command that runs the Python package's actor module with `cfg.python`.
pub fn python_command(cfg: &GymnasiumConfig) -> Command {
    let mut cmd = Command::new(&cfg.python);
    cmd.args(["-m", "armrl.gym_actor"]);
    cmd
}

/// Builds `cfg`'s environment once in its Python (as the actors will) and reads its spaces;
/// an environment armrl's learner cannot take (discrete or nested spaces), a Python without
/// Gymnasium or the `armrl` package, or an id Gymnasium does not know is refused naming it.
pub fn inspect_gymnasium(cfg: &GymnasiumConfig) -> Result<EnvSpec, String> {
    if cfg.id.is_empty() {
        return Err(
            "env.gymnasium.id: empty; name the Gymnasium environment, e.g. Pusher-v5".into(),
        );
    }
    let kwargs = serde_json::Value::Object(cfg.kwargs.clone()).to_string();
    let out = python_command(cfg)
        .args(["inspect", "--id", &cfg.id, "--kwargs", &kwargs])
        .output()
        .map_err(|e| {
            format!(
                "env.gymnasium.python: cannot run {}: {e}",
                cfg.python.display()
            )
        })?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last = stderr
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        let hint = if stderr.contains("No module named armrl")
            || stderr.contains("No module named 'armrl'")
        {
            format!(
                " ({} lacks the armrl package: pip install ./python into it)",
                cfg.python.display()
            )
        } else {
            String::new()
        };
        return Err(format!(
            "env.gymnasium: {} could not build {}: {last}{hint}",
            cfg.python.display(),
            cfg.id
        ));
    }
    let spaces: GymnasiumSpaces = serde_json::from_slice(&out.stdout).map_err(|e| {
        format!(
            "env.gymnasium: unreadable answer from {}: {e}",
            cfg.python.display()
        )
    })?;
    if spaces.obs_dim == 0 || spaces.obs_dim > MAX_OBS_DIM {
        return Err(format!(
            "env.gymnasium.id: {} has observations of {} values; armrl takes 1 to {MAX_OBS_DIM}",
            cfg.id, spaces.obs_dim
        ));
    }
    if spaces.action_dim == 0 || spaces.action_dim > MAX_ACTION_DIM {
        return Err(format!(
            "env.gymnasium.id: {} has actions of {} values; armrl takes 1 to {MAX_ACTION_DIM}",
            cfg.id, spaces.action_dim
        ));
    }
    Ok(EnvSpec {
        obs_dim: spaces.obs_dim,
        action_dim: spaces.action_dim,
        frame: FrameShape::NONE,
    })
}

/// The shapes of `env`'s environment: built here for the Rust tasks, asked of its Python
/// for a Gymnasium one.
pub fn env_spec(env: &armrl_actor::EnvConfig) -> Result<EnvSpec, String> {
    match env.task {
        armrl_actor::Task::Gymnasium => inspect_gymnasium(&env.gymnasium),
        _ => armrl_actor::make_env(env)
            .map(|e| e.spec())
            .map_err(|e| e.to_string()),
    }
}
