//! `armrl train`: creates the run directory, cleans stale shared memory of dead processes,
//! starts replay, the recorder, learner and the actors as child processes (this binary
//! re-executed with a role subcommand), shows live progress, restarts roles that die, stops
//! everything cleanly at the step budget or on a shutdown request, and writes
//! `summary.json`.
//!
//! [`train`] reads the command line's request into a [`Plan`] (refusing bad input before
//! anything starts) and hands it to [`run`] with the SIGINT/SIGTERM flag; `run` prepares
//! the run directory, starts the roles, supervises them in one loop where each kind of
//! role ([`process::Kind`]) supplies only what differs (its restart arguments, what its
//! death costs), stops them in order and writes the summary.

mod join;
mod process;
mod remote;
mod resume;
mod topics;

pub use join::{JoinArgs, join};

use crate::config::Experiment;
use crate::rundir::{RunDir, RunInfo, utc_stamp, write_json};

use anyhow::Result;
use armrl_proto::{EnvSpec, ipc};
use armrl_run::records::{self, Restarts, RunStatus, Summary, WriteFailures};
use iceoryx2::service::port_factory::PortFactory as _;
use process::{Deaths, Kind, Role, Verdict, clean_stale_resources};
use resume::Resumed;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use topics::{Rate, Tally, Topics};

/// What `armrl train` was asked.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Experiment file (YAML), e.g. deploy/experiments/pusher-cube-jointvel.yaml.
    #[arg(required_unless_present = "resume")]
    pub experiment: Option<PathBuf>,
    /// Go on with a stopped or crashed run: RUN_DIR's experiment, replay's snapshot,
    /// the learner's newest checkpoint and each actor's steps; the run directory's CSVs,
    /// logs and summary go on too. With --total-env-steps, a finished run goes further.
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["experiment", "seed"])]
    pub resume: Option<PathBuf>,
    /// Where run directories are created: <RUNS_DIR>/<experiment>/<timestamp>/.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Replace the experiment's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Replace the experiment's total_env_steps.
    #[arg(long)]
    pub total_env_steps: Option<u64>,
    /// Replace the experiment's actors.count: actor processes on this host (0 with
    /// --listen: every actor joins from other hosts).
    #[arg(long, value_name = "N", conflicts_with = "resume")]
    pub actors: Option<usize>,
    /// No progress lines: only the run's start, its end and errors. (On a terminal
    /// progress is one line rewritten in place; otherwise a plain line per interval.)
    #[arg(long, short)]
    pub quiet: bool,
    /// When the run completes, evaluate its final policy on this many fresh episodes,
    /// as `armrl eval RUN_DIR --episodes N` does (report and MCAP in the run
    /// directory); 0 skips it.
    #[arg(long, default_value_t = 50, value_name = "N")]
    pub eval_episodes: u64,
    /// Serve the run to actor hosts (`armrl join`) on this Zenoh endpoint: quic/HOST:PORT
    /// (TLS 1.3, with --certs) or tcp/HOST:PORT (plaintext), e.g. quic/0.0.0.0:7447; needs
    /// --secret-file. The step budget then counts every host's steps, and `actors.count`
    /// may be 0. Without it nothing listens.
    #[arg(long, value_name = "quic/HOST:PORT", requires = "secret_file")]
    pub listen: Option<armrl_gateway::Endpoint>,
    /// With --listen: the credentials actor hosts must present, one `user:password` line
    /// (password of 8 characters or more), readable by its owner only (chmod 600).
    #[arg(long, value_name = "FILE", requires = "listen")]
    pub secret_file: Option<PathBuf>,
    /// With a quic/ --listen: the directory `armrl certs new` wrote (its ca.pem,
    /// learner.pem and learner.key): only hosts with a certificate of the same authority
    /// may connect.
    #[arg(long, value_name = "DIR", requires = "listen")]
    pub certs: Option<PathBuf>,
    /// With a tcp/ --listen on an address other than loopback: serve the run in plaintext
    /// anyway (a network you trust); a warning says so on both hosts.
    #[arg(long, requires = "listen")]
    pub insecure_plaintext: bool,
    /// Serve the run live over the Foxglove WebSocket protocol, the channels of run.mcap
    /// as they are written: in Foxglove or Lichtblick, Open connection → Foxglove
    /// WebSocket → ws://ADDR, then load deploy/foxglove/armrl.json. ADDR: HOST:PORT or a
    /// port; without one 127.0.0.1:8765 (this machine only). An address other machines can
    /// reach prints a warning: the protocol has no authentication.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live: Option<String>,
}

impl TrainArgs {
    /// A new run of the experiment file `experiment` under `runs_dir`, as the file says.
    pub fn new(experiment: PathBuf, runs_dir: PathBuf) -> Self {
        Self {
            experiment: Some(experiment),
            resume: None,
            runs_dir,
            seed: None,
            total_env_steps: None,
            actors: None,
            quiet: false,
            eval_episodes: 0,
            listen: None,
            secret_file: None,
            certs: None,
            insecure_plaintext: false,
            live: None,
        }
    }

