//! `armrl train`: creates the run directory, cleans stale shared memory of dead processes,
//! starts replay, the recorder, learner and the actors as child processes (this binary re-executed with a
//! role subcommand), shows live progress, stops everything cleanly at the step budget or on
//! SIGINT/SIGTERM, and writes `summary.json`.

use crate::config::Experiment;
use crate::rundir::{RunDir, RunInfo, utc_stamp, write_json};
use crate::signals;
use anyhow::{Context, Result};
use armrl_proto::ipc;
use armrl_proto::{EpisodeStats, LearnerStats, ReplayStatus, role_kind};
use iceoryx2::prelude::*;
use serde::Serialize;
use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// What `armrl train` was asked.
#[derive(Debug, Clone)]
pub struct TrainArgs {
    /// The experiment file (a new run).
    pub experiment: PathBuf,
    /// A stopped or crashed run to go on with (`experiment` is then its `config.yaml`).
    pub resume: Option<PathBuf>,
    /// Parent of the run directories.
    pub runs_dir: PathBuf,
    /// Replaces the file's `seed`.
    pub seed: Option<u64>,
    /// Replaces the file's `total_env_steps`.
    pub total_env_steps: Option<u64>,
    /// No progress lines (the start, the end and errors are still printed).
    pub quiet: bool,
}

/// How `train` ended: the exit code and the run directory, once one was created.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// 0 completed, 1 failed, 2 refused input, 130 interrupted.
    pub code: i32,
    /// The run directory.
    pub run_dir: Option<PathBuf>,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Every actor finished its budget.
    Completed,
    /// Stopped by SIGINT/SIGTERM.
    Interrupted,
    /// A role failed.
    Failed,
}

struct Role {
    name: String,
    /// The role subcommand and its fixed arguments.
    args: Vec<String>,
    child: Child,
    status: Option<ExitStatus>,
    /// Earlier processes of this role in the run (0: the first is running).
    incarnation: u32,
    /// The process died and a new one starts at this time.
    restart_at: Option<Instant>,
    /// The first episode id of an actor's current process.
    first_episode: u64,
    /// Added to the incarnation a process is told (a resumed run's processes draw other
    /// noise than the first run's; a resumed recording's segments follow the old ones).
    salt: u32,
    /// The current process's newest heartbeat (its start, before the first).
    last_beat: Instant,
    /// Why the supervisor killed the current process, if it did (it hung).
    killed_because: Option<String>,
}

impl Role {
    fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// The process ended badly, and no restart is scheduled yet.
    fn newly_dead(&mut self) -> Option<ExitStatus> {
        if self.restart_at.is_some() {
            return None;
        }
        self.poll().filter(|s| !s.success())
    }

    /// The process ended well (and is not waiting for a restart).
    fn finished(&mut self) -> bool {
        self.restart_at.is_none() && self.poll().is_some_and(|s| s.success())
    }

    /// What ended the process: what the supervisor killed it for, or its exit status.
    fn cause(&mut self, status: ExitStatus) -> String {
        self.killed_because
            .take()
            .unwrap_or_else(|| describe(status))
    }

    /// Kills a process whose heartbeats stopped more than `timeout` ago.
    fn kill_if_hung(&mut self, timeout: Duration) {
        if timeout.is_zero() || self.restart_at.is_some() || self.poll().is_some() {
            return;
        }
        let silent = self.last_beat.elapsed();
        if silent > timeout {
            self.killed_because = Some(format!(
                "hung: no heartbeat for {:.1} s; killed",
                silent.as_secs_f64()
            ));
            self.signal(libc::SIGKILL);
        }
    }

    /// A restart is scheduled and due.
    fn restart_due(&self) -> bool {
        self.restart_at.is_some_and(|t| Instant::now() >= t)
    }

    fn signal(&self, sig: libc::c_int) {
        if self.status.is_none() {
            // SAFETY: plain syscall on our own child's pid.
            unsafe {
                libc::kill(self.child.id() as libc::pid_t, sig);
            }
        }
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("signal {s}"),
        _ => "unknown status".into(),
    }
}

