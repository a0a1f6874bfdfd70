//! Role entry points: what `armrl role <replay|learner|recorder|actor>` runs in a child process. Each
//! reads the run directory, sizes its thread pool, and calls its crate's `run`, then writes
//! its summary to `roles/<role>.json`.

use crate::rundir::{RunDir, context};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

/// One role of a run, as the supervisor starts it (`armrl role ...`).
#[derive(clap::Subcommand)]
pub enum RoleCmd {
    /// The replay service.
    Replay {
        /// Run directory created by `armrl train`.
        #[arg(long)]
        run_dir: PathBuf,
        /// Start from the run's replay snapshot (replay/snapshot.bin), if there is one.
        #[arg(long)]
        restore: bool,
        /// How many times this role was started before in this run.
        #[arg(long, default_value_t = 0)]
        incarnation: u32,
    },
    /// The learner (SAC or PPO, as the experiment says).
    Learner {
        /// Run directory created by `armrl train`.
        #[arg(long)]
        run_dir: PathBuf,
        /// Go on from this checkpoint (networks, optimiser state, counts).
        #[arg(long)]
        resume_from: Option<PathBuf>,
        /// Weights versions up to this one were published already (by a learner that died):
        /// the first this one publishes is newer.
        #[arg(long, default_value_t = 0)]
        weights_version_floor: u64,
        /// How many times this role was started before in this run.
        #[arg(long, default_value_t = 0)]
        incarnation: u32,
    },
    /// The recorder: writes the run's `run.mcap`.
    Recorder {
        /// Run directory created by `armrl train`.
        #[arg(long)]
        run_dir: PathBuf,
        /// Segment of the recording (a restarted recorder writes `run-<k>.mcap`).
        #[arg(long, default_value_t = 0)]
        segment: u32,
        /// Serve the recording live on this address (Foxglove WebSocket protocol).
        #[arg(long)]
        live: Option<std::net::SocketAddr>,
        /// The actor drawn on the plain topics (an actor host's first).
        #[arg(long, default_value_t = 0)]
        first_actor: u32,
    },
    /// One actor.
    Actor {
        /// Actor id, 0-based.
        #[arg(long)]
        id: u32,
        /// Run directory created by `armrl train`.
        #[arg(long)]
        run_dir: PathBuf,
        /// How many times this actor was started before in this run.
        #[arg(long, default_value_t = 0)]
        incarnation: u32,
        /// Env steps its predecessors took in finished episodes.
        #[arg(long, default_value_t = 0)]
        env_steps_done: u64,
        /// Its first episode id.
        #[arg(long, default_value_t = 0)]
        first_episode: u64,
    },
}

/// Runs `role` until `shutdown` is set; an error names the role.
pub fn run(role: RoleCmd, shutdown: &AtomicBool) -> Result<()> {
    let (name, r) = match role {
        RoleCmd::Replay {
            run_dir,
            restore,
            incarnation,
        } => (
            "replay",
            replay(&RunDir::new(run_dir), restore, incarnation, shutdown),
        ),
        RoleCmd::Learner {
            run_dir,
            resume_from,
            weights_version_floor,
            incarnation,
        } => (
            "learner",
            learner(
                &RunDir::new(run_dir),
                armrl_learner::Resume {
                    checkpoint: resume_from,
                    weights_version_floor,
                },
                incarnation,
                shutdown,
            ),
        ),
        RoleCmd::Recorder {
            run_dir,
            segment,
            live,
            first_actor,
        } => (
            "recorder",
            recorder(&RunDir::new(run_dir), segment, live, first_actor, shutdown),
        ),
        RoleCmd::Actor {
            id,
            run_dir,
            incarnation,
            env_steps_done,
            first_episode,
        } => (
            "actor",
            actor(
                &RunDir::new(run_dir),
                id,
                armrl_actor::Incarnation {
                    number: incarnation,
                    env_steps_done,
                    first_episode,
                },
                shutdown,
            ),
        ),
    };
    r.map_err(|e| e.context(format!("role {name}")))
}