    /// Where to serve the run to actor hosts, and the credentials' file.
    fn listen(&self) -> Option<(&armrl_gateway::Endpoint, &PathBuf)> {
        self.listen.as_ref().zip(self.secret_file.as_ref())
    }
}

/// How `train` ended: the exit code and the run directory, once one was created.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// 0 completed, 1 failed, 2 refused input, 130 interrupted.
    pub code: i32,
    /// The run directory.
    pub run_dir: Option<PathBuf>,
}

/// What stops a run early: `stop` asks for a clean stop (the first Ctrl-C), `force` for
/// killing whatever has not stopped yet (the second).
#[derive(Debug, Clone, Copy)]
pub struct Shutdown<'a> {
    /// Stop cleanly.
    pub stop: &'a AtomicBool,
    /// Stop now.
    pub force: &'a AtomicBool,
}

impl Shutdown<'static> {
    /// Installs the SIGINT/SIGTERM handler: stop cleanly on the first signal, kill what is
    /// left on the second.
    pub fn on_signals() -> Self {
        Self {
            stop: crate::signals::install(),
            force: crate::signals::force(),
        }
    }
}

impl Shutdown<'_> {
    fn requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn forced(&self) -> bool {
        self.force.load(Ordering::Relaxed)
    }
}

/// A run, checked and ready to start: the experiment with the command line's overrides,
/// the environment's shapes, and for a resumed run where it goes on from.
pub struct Plan {
    exp: Experiment,
    spec: EnvSpec,
    /// A new run's parent directory, or the resumed run's own directory.
    dir: RunPlace,
    quiet: bool,
    listen: Option<Listen>,
    /// Where the recorder serves the live view (`--live`), checked free.
    live: Option<std::net::SocketAddr>,
}

/// `--live ADDR` checked before any role starts: an address, one this host can serve on
/// now, and a recording to serve (`record.enabled`); the warning for an address others
/// can reach is printed.
pub fn check_live(
    live: Option<&str>,
    recording: bool,
    file: &Path,
) -> Result<Option<std::net::SocketAddr>, String> {
    let Some(live) = live else {
        return Ok(None);
    };
    let addr = armrl_recorder::live::parse_address(live).map_err(|e| format!("{e:#}"))?;
    if !recording {
        return Err(format!(
            "--live serves the run's recording, and {} turns it off (record.enabled: false)",
            file.display()
        ));
    }
    // Bound and let go: the recorder binds it again (SO_REUSEADDR) when it starts.
    drop(armrl_recorder::live::bind(addr).map_err(|e| format!("{e:#}"))?);
    if let Some(w) = armrl_recorder::live::exposure_warning(&addr) {
        armrl_proto::log_line!("{w}");
    }
    Ok(Some(addr))
}

/// Where and how the run is served to actor hosts: the endpoint, the credentials hosts
/// present, and on a QUIC endpoint the learner host's certificates.
pub(super) struct Listen {
    pub(super) endpoint: armrl_gateway::Endpoint,
    pub(super) secret: armrl_gateway::Secret,
    pub(super) tls: Option<armrl_gateway::Credentials>,
}

enum RunPlace {
    New(PathBuf),
    Resumed(RunDir, Resumed),
}

/// Runs an experiment; returns the exit code of the run (2 and no run directory for
/// refused input, which is printed).
pub fn train(args: &TrainArgs) -> Result<TrainOutcome> {
    match Plan::new(args) {
        Ok(plan) => run(plan, Shutdown::on_signals()),
        Err(refusal) => {
            armrl_proto::log_line!("armrl: {refusal}");
            Ok(TrainOutcome {
                code: 2,
                run_dir: None,
            })
        }
    }
}