fn start(run_dir: &RunDir, name: &str, role_args: &[String], append: bool) -> Result<Child> {
    // A summary left by an earlier process of the role would pass for this one's.
    let _ = std::fs::remove_file(run_dir.role_summary(name));
    let exe = std::env::current_exe().context("cannot find the armrl executable")?;
    let path = run_dir.log(name);
    let log = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(&path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    // The running binary itself, even once its file is replaced (a rebuild during a long
    // run): every process of a run, restarts too, runs one build and speaks one protocol.
    let this = Path::new("/proc/self/exe");
    let mut cmd = if this.exists() {
        let mut c = Command::new(this);
        c.arg0(&exe);
        c
    } else {
        Command::new(&exe)
    };
    cmd.arg("role")
        .args(role_args)
        .arg("--run-dir")
        .arg(&run_dir.0)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        // Own process group: a Ctrl-C in the terminal reaches only the supervisor, which
        // then stops the roles in order (actors, learner, replay).
        .process_group(0);
    // SAFETY: prctl is async-signal-safe; it makes the child get SIGTERM if the
    // supervisor dies, so no role outlives its run.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    cmd.spawn()
        .with_context(|| format!("cannot start role {name}"))
}

/// Starts role `name` with its fixed `role_args` and, this first time only, `extra`.
fn spawn_with(
    run_dir: &RunDir,
    name: &str,
    role_args: &[String],
    extra: &[String],
    salt: u32,
) -> Result<Role> {
    let all: Vec<String> = role_args.iter().chain(extra).cloned().collect();
    Ok(Role {
        name: name.to_owned(),
        args: role_args.to_vec(),
        child: start(run_dir, name, &all, salt > 0)?,
        status: None,
        incarnation: 0,
        restart_at: None,
        first_episode: 0,
        salt,
        last_beat: Instant::now(),
        killed_because: None,
    })
}

/// Starts the next process of `role`, with `extra` arguments after its fixed ones; its log
/// goes on in the same file, after a line saying why.
fn respawn(run_dir: &RunDir, role: &mut Role, extra: &[String], why: &str) -> Result<()> {
    {
        let mut log = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(run_dir.log(&role.name))?;
        writeln!(
            log,
            "--- armrl: restart {} of {} ({why}) ---",
            role.incarnation + 1,
            role.name
        )?;
    }
    // The dead process's ports still hold places in the services: free them first.
    clean_stale_resources();
    let mut args = role.args.clone();
    args.extend_from_slice(extra);
    role.child = start(run_dir, &role.name, &args, true)?;
    role.status = None;
    role.restart_at = None;
    role.incarnation += 1;
    role.last_beat = Instant::now();
    role.killed_because = None;
    Ok(())
}

/// One death of a role, for `summary.json`.
#[derive(Debug, Clone, Serialize)]
struct Death {
    role: String,
    /// Seconds since the run started.
    at_s: f64,
    cause: String,
    /// Whether it was restarted.
    restarted: bool,
}

/// The supervisor's record of deaths and restarts, printed as they happen.
struct Deaths {
    events: Vec<Death>,
    started: Instant,
    /// Leave a progress line being rewritten in place before printing.
    newline_first: bool,
}

impl Deaths {
    /// `role` ended with `status`: schedules its restart under `policy`, or returns the
    /// failure when its restarts are spent.
    fn on_death(
        &mut self,
        role: &mut Role,
        status: ExitStatus,
        policy: &crate::config::RestartPolicy,
    ) -> Option<String> {
        let cause = role.cause(status);
        let restart = role.incarnation < policy.max_restarts;
        self.events.push(Death {
            role: role.name.clone(),
            at_s: self.started.elapsed().as_secs_f64(),
            cause: cause.clone(),
            restarted: restart,
        });
        let nl = if self.newline_first { "\n" } else { "" };
        if restart {
            let wait = policy.backoff(role.incarnation + 1);
            eprintln!(
                "{nl}armrl: {} died ({cause}); restarting it in {:.1} s (restart {} of {})",
                role.name,
                wait.as_secs_f64(),
                role.incarnation + 1,
                policy.max_restarts
            );
            role.restart_at = Some(Instant::now() + wait);
            None
        } else {
            Some(format!(
                "{} failed ({cause}){}",
                role.name,
                if policy.max_restarts > 0 {
                    format!(" after {} restarts", role.incarnation)
                } else {
                    String::new()
                }
            ))
        }
    }

    fn restarts(&self, role_prefix: &str) -> usize {
        self.events
            .iter()
            .filter(|d| d.restarted && d.role.starts_with(role_prefix))
            .count()
    }
}

/// Waits until `up` says `role` is ready; the failure if it exits first, takes longer than
/// `timeout`, or the run is interrupted meanwhile.
fn wait_until_up(
    role: &mut Role,
    timeout: Duration,
    shutdown: &std::sync::atomic::AtomicBool,
    mut up: impl FnMut() -> bool,
) -> Option<String> {
    let t0 = Instant::now();
    loop {
        if up() {
            return None;
        }
        if let Some(st) = role.poll() {
            return Some(format!(
                "{} exited during start-up ({})",
                role.name,
                describe(st)
            ));
        }
        if t0.elapsed() > timeout || shutdown.load(std::sync::atomic::Ordering::Relaxed) {
            return Some(format!("{} did not come up", role.name));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The newest checkpoint of a run, if any.
fn newest_checkpoint(run_dir: &RunDir) -> Option<PathBuf> {
    armrl_learner::checkpoints(&run_dir.0).pop()
}

/// Removes the shared-memory resources of iceoryx2 nodes whose process is gone.
fn clean_stale_resources() -> usize {
    let mut cleaned = 0;
    let _ = Node::<ipc::Ipc>::list(&ipc::config(), |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    });
    cleaned
}

fn last_lines(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// Stops the given roles: SIGTERM, wait up to `timeout`, then SIGKILL.
fn stop(roles: &mut [&mut Role], timeout: Duration) {
    for r in roles.iter() {
        r.signal(libc::SIGTERM);
    }
    let t0 = Instant::now();
    while roles.iter_mut().any(|r| r.poll().is_none()) {
        if t0.elapsed() > timeout || signals::count() >= 2 {
            for r in roles.iter_mut() {
                if r.poll().is_none() {
                    eprintln!(
                        "armrl: {} did not stop within {:.1?}; killing it",
                        r.name, timeout
                    );
                    r.signal(libc::SIGKILL);
                    let _ = r.child.wait().map(|s| r.status = Some(s));
                }
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[derive(Default)]
struct Progress {
    episodes: Vec<EpisodeStats>,
    learner: Option<LearnerStats>,
    replay: Option<ReplayStatus>,
    /// Policy lag of each episode: learner's version when the episode arrived minus the
    /// version it acted with.
    lags: Vec<u64>,
}

impl Progress {
    fn recent<T>(v: &[T], n: usize) -> &[T] {
        &v[v.len().saturating_sub(n)..]
    }

    fn mean_return(&self, n: usize) -> Option<f64> {
        let r = Self::recent(&self.episodes, n);
        (!r.is_empty())
            .then(|| r.iter().map(|e| f64::from(e.episode_return)).sum::<f64>() / r.len() as f64)
    }

    fn mean_distance(&self, n: usize) -> Option<f64> {
        let r = Self::recent(&self.episodes, n);
        (!r.is_empty())
            .then(|| r.iter().map(|e| f64::from(e.final_distance_m)).sum::<f64>() / r.len() as f64)
    }
}

/// Where a resumed run goes on from, read from its directory.
#[derive(Debug, Default)]
struct Resumed {
    /// Per actor: env steps taken, and the first episode id of its new process.
    actors: Vec<(u64, u64)>,
    /// The learner's newest checkpoint.
    checkpoint: Option<PathBuf>,
    /// The recording's next segment.
    segment: u32,
    /// Wall time of the run before, s.
    wall_s: f64,
    /// Episodes finished before.
    episodes: u64,
    /// Times it was resumed before.
    resumes: u64,
}

/// Per actor id: (newest episode id, its actor_env_steps) in an `episodes.csv`.
fn last_episodes(path: &Path, n_actors: usize) -> Vec<Option<(u64, u64)>> {
    let mut last = vec![None; n_actors];
    let Ok(text) = std::fs::read_to_string(path) else {
        return last;
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let (Some(a), Some(e), Some(steps)) =
        (col("actor_id"), col("episode_id"), col("actor_env_steps"))
    else {
        return last;
    };
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let num = |k: usize| f.get(k).and_then(|v| v.parse::<u64>().ok());
        if let (Some(a), Some(e), Some(steps)) = (num(a), num(e), num(steps))
            && let Some(slot) = last.get_mut(a as usize)
            && slot.is_none_or(|(e0, _)| e >= e0)
        {
            *slot = Some((e, steps));
        }
    }
    last
}

/// Reads what `run_dir` goes on from, refusing a run that is still going or has nothing
/// left to do.
fn resume_state(run_dir: &RunDir, exp: &Experiment) -> Result<Resumed, String> {
    let dir = run_dir.0.display();
    if let Ok(pid) = std::fs::read_to_string(run_dir.0.join("supervisor.pid"))
        && let Ok(pid) = pid.trim().parse::<i32>()
        && pid != std::process::id() as i32
        && std::fs::read(format!("/proc/{pid}/cmdline"))
            .is_ok_and(|c| String::from_utf8_lossy(&c).contains("armrl"))
    {
        return Err(format!(
            "{dir} is still being trained (armrl process {pid})"
        ));
    }
    let previous = std::fs::read_to_string(run_dir.summary())
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let episodes_csv = last_episodes(&run_dir.0.join("episodes.csv"), exp.actors.count);
    let mut r = Resumed {
        checkpoint: newest_checkpoint(run_dir),
        wall_s: previous
            .as_ref()
            .and_then(|s| s["wall_time_s"].as_f64())
            .unwrap_or(0.0),
        episodes: previous
            .as_ref()
            .and_then(|s| s["episodes"].as_u64())
            .unwrap_or(0),
        resumes: run_dir.read().map_or(0, |(_, info)| info.resumes),
        ..Default::default()
    };
    while run_dir.mcap_segment(r.segment).exists() {
        r.segment += 1;
    }
    let mut left = false;
    for (id, last) in episodes_csv.iter().enumerate() {
        // An actor that stopped cleanly reported every step it took, the unfinished
        // episode's too; one that crashed, those of its finished episodes.
        let reported = std::fs::read_to_string(run_dir.role_summary(&format!("actor-{id}")))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["env_steps"].as_u64());
        let steps = reported.unwrap_or(0).max(last.map_or(0, |(_, s)| s));
        let first = last.map_or(0, |(e, _)| e + 2);
        left |= steps < exp.actor_budget(id);
        r.actors.push((steps, first));
    }
    if !left {
        let done: u64 = r.actors.iter().map(|a| a.0).sum();
        return Err(format!(
            "{dir} has taken its whole budget ({done} of total_env_steps {}); --total-env-steps N with a larger N goes on further",
            exp.total_env_steps
        ));
    }
    Ok(r)
}

/// Runs an experiment; returns the exit code of the run.
pub fn train(args: &TrainArgs) -> Result<TrainOutcome> {
    let refused = TrainOutcome {
        code: 2,
        run_dir: None,
    };
    let resume_dir = args.resume.as_ref().map(|d| RunDir(d.clone()));
    if let Some(d) = &resume_dir
        && !(d.config().exists() && d.info().exists())
    {
        eprintln!(
            "armrl: {} is not a run directory (no config.yaml and run.json); --resume takes the directory armrl train created",
            d.0.display()
        );
        return Ok(refused);
    }
    let experiment_path = resume_dir
        .as_ref()
        .map_or(args.experiment.clone(), RunDir::config);
    let mut exp = match Experiment::load(&experiment_path) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("armrl: {e}");
            return Ok(refused);
        }
    };
    exp.seed = args.seed.unwrap_or(exp.seed);
    exp.total_env_steps = args.total_env_steps.unwrap_or(exp.total_env_steps);
    if let Err((key, message)) = exp.validate() {
        eprintln!(
            "armrl: {} (with the command-line overrides): {key}: {message}",
            experiment_path.display()
        );
        return Ok(refused);
    }
    if let Some(w) = exp.env.pusher.warning() {
        eprintln!("armrl: warning: {w}");
    }
    // Build the environment once here: a bad URDF or an unreachable start is reported
    // before any process starts, and the shapes of the run follow from it.
    let spec = match armrl_actor::make_env(&exp.env) {
        Ok(env) => env.spec(),
        Err(e) => {
            eprintln!("armrl: {}: {e}", experiment_path.display());
            return Ok(refused);
        }
    };
    let resumed = match &resume_dir {
        Some(d) => match resume_state(d, &exp) {
            Ok(r) => Some(r),
            Err(e) => {
                eprintln!("armrl: cannot resume: {e}");
                return Ok(refused);
            }
        },
        None => None,
    };
    let shutdown = signals::install();
    let stamp = utc_stamp();
    let run_dir = match resume_dir {
        Some(d) => d,
        None => RunDir::create(&args.runs_dir, &exp, &stamp)?,
    };
    // Marks the run as being trained: `--resume` refuses it while this process lives.
    std::fs::write(
        run_dir.0.join("supervisor.pid"),
        std::process::id().to_string(),
    )?;
    let run_id = format!("{stamp}-{:x}", std::process::id());
    let info = RunInfo {
        run_id: run_id.clone(),
        protocol_version: armrl_proto::PROTOCOL_VERSION,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        frame: [spec.frame.width, spec.frame.height, spec.frame.channels],
        resumes: resumed.as_ref().map_or(0, |r| r.resumes + 1),
    };
    run_dir.write_start(&exp, &info)?;
    let cleaned = clean_stale_resources();
    eprintln!(
        "armrl: run {} in {} ({} actors, {} env steps, obs {} / action {}){}",
        run_id,
        run_dir.0.display(),
        exp.actors.count,
        exp.total_env_steps,
        spec.obs_dim,
        spec.action_dim,
        if cleaned > 0 {
            format!("; removed stale resources of {cleaned} dead processes")
        } else {
            String::new()
        }
    );

    let ctx = crate::rundir::context(&exp, &info);
    let node = ipc::node(&format!("armrl-supervisor-{run_id}"))?;
    let episodes_sub = ipc::episodes_service(&node, &run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("episodes subscriber: {e:?}"))?;
    let learner_sub = ipc::learner_stats_service(&node, &run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("learner-stats subscriber: {e:?}"))?;
    let weights_sub = ipc::weights_service(&node, &run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("weights subscriber: {e:?}"))?;
    let heartbeats_sub = ipc::heartbeats_service(&node, &run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("heartbeats subscriber: {e:?}"))?;
    let status_sub = ipc::replay_status_service(&node, &run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("replay-status subscriber: {e:?}"))?;

    let started = Instant::now();
    // A resumed run's clock goes on from where it stopped.
    let wall0 = resumed.as_ref().map_or(0.0, |r| r.wall_s);
    let wall = || wall0 + started.elapsed().as_secs_f64();
    let mut progress = Progress::default();
    // A resumed run appends to its CSVs.
    let csv = |name: &str, header: &str| -> Result<BufWriter<File>> {
        let path = run_dir.0.join(name);
        let append = resumed.is_some() && path.exists();
        let mut f = BufWriter::new(
            std::fs::OpenOptions::new()
                .create(true)
                .write(true)
                .append(append)
                .truncate(!append)
                .open(&path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        );
        if !append {
            writeln!(f, "{header}")?;
        }
        Ok(f)
    };
    let mut episodes_csv = csv(
        "episodes.csv",
        "wall_time_s,actor_id,episode_id,actor_env_steps,length,return,final_distance_m,weights_version,random_steps,policy_lag,cycle_time_mean_us,cycle_time_max_us,box_exits,joint_limit_steps",
    )?;
    // The learner's scalars under its algorithm's names (see `LearnerStats::algorithm`).
    let mut learner_csv = csv(
        "learner.csv",
        match exp.learner.algorithm {
            armrl_proto::Algorithm::Sac => {
                "wall_time_s,updates,samples_total,weights_version,critic_loss,actor_loss,alpha_loss,alpha,q_mean,log_pi_mean,updates_per_s"
            }
            armrl_proto::Algorithm::Ppo => {
                "wall_time_s,updates,samples_total,weights_version,value_loss,l_clip,kl,entropy,v_mean,behaviour_gap,updates_per_s"
            }
        },
    )?;
    // Resumed: every role goes on from what the run left (replay's snapshot, the newest
    // checkpoint, each actor's steps), under a salt so that it draws other noise.
    let salt = resumed
        .as_ref()
        .map_or(0, |r| 1000 * (r.resumes as u32 + 1));
    let extra_of = |args: &[&str]| -> Vec<String> {
        if resumed.is_some() {
            args.iter().map(|a| a.to_string()).collect()
        } else {
            Vec::new()
        }
    };

    let mut replay = spawn_with(
        &run_dir,
        "replay",
        &["replay".into()],
        &extra_of(&["--restore", "--incarnation", &salt.to_string()]),
        salt,
    )?;
    // Replay first, and up, before anyone sends to it.
    let start_timeout = Duration::from_secs_f64(exp.supervisor.start_timeout_s);
    let mut failure = wait_until_up(&mut replay, start_timeout, shutdown, || {
        match status_sub.receive() {
            Ok(Some(s)) => {
                progress.replay = Some(*s);
                true
            }
            _ => false,
        }
    });
    // The recorder next, subscribed before any actor sends it a frame (iceoryx2 delivers
    // nothing to a subscriber that connects later).
    let mut recorder = None;
    if failure.is_none() && exp.record.enabled {
        let segment = resumed.as_ref().map_or(0, |r| r.segment);
        let r = recorder.insert(spawn_with(
            &run_dir,
            "recorder",
            &["recorder".into()],
            &extra_of(&["--segment", &segment.to_string()]),
            segment,
        )?);
        let frames = ipc::frames_service(&node, &run_id, &ctx.shape)?;
        failure = wait_until_up(r, start_timeout, shutdown, || {
            frames.dynamic_config().number_of_subscribers() > 0
        });
    }
    let mut learner = None;
    let mut actors = Vec::new();
    if failure.is_none() {
        let mut learner_extra = extra_of(&["--incarnation", &salt.to_string()]);
        if let Some(c) = resumed.as_ref().and_then(|r| r.checkpoint.as_ref()) {
            learner_extra.extend(["--resume-from".to_string(), c.display().to_string()]);
        }
        learner = Some(spawn_with(
            &run_dir,
            "learner",
            &["learner".into()],
            &learner_extra,
            salt,
        )?);
        for id in 0..exp.actors.count {
            let (steps, first) = resumed.as_ref().map_or((0, 0), |r| r.actors[id]);
            let mut a = spawn_with(
                &run_dir,
                &format!("actor-{id}"),
                &["actor".into(), "--id".into(), id.to_string()],
                &extra_of(&[
                    "--incarnation",
                    &salt.to_string(),
                    "--env-steps-done",
                    &steps.to_string(),
                    "--first-episode",
                    &first.to_string(),
                ]),
                salt,
            )?;
            a.first_episode = first;
            actors.push(a);
        }
    }

    let tty = std::io::stderr().is_terminal();
    let mut recorder_failure: Option<String> = None;
    let mut deaths = Deaths {
        events: Vec::new(),
        started,
        newline_first: false,
    };
    // Each actor's newest finished episode: (id, its env steps so far); and its env steps
    // before this session (a resumed run's).
    let mut last_episode: Vec<Option<(u64, u64)>> = vec![None; exp.actors.count];
    let steps_before: Vec<u64> = (0..exp.actors.count)
        .map(|i| resumed.as_ref().map_or(0, |r| r.actors[i].0))
        .collect();
    // The newest weights version published: a restarted learner goes on above it.
    let mut newest_weights = 0u64;
    let interval = Duration::from_secs_f64(exp.supervisor.progress_interval_s);
    let mut last_print = Instant::now();
    let mut last_inserts = (Instant::now(), 0u64);
    let mut status = RunStatus::Completed;
    while failure.is_none() {
        while let Ok(Some(e)) = episodes_sub.receive() {
            let e = *e;
            let learner_version = progress.learner.map_or(0, |l| l.weights_version);
            let lag = learner_version.saturating_sub(u64::from(e.weights_version));
            writeln!(
                episodes_csv,
                "{:.3},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                wall(),
                e.actor_id,
                e.episode_id,
                e.actor_steps_total,
                e.length,
                e.episode_return,
                e.final_distance_m,
                e.weights_version,
                e.random_steps,
                lag,
                e.cycle_time_mean_us,
                e.cycle_time_max_us,
                e.box_exits,
                e.joint_limit_steps
            )?;
            progress.lags.push(lag);
            if let Some(slot) = last_episode.get_mut(e.actor_id as usize) {
                *slot = Some((e.episode_id, e.actor_steps_total));
            }
            progress.episodes.push(e);
        }
        while let Ok(Some(l)) = learner_sub.receive() {
            let l = *l;
            writeln!(
                learner_csv,
                "{:.3},{},{},{},{},{},{},{},{},{},{}",
                wall(),
                l.updates,
                l.samples_total,
                l.weights_version,
                l.critic_loss,
                l.actor_loss,
                l.alpha_loss,
                l.alpha,
                l.q_mean,
                l.log_pi_mean,
                l.updates_per_s
            )?;
            progress.learner = Some(l);
        }
        while let Ok(Some(s)) = status_sub.receive() {
            progress.replay = Some(*s);
        }

        while let Ok(Some(w)) = weights_sub.receive() {
            newest_weights = newest_weights.max(w.user_header().version);
        }
        // Heartbeats: each from the process a role runs now (a beat of a dead predecessor
        // still in the queue must not keep its successor alive).
        while let Ok(Some(b)) = heartbeats_sub.receive() {
            let role = match b.kind {
                role_kind::REPLAY => Some(&mut replay),
                role_kind::LEARNER => learner.as_mut(),
                role_kind::RECORDER => recorder.as_mut(),
                role_kind::ACTOR => actors.get_mut(b.id as usize),
                _ => None,
            };
            if let Some(r) = role
                && r.child.id() == b.pid
            {
                r.last_beat = Instant::now();
            }
        }
        let hang = Duration::from_secs_f64(exp.supervisor.heartbeat_timeout_s);
        for r in actors.iter_mut().chain(
            [Some(&mut replay), learner.as_mut(), recorder.as_mut()]
                .into_iter()
                .flatten(),
        ) {
            r.kill_if_hung(hang);
        }

        // Children: an actor may finish; a role that dies is restarted under its policy,
        // and fails the run once its restarts are spent (the recorder only ends the
        // recording).
        deaths.newline_first = tty && !args.quiet;
        let policy = &exp.supervisor.restart;
        for (id, a) in actors.iter_mut().enumerate() {
            if let Some(st) = a.newly_dead()
                && let Some(f) = deaths.on_death(a, st, &policy.actor)
            {
                failure = Some(f);
            }
            if a.restart_due() {
                // It goes on after the episodes it finished; ids stay unique.
                let (steps_done, first) = match last_episode[id] {
                    Some((e, steps)) => (steps, (e + 1).max(a.first_episode) + 1),
                    None => (steps_before[id], a.first_episode + 1),
                };
                let extra = [
                    "--incarnation".to_string(),
                    (a.salt + a.incarnation + 1).to_string(),
                    "--env-steps-done".into(),
                    steps_done.to_string(),
                    "--first-episode".into(),
                    first.to_string(),
                ];
                respawn(&run_dir, a, &extra, "it died")?;
                a.first_episode = first;
            }
        }
        if let Some(l) = learner.as_mut() {
            if let Some(st) = l.newly_dead()
                && let Some(f) = deaths.on_death(l, st, &policy.learner)
            {
                failure = Some(f);
            }
            if l.restart_due() {
                let mut extra = vec![
                    "--incarnation".to_string(),
                    (l.salt + l.incarnation + 1).to_string(),
                    "--weights-version-floor".into(),
                    newest_weights.to_string(),
                ];
                if let Some(c) = newest_checkpoint(&run_dir) {
                    extra.push("--resume-from".into());
                    extra.push(c.display().to_string());
                }
                respawn(&run_dir, l, &extra, "it died")?;
            }
        }
        if let Some(st) = replay.newly_dead()
            && let Some(f) = deaths.on_death(&mut replay, st, &policy.replay)
        {
            failure = Some(f);
        }
        if replay.restart_due() {
            let extra = [
                "--restore".to_string(),
                "--incarnation".into(),
                (replay.salt + replay.incarnation + 1).to_string(),
            ];
            respawn(&run_dir, &mut replay, &extra, "it died; from its snapshot")?;
        }
        // Replay ending well while the run goes on is a failure too.
        if replay.restart_at.is_none()
            && let Some(st) = replay.poll()
            && st.success()
        {
            failure = Some("replay exited while the run was going (exit code 0)".into());
        }
        if let Some(r) = recorder.as_mut()
            && recorder_failure.is_none()
        {
            if let Some(st) = r.newly_dead()
                && let Some(why) = deaths.on_death(r, st, &policy.recorder)
            {
                eprintln!(
                    "{}armrl: warning: {why}; training goes on without a recording (see {})",
                    if tty && !args.quiet { "\n" } else { "" },
                    run_dir.log("recorder").display()
                );
                recorder_failure = Some(why);
            }
            if r.restart_due() {
                let extra = [
                    "--segment".to_string(),
                    (r.salt + r.incarnation + 1).to_string(),
                ];
                respawn(&run_dir, r, &extra, "it died; a new segment")?;
            }
        }
        if failure.is_some() {
            break;
        }
        if actors.iter_mut().all(Role::finished) {
            break;
        }
        if shutdown.load(std::sync::atomic::Ordering::Relaxed) {
            status = RunStatus::Interrupted;
            eprintln!("\narmrl: stopping (a second Ctrl-C kills every role at once)");
            break;
        }

        if last_print.elapsed() >= interval {
            let inserts = progress.replay.map_or(0, |s| s.inserts_total);
            // A replay restored from a snapshot may report fewer inserts than before.
            let steps_per_s = inserts.saturating_sub(last_inserts.1) as f64
                / last_inserts.0.elapsed().as_secs_f64().max(1e-9);
            last_inserts = (Instant::now(), inserts);
            let recent_lags = Progress::recent(&progress.lags, 20);
            let lag = if recent_lags.is_empty() {
                "-".to_string()
            } else {
                let (mn, mx) = (
                    recent_lags.iter().min().unwrap_or(&0),
                    recent_lags.iter().max().unwrap_or(&0),
                );
                let mean = recent_lags.iter().sum::<u64>() as f64 / recent_lags.len() as f64;
                format!("{mn}/{mean:.1}/{mx}")
            };
            let line = format!(
                "[{:>6.0}s] steps {:>9} ({:>6.0}/s) | updates {:>8} ({:>5.1}/s) | episodes {:>5} return {} dist {} | replay {:>8} | weights v{} lag {}",
                started.elapsed().as_secs_f64(),
                inserts,
                steps_per_s,
                progress.learner.map_or(0, |l| l.updates),
                progress.learner.map_or(0.0, |l| l.updates_per_s),
                progress.episodes.len(),
                progress
                    .mean_return(20)
                    .map_or("-".into(), |r| format!("{r:>8.1}")),
                progress
                    .mean_distance(20)
                    .map_or("-".into(), |d| format!("{:>5.1} cm", d * 100.0)),
                progress.replay.map_or(0, |s| s.size),
                progress.learner.map_or(0, |l| l.weights_version),
                lag,
            );
            match (args.quiet, tty) {
                (true, _) => {}
                (false, true) => eprint!("\r\x1b[2K{line}"),
                (false, false) => eprintln!("{line}"),
            }
            episodes_csv.flush()?;
            learner_csv.flush()?;
            last_print = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if tty && !args.quiet {
        eprintln!();
    }

    // Stop in dependency order: actors (nothing more to insert), then the learner (final
    // checkpoint), then replay (which drains what is left and writes its snapshot). Every
    // role is gone within supervisor.stop_timeout_s in all (a stage always gets half a
    // second): what has not stopped by then is killed, and a resumed run goes on from the
    // newest snapshot and checkpoint instead.
    let deadline = Instant::now() + Duration::from_secs_f64(exp.supervisor.stop_timeout_s);
    let left = || {
        deadline
            .saturating_duration_since(Instant::now())
            .max(Duration::from_millis(500))
    };
    let mut actor_refs: Vec<&mut Role> = actors.iter_mut().collect();
    stop(&mut actor_refs, left());
    if let Some(l) = learner.as_mut() {
        stop(&mut [l], left());
    }
    stop(&mut [&mut replay], left());
    // The recorder last: it writes what the others sent up to their end.
    if let Some(r) = recorder.as_mut() {
        stop(&mut [r], left());
    }
    episodes_csv.flush()?;
    learner_csv.flush()?;

    // Every role that ended badly is a failure, even during the stop (a death already
    // handled, waiting for its restart, is not).
    let mut all: Vec<&mut Role> = actors.iter_mut().collect();
    all.extend(learner.as_mut());
    all.push(&mut replay);
    for r in all {
        if let Some(st) = r.newly_dead()
            && failure.is_none()
            && !(status == RunStatus::Interrupted && st.code().is_none())
        {
            let cause = r.cause(st);
            failure = Some(format!("{} failed ({cause})", r.name));
        }
    }
    if failure.is_some() {
        status = RunStatus::Failed;
    }
    if recorder_failure.is_none()
        && let Some(st) = recorder.as_mut().and_then(Role::newly_dead)
    {
        let why = format!("recorder failed ({})", describe(st));
        eprintln!(
            "armrl: warning: {why}; see {}",
            run_dir.log("recorder").display()
        );
        recorder_failure = Some(why);
    }

    let read_role = |name: &str| -> serde_json::Value {
        std::fs::read_to_string(run_dir.role_summary(name))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(serde_json::Value::Null)
    };
    // An actor whose process had died, its restart not yet due, when the run stopped has
    // no summary: what the supervisor knows of it stands in.
    let actor_summaries: Vec<serde_json::Value> = (0..exp.actors.count)
        .map(|i| match read_role(&format!("actor-{i}")) {
            serde_json::Value::Null => serde_json::json!({
                "actor_id": i,
                "env_steps": last_episode[i].map_or(steps_before[i], |(_, steps)| steps),
                "note": "no summary: the process had died and was waiting for its restart when the run stopped; env_steps is that of its last finished episode",
            }),
            v => v,
        })
        .collect();
    let sum_field = |field: &str| -> u64 {
        actor_summaries
            .iter()
            .filter_map(|a| a.get(field).and_then(|v| v.as_u64()))
            .sum()
    };
    let wall = wall();
    let env_steps = sum_field("env_steps");
    let _ = std::fs::remove_file(run_dir.0.join("supervisor.pid"));
    let learner_summary = read_role("learner");
    let summary = serde_json::json!({
        "experiment": exp.experiment,
        "run_id": run_id,
        "run_dir": run_dir.0,
        "status": status,
        "failure": failure,
        "wall_time_s": wall,
        "env_steps": env_steps,
        "env_steps_per_s": env_steps as f64 / wall.max(1e-9),
        "steps_sent": sum_field("steps_sent"),
        "steps_acknowledged": sum_field("steps_acknowledged"),
        "episodes": progress.episodes.len() as u64 + resumed.as_ref().map_or(0, |r| r.episodes),
        "resumes": info.resumes,
        "mean_return_last_20": progress.mean_return(20),
        "mean_final_distance_m_last_20": progress.mean_distance(20),
        "policy_lag_max": progress.lags.iter().max(),
        "updates": learner_summary.get("updates"),
        "updates_per_s": learner_summary.get("updates_per_s"),
        "learner": learner_summary,
        "replay": read_role("replay"),
        "recorder": read_role("recorder"),
        "recorder_failure": recorder_failure,
        "recording": (0..)
            .map(|k| run_dir.mcap_segment(k))
            .take_while(|p| p.exists())
            .collect::<Vec<_>>(),
        "restarts": {
            "actors": deaths.restarts("actor-"),
            "learner": deaths.restarts("learner"),
            "replay": deaths.restarts("replay"),
            "recorder": deaths.restarts("recorder"),
        },
        "deaths": deaths.events,
        "actors": actor_summaries,
    });
    write_json(&run_dir.summary(), &summary)?;

    match (&failure, status) {
        (Some(why), _) => {
            eprintln!("armrl: run failed: {why}");
            // Point at the log of the role that failed.
            if let Some(name) = why.split_whitespace().next() {
                let log = run_dir.log(name);
                if log.exists() {
                    eprintln!(
                        "armrl: last lines of {}:\n{}",
                        log.display(),
                        last_lines(&log, 15)
                    );
                }
            }
            eprintln!("armrl: summary in {}", run_dir.summary().display());
            Ok(TrainOutcome {
                code: 1,
                run_dir: Some(run_dir.0),
            })
        }
        (None, RunStatus::Interrupted) => {
            eprintln!(
                "armrl: interrupted; summary in {}",
                run_dir.summary().display()
            );
            Ok(TrainOutcome {
                code: 130,
                run_dir: Some(run_dir.0),
            })
        }
        (None, _) => {
            eprintln!(
                "armrl: done: {} env steps in {:.0} s ({:.0}/s), {} updates; summary in {}",
                env_steps,
                wall,
                env_steps as f64 / wall.max(1e-9),
                learner_summary
                    .get("updates")
                    .and_then(|u| u.as_u64())
                    .unwrap_or(0),
                run_dir.summary().display()
            );
            Ok(TrainOutcome {
                code: 0,
                run_dir: Some(run_dir.0),
            })
        }
    }
}