/// Sizes the global thread pool of the tensor library (rayon). Actors and replay use one
/// thread: on a small machine every process shares the same cores.
fn threads(n: usize) -> Result<()> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build_global()
        .context("cannot size the thread pool")
}

/// Runs the replay service of the run in `run_dir`; with `restore`, from its newest
/// snapshot (a restart, start `incarnation` of the role, or a resumed run).
pub fn replay(
    run_dir: &RunDir,
    restore: bool,
    incarnation: u32,
    shutdown: &AtomicBool,
) -> Result<()> {
    threads(1)?;
    let (exp, info) = run_dir.read()?;
    let ctx = context(&exp, &info);
    let persist = armrl_replay::Persist {
        snapshot: Some(run_dir.replay_snapshot()),
        restore,
        background: true,
    };
    let seed = exp.seed ^ 0x5eed_0001 ^ (u64::from(incarnation) << 40);
    // n-step returns discount with the learner's γ.
    let summary = armrl_replay::run(
        &exp.replay,
        &ctx,
        seed,
        exp.learner.gamma,
        &persist,
        shutdown,
    )?;
    run_dir.write_role_summary("replay", &summary)
}

/// Runs the learner of the run in `run_dir`; `resume` may continue from a checkpoint (a
/// restart, start `incarnation` of the role, or a resumed run).
pub fn learner(
    run_dir: &RunDir,
    resume: armrl_learner::Resume,
    incarnation: u32,
    shutdown: &AtomicBool,
) -> Result<()> {
    let (exp, info) = run_dir.read()?;
    threads(exp.learner.threads)?;
    let ctx = context(&exp, &info);
    // A restarted learner draws other noise than the one that died.
    let seed = exp.seed ^ 0x5eed_0002 ^ (u64::from(incarnation) << 40);
    let summary = armrl_learner::run(
        &exp.learner,
        &ctx,
        seed,
        run_dir.path(),
        &resume,
        exp.planned_updates(),
        shutdown,
    )?;
    run_dir.write_role_summary("learner", &summary)
}

/// Runs the recorder of the run in `run_dir`, writing segment `segment` of its recording.
/// Segment `k > 0` (a restarted recorder's) is `run-<k>.mcap`.
pub fn recorder(
    run_dir: &RunDir,
    segment: u32,
    live: Option<std::net::SocketAddr>,
    first_actor: u32,
    shutdown: &AtomicBool,
) -> Result<()> {
    threads(1)?;
    let (exp, info) = run_dir.read()?;
    let ctx = context(&exp, &info);
    let summary = armrl_recorder::service::run(
        &ctx,
        &run_dir.mcap_segment(segment),
        &exp.record,
        live,
        first_actor,
        shutdown,
    )?;
    run_dir.write_role_summary("recorder", &summary)
}

/// Runs actor `id` of the run in `run_dir`, its start `incarnation`. An actor of the
/// `gymnasium` task becomes a Python process in place (exec: the same process, its log and
/// its supervision), which runs the same actor role through the Python package.
pub fn actor(
    run_dir: &RunDir,
    id: u32,
    incarnation: armrl_actor::Incarnation,
    shutdown: &AtomicBool,
) -> Result<()> {
    let (exp, _) = run_dir.read()?;
    if exp.env.task == armrl_actor::Task::Gymnasium {
        use std::os::unix::process::CommandExt;
        let error = armrl_run::acting::python_command(&exp.env.gymnasium)
            .arg("run")
            .arg("--run-dir")
            .arg(run_dir.path())
            .args(["--id", &id.to_string()])
            .args(["--incarnation", &incarnation.number.to_string()])
            .args(["--env-steps-done", &incarnation.env_steps_done.to_string()])
            .args(["--first-episode", &incarnation.first_episode.to_string()])
            .exec();
        return Err(error).with_context(|| {
            format!(
                "cannot start the Python actor with {} (env.gymnasium.python)",
                exp.env.gymnasium.python.display()
            )
        });
    }
    armrl_run::acting::actor(run_dir, id, incarnation, shutdown, None)
}