impl Plan {
    /// Reads and checks what `args` ask for; the refusal, to print, if anything is wrong.
    pub fn new(args: &TrainArgs) -> Result<Self, String> {
        let resume_dir = args.resume.as_ref().map(|d| RunDir::new(d.clone()));
        if let Some(d) = &resume_dir
            && !(d.config().exists() && d.info().exists())
        {
            return Err(format!(
                "{} is not a run directory (no config.yaml and run.json); --resume takes the directory armrl train created",
                d.path().display()
            ));
        }
        let path = resume_dir
            .as_ref()
            .map_or(args.experiment.clone().unwrap_or_default(), RunDir::config);
        let mut exp = Experiment::load(&path).map_err(|e| e.to_string())?;
        exp.seed = args.seed.unwrap_or(exp.seed);
        exp.total_env_steps = args.total_env_steps.unwrap_or(exp.total_env_steps);
        exp.actors.count = args.actors.unwrap_or(exp.actors.count);
        exp.validate().map_err(|(key, message)| {
            format!(
                "{} (with the command-line overrides): {key}: {message}",
                path.display()
            )
        })?;
        if exp.actors.count == 0 && args.listen().is_none() {
            return Err(format!(
                "{}: actors.count: 0 runs no actor on this host, and without --listen none can join from another: give it 1 or more, or serve the run to actor hosts (armrl train … --listen tcp/0.0.0.0:7447 --secret-file FILE)",
                path.display()
            ));
        }
        if let Some(w) = exp.env.pusher.warning() {
            armrl_proto::log_line!("armrl: warning: {w}");
        }
        // Build the environment once here: a bad URDF or an unreachable start is reported
        // before any process starts, and the shapes of the run follow from it.
        let spec = armrl_run::acting::env_spec(&exp.env)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        let listen = match args.listen() {
            Some((endpoint, file)) => {
                use armrl_gateway::Scheme;
                if let Some(why) = endpoint.plaintext_refusal(args.insecure_plaintext)? {
                    return Err(format!("--listen {why}"));
                }
                if let Some(w) = endpoint.plaintext_warning() {
                    armrl_proto::log_line!("armrl: {w}");
                }
                let tls = match (endpoint.scheme(), &args.certs) {
                    (Scheme::Quic, Some(dir)) => Some(
                        armrl_gateway::Credentials::learner_in(dir).map_err(|e| e.to_string())?,
                    ),
                    (Scheme::Quic, None) => {
                        return Err(format!(
                            "--listen {endpoint} needs the run's certificates: make them with `armrl certs new DIR --name HOST` (HOST: the name or address actor hosts reach this host by) and give --certs DIR"
                        ));
                    }
                    (Scheme::Tcp, Some(_)) => {
                        return Err(format!(
                            "--certs is for quic/ endpoints; --listen {endpoint} is plaintext TCP"
                        ));
                    }
                    (Scheme::Tcp, None) => None,
                };
                Some(Listen {
                    endpoint: endpoint.clone(),
                    secret: armrl_gateway::Secret::read(file).map_err(|e| e.to_string())?,
                    tls,
                })
            }
            None => None,
        };
        let live = check_live(args.live.as_deref(), exp.record.enabled, &path)?;
        let dir = match resume_dir {
            Some(d) => {
                let r =
                    resume::resume_state(&d, &exp).map_err(|e| format!("cannot resume: {e}"))?;
                RunPlace::Resumed(d, r)
            }
            None => RunPlace::New(args.runs_dir.clone()),
        };
        Ok(Self {
            exp,
            spec,
            dir,
            quiet: args.quiet,
            listen,
            live,
        })
    }
}

/// Runs `plan` until its actors finish their budget, a role fails, or `shutdown` asks.
pub fn run(plan: Plan, shutdown: Shutdown) -> Result<TrainOutcome> {
    let Plan {
        exp,
        spec,
        dir,
        quiet,
        listen,
        live,
    } = plan;
    let stamp = utc_stamp();
    let (run_dir, resumed) = match dir {
        RunPlace::New(runs_dir) => (RunDir::create(&runs_dir, &exp, &stamp)?, None),
        RunPlace::Resumed(d, r) => (d, Some(r)),
    };
    let mut run = Run::open(&exp, &spec, run_dir, &stamp, resumed, listen.is_some())?;
    run.live = live;
    if let Some(addr) = live {
        armrl_proto::log_line!(
            "armrl: live view on ws://{addr} (Foxglove: Open connection → Foxglove WebSocket; layout deploy/foxglove/armrl.json)"
        );
    }
    let started = Instant::now();
    let mut tally = Tally::new();
    tally.steps_before = (0..armrl_proto::MAX_ACTORS)
        .map(|i| run.steps_before(i))
        .collect();
    let mut topics = Topics::open(
        &run.node,
        &run.info.run_id,
        &run.ctx.shape,
        run.dir.path(),
        exp.learner.algorithm,
        run.resumed.is_some(),
        exp.record.tensorboard,
    )?;
    let mut sup = Supervision {
        roles: Vec::new(),
        deaths: Deaths::new(started),
        failure: None,
        recorder_failure: None,
        status: RunStatus::Completed,
        progress_lines: !quiet,
        tty: std::io::stderr().is_terminal(),
        serving: None,
    };
    sup.failure = start_roles(&exp, &run, &mut sup.roles, &topics, &mut tally, shutdown)?;
    if sup.failure.is_none()
        && let Some(listen) = &listen
    {
        match remote::Serving::start(listen, &exp, &run) {
            Ok(s) => sup.serving = Some(s),
            Err(why) => sup.failure = Some(why),
        }
    }
    if sup.failure.is_none() {
        sup.supervise(&exp, &run, &mut topics, &mut tally, shutdown, started)?;
    }
    sup.stop(&exp, shutdown, &mut topics, &mut tally, run.wall(started))?;
    topics.flush(false);
    sup.verdict(&run.dir);
    let mut summary = summary(&exp, &run, &sup, &tally, &topics, started);
    summary.actor_hosts = sup.serving.take().map(remote::Serving::close);
    if let Some(hosts) = &mut summary.actor_hosts {
        remote::count_inserted(hosts, &summary.replay);
    }
    let written = write_json(&run.dir.summary(), &summary);
    if let Err(e) = &written {
        // A full disk to the end: the summary goes to the terminal instead.
        armrl_proto::log_line!(
            "armrl: {e:#}; the summary:\n{}",
            serde_json::to_string_pretty(&summary).unwrap_or_default()
        );
        summary.failure.get_or_insert_with(|| format!("{e:#}"));
    }
    let _ = std::fs::remove_file(run.dir.path().join("supervisor.pid"));
    Ok(report(&run.dir, &summary, written.is_ok()))
}

/// A run's directory, identity and shared-memory node, once it is under way.
struct Run {
    dir: RunDir,
    info: RunInfo,
    ctx: armrl_proto::RunContext,
    node: iceoryx2::node::Node<ipc::Ipc>,
    resumed: Option<Resumed>,
    /// Where the recorder serves the live view.
    live: Option<std::net::SocketAddr>,
}

impl Run {
    /// Marks `dir` as being trained, writes its resolved experiment and `run.json`, and
    /// clears the shared memory dead processes left.
    fn open(
        exp: &Experiment,
        spec: &EnvSpec,
        dir: RunDir,
        stamp: &str,
        resumed: Option<Resumed>,
        shared_budget: bool,
    ) -> Result<Self> {
        // `--resume` refuses the run while this process lives.
        std::fs::write(
            dir.path().join("supervisor.pid"),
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
            shared_budget,
        };
        dir.write_start(exp, &info)?;
        let cleaned = clean_stale_resources();
        armrl_proto::log_line!(
            "armrl: run {} in {} ({} actors, {} env steps, obs {} / action {}){}",
            run_id,
            dir.path().display(),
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
        let ctx = crate::rundir::context(exp, &info);
        let node = ipc::node(&format!("armrl-supervisor-{run_id}"))?;
        Ok(Self {
            dir,
            info,
            ctx,
            node,
            resumed,
            live: None,
        })
    }

    /// The recorder's `--live ADDR`, if the run is served live.
    fn live_args(&self) -> Vec<String> {
        self.live
            .map(|a| vec!["--live".to_string(), a.to_string()])
            .unwrap_or_default()
    }

    /// Wall-clock seconds of the run: a resumed run's clock goes on from where it stopped.
    fn wall(&self, started: Instant) -> f64 {
        self.resumed.as_ref().map_or(0.0, |r| r.wall_s) + started.elapsed().as_secs_f64()
    }

    /// Each actor's env steps before this session (a resumed run's).
    fn steps_before(&self, id: usize) -> u64 {
        self.resumed
            .as_ref()
            .and_then(|r| r.actors.get(id))
            .map_or(0, |a| a.0)
    }

    /// The number this session's first processes are given (see [`Role::number_base`]).
    fn number_base(&self) -> u32 {
        self.resumed.as_ref().map_or(0, Resumed::number_base)
    }
}

/// The first process of each role, in order: replay (up before anyone sends to it), the
/// recorder (subscribed before any actor sends it a frame: iceoryx2 delivers nothing to a
/// subscriber that connects later), the learner and the actors. A resumed run's go on from
/// what it left (replay's snapshot, the newest checkpoint, each actor's steps, the next
/// recording segment). Returns why the start failed, if it did.
fn start_roles(
    exp: &Experiment,
    run: &Run,
    roles: &mut Vec<Role>,
    topics: &Topics,
    tally: &mut Tally,
    shutdown: Shutdown,
) -> Result<Option<String>> {
    let base = run.number_base();
    let resumed = run.resumed.as_ref();
    let on_resume = |args: &[String]| -> Vec<String> {
        if resumed.is_some() {
            args.to_vec()
        } else {
            Vec::new()
        }
    };
    let incarnation = ["--incarnation".to_string(), base.to_string()];
    let timeout = Duration::from_secs_f64(exp.supervisor.start_timeout_s);
    let stop = || shutdown.requested();

    let replay_args = on_resume(&[&["--restore".to_string()][..], &incarnation[..]].concat());
    let replay = push(
        roles,
        Role::spawn(&run.dir, Kind::Replay, &replay_args, base)?,
    );
    if let Some(why) = replay.wait_until_up(timeout, stop, || {
        topics
            .replay_status()
            .map(|s| tally.replay = Some(s))
            .is_some()
    }) {
        return Ok(Some(why));
    }
    if exp.record.enabled {
        let segment = resumed.map_or(0, |r| r.segment);
        let mut args = on_resume(&["--segment".to_string(), segment.to_string()]);
        args.extend(run.live_args());
        let recorder = push(
            roles,
            Role::spawn(&run.dir, Kind::Recorder, &args, segment)?,
        );
        let frames = ipc::frames_service(&run.node, &run.info.run_id, &run.ctx.shape)?;
        if let Some(why) = recorder.wait_until_up(timeout, stop, || {
            frames.dynamic_config().number_of_subscribers() > 0
        }) {
            return Ok(Some(why));
        }
    }
    let mut learner_args = on_resume(&incarnation);
    if let Some(c) = resumed.and_then(|r| r.checkpoint.as_ref()) {
        learner_args.extend(["--resume-from".to_string(), c.display().to_string()]);
    }
    push(
        roles,
        Role::spawn(&run.dir, Kind::Learner, &learner_args, base)?,
    );
    for id in 0..exp.actors.count {
        let (steps, first) = resumed.map_or((0, 0), |r| r.actors[id]);
        let args = on_resume(
            &[
                &incarnation[..],
                &[
                    "--env-steps-done".to_string(),
                    steps.to_string(),
                    "--first-episode".to_string(),
                    first.to_string(),
                ],
            ]
            .concat(),
        );
        push(roles, Role::spawn(&run.dir, Kind::Actor(id), &args, base)?).first_episode = first;
    }
    Ok(None)
}

fn push(roles: &mut Vec<Role>, role: Role) -> &mut Role {
    roles.push(role);
    roles.last_mut().expect("just pushed")
}

/// The supervision of a run's roles and what came of it.
struct Supervision {
    roles: Vec<Role>,
    deaths: Deaths,
    /// Why the run failed.
    failure: Option<String>,
    /// Why the recording ended early.
    recorder_failure: Option<String>,
    status: RunStatus,
    progress_lines: bool,
    tty: bool,
    /// The run's gateway to actor hosts (`--listen`).
    serving: Option<remote::Serving>,
}

impl Supervision {
    /// Files that could not be written so far, by whom.
    fn write_failures(&self, topics: &Topics) -> WriteFailures {
        let mut w = WriteFailures {
            csv: topics.csv_failures,
            csv_rows_dropped: topics.csv_rows_dropped(),
            ..WriteFailures::default()
        };
        for r in &self.roles {
            let n = r.write_failures();
            match r.kind {
                Kind::Learner => w.learner += n,
                Kind::Replay => w.replay += n,
                Kind::Recorder => w.recorder += n,
                Kind::Actor(_) => w.actors += n,
            }
        }
        w
    }

    /// Watches the roles until the actors finish, one fails, or `shutdown` asks: drains the
    /// topics into the CSVs, kills roles whose heartbeats stopped, restarts the dead ones
    /// under their policies, and prints progress.
    fn supervise(
        &mut self,
        exp: &Experiment,
        run: &Run,
        topics: &mut Topics,
        tally: &mut Tally,
        shutdown: Shutdown,
        started: Instant,
    ) -> Result<()> {
        let interval = Duration::from_secs_f64(exp.supervisor.progress_interval_s);
        let hang = Duration::from_secs_f64(exp.supervisor.heartbeat_timeout_s);
        let mut last_print = Instant::now();
        let mut rate = Rate::new();
        // A line being rewritten in place needs a newline before anything else is printed.
        let in_place = self.tty && self.progress_lines;
        self.deaths.newline_first = in_place;
        loop {
            topics.drain(tally, &mut self.roles, run.wall(started))?;
            for r in &mut self.roles {
                r.kill_if_hung(hang);
                if let Some(n) = r.new_write_failures() {
                    let (what, kept) = r.kind.what_it_writes();
                    armrl_proto::log_line!(
                        "{}armrl: warning: {} could not write {what}, {n} so far{}; {kept}, training goes on (see {})",
                        if in_place { "\n" } else { "" },
                        r.name,
                        free_space(run.dir.path()).map_or(String::new(), |b| format!(
                            " ({:.1} MB free in {})",
                            b as f64 / 1e6,
                            run.dir.path().display()
                        )),
                        run.dir.log(&r.name).display()
                    );
                }
            }
            // In the order whose failure, of several at once, the run reports: the last.
            for i in death_order(&self.roles) {
                self.on_death(i, exp, run, tally)?;
            }
            if let Some(s) = &mut self.serving {
                let notices = s.notices();
                if !notices.is_empty() && in_place {
                    armrl_proto::log_line!();
                }
                for n in notices {
                    armrl_proto::log_line!("armrl: {n}");
                }
                if let Some(why) = s.failure() {
                    self.failure = Some(why);
                }
            }
            if self.failure.is_some() {
                break;
            }
            if self.serving.is_some() {
                // Every host's actors count towards the budget; they run until stopped.
                if tally.env_steps() >= exp.total_env_steps {
                    break;
                }
            } else {
                let mut actors = self
                    .roles
                    .iter_mut()
                    .filter(|r| matches!(r.kind, Kind::Actor(_)));
                if actors.all(Role::finished) {
                    break;
                }
            }
            if shutdown.requested() {
                self.status = RunStatus::Interrupted;
                armrl_proto::log_line!(
                    "\narmrl: stopping (a second Ctrl-C kills every role at once)"
                );
                break;
            }
            if last_print.elapsed() >= interval {
                let steps_per_s = rate.per_s(tally.replay.map_or(0, |s| s.inserts_total));
                let mut line = tally.line(started.elapsed().as_secs_f64(), steps_per_s);
                if let Some(s) = &self.serving {
                    line.push_str(&s.progress());
                }
                let failed = self.write_failures(topics).total();
                if failed > 0 {
                    line.push_str(&format!(" | write failures {failed}"));
                }
                match (self.progress_lines, self.tty) {
                    (false, _) => {}
                    (true, true) => armrl_proto::log_part!("\r\x1b[2K{line}"),
                    (true, false) => armrl_proto::log_line!("{line}"),
                }
                topics.flush(in_place);
                last_print = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if in_place {
            armrl_proto::log_line!();
        }
        Ok(())
    }

    /// Role `i` may have died: schedules its restart, or fails the run (or, for the
    /// recorder, ends the recording) once its restarts are spent; starts a restart that is
    /// due with what its kind goes on from.
    fn on_death(&mut self, i: usize, exp: &Experiment, run: &Run, tally: &Tally) -> Result<()> {
        let role = &mut self.roles[i];
        if let Some(st) = role.newly_dead()
            && let Verdict::Spent(why) =
                self.deaths
                    .record(role, st, role.kind.policy(&exp.supervisor.restart))
        {
            if role.kind.fatal() {
                self.failure = Some(why);
            } else {
                armrl_proto::log_line!(
                    "{}armrl: warning: {why}; training goes on without a recording (see {})",
                    if self.deaths.newline_first { "\n" } else { "" },
                    run.dir.log(&role.name).display()
                );
                role.given_up = true;
                self.recorder_failure = Some(why);
            }
        }
        if role.restart_due() {
            let extra = restart_args(role, run, tally);
            role.respawn(&run.dir, &extra)?;
        }
        // Replay ending well while the run goes on is a failure too.
        if role.kind == Kind::Replay && role.finished() {
            self.failure = Some("replay exited while the run was going (exit code 0)".into());
        }
        Ok(())
    }

    /// Stops every role in dependency order: actors (nothing more to insert), the learner
    /// (final checkpoint), replay (which drains what is left and writes its snapshot), the
    /// recorder last (it writes what the others sent up to their end). Every role but the
    /// recorder is gone within `supervisor.stop_timeout_s` in all (a stage always gets half
    /// a second): what has not stopped by then is killed, and a resumed run goes on from
    /// the newest snapshot and checkpoint instead. The recorder may take longer, as long as
    /// its heart beats (`supervisor.heartbeat_timeout_s`): it writes the recorded episodes
    /// still waiting for it (in memory and in its spool file); a second Ctrl-C stops it at
    /// once, its file keeping its whole chunks.
    fn stop(
        &mut self,
        exp: &Experiment,
        shutdown: Shutdown,
        topics: &mut Topics,
        tally: &mut Tally,
        wall_s: f64,
    ) -> Result<()> {
        let deadline = Instant::now() + Duration::from_secs_f64(exp.supervisor.stop_timeout_s);
        let left = || {
            deadline
                .saturating_duration_since(Instant::now())
                .max(Duration::from_millis(500))
        };
        let stages: [fn(Kind) -> bool; 3] = [
            |k| matches!(k, Kind::Actor(_)),
            |k| k == Kind::Learner,
            |k| k == Kind::Replay,
        ];
        for (i, stage) in stages.into_iter().enumerate() {
            let mut group: Vec<&mut Role> =
                self.roles.iter_mut().filter(|r| stage(r.kind)).collect();
            if i == 0
                && let Some(s) = &self.serving
            {
                // The actor hosts stop theirs too, send what they kept and say goodbye
                // while replay and the learner still run.
                s.stop_remote_actors();
                if !group.is_empty() {
                    process::stop(&mut group, left(), || shutdown.forced());
                }
                let until = Instant::now() + left();
                while s.hosts_staying() > 0 && Instant::now() < until && !shutdown.forced() {
                    topics.drain(tally, &mut self.roles, wall_s)?;
                    std::thread::sleep(Duration::from_millis(20));
                }
                for n in s.notices() {
                    armrl_proto::log_line!("armrl: {n}");
                }
                if s.hosts_staying() > 0 {
                    armrl_proto::log_line!(
                        "armrl: {} actor hosts did not say goodbye in time; their actors' summaries are missing",
                        s.hosts_staying()
                    );
                }
                continue;
            }
            if !group.is_empty() {
                process::stop(&mut group, left(), || shutdown.forced());
            }
        }
        self.stop_recorder(exp, shutdown, topics, tally, wall_s, left())
    }

    /// Stops the recorder: it has at least `timeout`, and beyond it as long as its heart
    /// beats, to write what is left.
    fn stop_recorder(
        &mut self,
        exp: &Experiment,
        shutdown: Shutdown,
        topics: &mut Topics,
        tally: &mut Tally,
        wall_s: f64,
        timeout: Duration,
    ) -> Result<()> {
        let Some(i) = self.roles.iter().position(|r| r.kind == Kind::Recorder) else {
            return Ok(());
        };
        let hang = Duration::from_secs_f64(exp.supervisor.heartbeat_timeout_s);
        let t0 = Instant::now();
        self.roles[i].heard_now();
        self.roles[i].terminate();
        let mut said = false;
        while self.roles[i].poll().is_none() {
            topics.drain(tally, &mut self.roles, wall_s)?;
            let r = &mut self.roles[i];
            let silent = r.silent_for();
            let why = if shutdown.forced() {
                Some("stopped by a second interrupt".to_string())
            } else if t0.elapsed() > timeout && (hang.is_zero() || silent > hang) {
                Some(format!(
                    "did not stop within {:.1?} and has not beaten for {:.1?}",
                    t0.elapsed(),
                    silent
                ))
            } else {
                None
            };
            if let Some(why) = why {
                armrl_proto::log_line!(
                    "armrl: {} {why}; killing it (its recording keeps its whole chunks)",
                    r.name
                );
                r.kill_and_reap(format!("{why}; killed"));
                break;
            }
            if !said && t0.elapsed() > Duration::from_secs(2) {
                armrl_proto::log_line!(
                    "armrl: the recorder is writing the recorded episodes still waiting for it (Ctrl-C again to stop it; its file keeps what is written)"
                );
                said = true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(())
    }

    /// Every role that ended badly is a failure, even during the stop (a death already
    /// handled, waiting for its restart, is not; nor a kill by signal after Ctrl-C); a
    /// recorder that did, the end of the recording.
    fn verdict(&mut self, run_dir: &RunDir) {
        let interrupted = self.status == RunStatus::Interrupted;
        for r in &mut self.roles {
            let Some(st) = r.newly_dead() else { continue };
            if r.kind.fatal() {
                if self.failure.is_none() && !(interrupted && st.code().is_none()) {
                    let cause = r.cause(st);
                    self.failure = Some(format!("{} failed ({cause})", r.name));
                }
            } else if self.recorder_failure.is_none() {
                let why = format!("recorder failed ({})", r.cause(st));
                armrl_proto::log_line!(
                    "armrl: warning: {why}; see {}",
                    run_dir.log(&r.name).display()
                );
                self.recorder_failure = Some(why);
            }
        }
        // A recorder that did not finish leaves what it had not written in its spool.
        armrl_recorder::service::remove_stale_spools(&run_dir.mcap_segment(0));
        if self.failure.is_some() {
            self.status = RunStatus::Failed;
        }
    }
}

/// Bytes free for this user on the filesystem of `path`.
fn free_space(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs is plain data, for which all zeroes is a valid value.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid C string and `st` a valid out-parameter.
    (unsafe { libc::statvfs(c.as_ptr(), &mut st) } == 0)
        .then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

/// The roles' indices: actors, the learner, replay, the recorder.
fn death_order(roles: &[Role]) -> Vec<usize> {
    let rank = |k: Kind| match k {
        Kind::Actor(id) => id,
        Kind::Learner => usize::MAX - 2,
        Kind::Replay => usize::MAX - 1,
        Kind::Recorder => usize::MAX,
    };
    let mut order: Vec<usize> = (0..roles.len()).collect();
    order.sort_by_key(|&i| rank(roles[i].kind));
    order
}

/// The arguments a role's next process goes on with, beyond its fixed ones.
fn restart_args(role: &mut Role, run: &Run, tally: &Tally) -> Vec<String> {
    let number = role.next_number().to_string();
    match role.kind {
        Kind::Actor(id) => actor_restart_args(role, tally.last_episode[id], run.steps_before(id)),
        Kind::Learner => {
            let mut args = vec![
                "--incarnation".into(),
                number,
                "--weights-version-floor".into(),
                tally.newest_weights.to_string(),
            ];
            if let Some(c) = armrl_learner::newest_checkpoint(run.dir.path()) {
                args.extend(["--resume-from".into(), c.display().to_string()]);
            }
            args
        }
        Kind::Replay => vec!["--restore".into(), "--incarnation".into(), number],
        Kind::Recorder => [vec!["--segment".into(), number], run.live_args()].concat(),
    }
}

/// The arguments actor `role`'s next process goes on with: after the episodes it finished
/// (`last`: its newest finished episode and its env steps then; `steps_before` if none), so
/// its counts go on and episode ids stay unique.
fn actor_restart_args(role: &mut Role, last: Option<(u64, u64)>, steps_before: u64) -> Vec<String> {
    let number = role.next_number().to_string();
    let (steps_done, first) = match last {
        Some((e, steps)) => (steps, (e + 1).max(role.first_episode) + 1),
        None => (steps_before, role.first_episode + 1),
    };
    role.first_episode = first;
    vec![
        "--incarnation".into(),
        number,
        "--env-steps-done".into(),
        steps_done.to_string(),
        "--first-episode".into(),
        first.to_string(),
    ]
}

/// `summary.json` of the run.
fn summary(
    exp: &Experiment,
    run: &Run,
    sup: &Supervision,
    tally: &Tally,
    topics: &Topics,
    started: Instant,
) -> Summary {
    let read_role = |name: &str| run.dir.read_role_summary(name);
    // An actor whose process had died, its restart not yet due, when the run stopped has
    // no summary: what the supervisor knows of it stands in.
    let remote_ids = sup
        .serving
        .as_ref()
        .map(remote::Serving::actor_ids)
        .unwrap_or_default();
    let actors: Vec<serde_json::Value> = (0..exp.actors.count)
        .chain(remote_ids)
        .map(|i| match read_role(&Kind::Actor(i).name()) {
            serde_json::Value::Null if i >= exp.actors.count => serde_json::json!({
                "actor_id": i,
                "env_steps": tally.last_episode[i].map_or(0, |(_, steps)| steps),
                "note": "no summary: this remote actor's host did not send one (it was killed, or lost its link, before the run ended); env_steps is that of its last finished episode",
            }),
            serde_json::Value::Null => serde_json::json!({
                "actor_id": i,
                "env_steps": tally.last_episode[i].map_or(run.steps_before(i), |(_, steps)| steps),
                "note": "no summary: the process had died and was waiting for its restart when the run stopped, or could not write its summary (see write_failures); env_steps is that of its last finished episode",
            }),
            v => v,
        })
        .collect();
    let wall = run.wall(started);
    let env_steps = records::sum_field(&actors, "env_steps");
    let learner = read_role("learner");
    let replay = read_role("replay");
    let mut torn_files = run.resumed.as_ref().map_or(Vec::new(), |r| r.torn.clone());
    torn_files.extend(replay["torn_log"].as_str().map(str::to_string));
    Summary {
        experiment: exp.experiment.clone(),
        run_id: run.info.run_id.clone(),
        run_dir: run.dir.path().to_path_buf(),
        status: sup.status,
        failure: sup.failure.clone(),
        wall_time_s: wall,
        env_steps,
        env_steps_per_s: env_steps as f64 / wall.max(1e-9),
        steps_sent: records::sum_field(&actors, "steps_sent"),
        steps_acknowledged: records::sum_field(&actors, "steps_acknowledged"),
        episodes: tally.episodes.len() as u64 + run.resumed.as_ref().map_or(0, |r| r.episodes),
        resumes: run.info.resumes,
        mean_return_last_20: tally.mean_return(20),
        mean_final_distance_m_last_20: tally.mean_distance(20),
        policy_lag_max: tally.lags.iter().max().copied(),
        updates: learner.get("updates").cloned(),
        updates_per_s: learner.get("updates_per_s").cloned(),
        learner,
        replay,
        recorder: read_role("recorder"),
        recorder_failure: sup.recorder_failure.clone(),
        recording: (0..)
            .map(|k| run.dir.mcap_segment(k))
            .take_while(|p| p.exists())
            .collect(),
        restarts: Restarts {
            actors: sup.deaths.restarts("actor-"),
            learner: sup.deaths.restarts("learner"),
            replay: sup.deaths.restarts("replay"),
            recorder: sup.deaths.restarts("recorder"),
        },
        deaths: sup.deaths.events.clone(),
        write_failures: sup.write_failures(topics),
        actors,
        actor_hosts: None,
        torn_files,
    }
}

/// Prints how the run ended; its exit code.
fn report(run_dir: &RunDir, s: &Summary, written: bool) -> TrainOutcome {
    let where_ = match written {
        true => format!("summary in {}", run_dir.summary().display()),
        false => "summary above (it could not be written)".to_string(),
    };
    let code = match (&s.failure, s.status) {
        (Some(why), _) => {
            armrl_proto::log_line!("armrl: run failed: {why}");
            // Point at the log of the role that failed.
            if let Some(name) = why.split_whitespace().next() {
                let log = run_dir.log(name);
                if log.exists() {
                    armrl_proto::log_line!(
                        "armrl: last lines of {}:\n{}",
                        log.display(),
                        last_lines(&log, 15)
                    );
                }
            }
            armrl_proto::log_line!("armrl: {where_}");
            1
        }
        (None, RunStatus::Interrupted) => {
            armrl_proto::log_line!("armrl: interrupted; {where_}");
            130
        }
        (None, _) => {
            armrl_proto::log_line!(
                "armrl: done: {} env steps in {:.0} s ({:.0}/s), {} updates; {where_}",
                s.env_steps,
                s.wall_time_s,
                s.env_steps_per_s,
                s.updates.as_ref().and_then(|u| u.as_u64()).unwrap_or(0),
            );
            0
        }
    };
    let skipped = s.recorder["episodes_skipped"].as_u64().unwrap_or(0);
    if skipped > 0 {
        armrl_proto::log_line!(
            "armrl: note: the recorder skipped {skipped} of the {} episodes the `record` section names: its writer was so far behind that its memory and spool were half full (`record.spool_mb` lets it keep more on disk; `record.priority: normal` writes them all, at training's expense)",
            skipped + s.recorder["episodes_recorded"].as_u64().unwrap_or(0)
        );
    }
    let w = &s.write_failures;
    if w.total() > 0 {
        armrl_proto::log_line!(
            "armrl: warning: {} files could not be written during the run (checkpoints {}, replay snapshots {}, recording {}, actors {}, CSVs {} with {} rows dropped): each left the previous file intact; see `write_failures` in the summary",
            w.total(),
            w.learner,
            w.replay,
            w.recorder,
            w.actors,
            w.csv,
            w.csv_rows_dropped
        );
    }
    TrainOutcome {
        code,
        run_dir: Some(run_dir.path().to_path_buf()),
    }
}

fn last_lines(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}
