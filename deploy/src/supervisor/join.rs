//! `armrl join`: an actor host's part of a run served by `armrl train … --listen`. It
//! connects to the learner host with the run's credentials, receives the resolved
//! experiment and the run's facts (no copy of the YAML, no shared file system), makes a
//! run directory of its own for its actors' logs and summaries, starts its actors as child
//! processes under the same supervision as the learner host's (heartbeats, restarts, clean
//! stop) and forwards their steps through the gateway. It stops when the learner host ends
//! the run (or has been gone for longer than the patience), or on Ctrl-C (its own actors
//! only); it then sends its actors' summaries to the learner host and says goodbye.

use super::Shutdown;
use super::process::{self, Deaths, Kind, Role, Verdict, clean_stale_resources};
use crate::config::Experiment;
use crate::rundir::{RunDir, RunInfo, write_json};

use anyhow::{Context, Result};
use armrl_gateway::{ActorLink, ActorOptions, Endpoint, HelloError, RunFacts, Secret};
use armrl_proto::{EpisodeStats, Heartbeat, ipc};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::port_factory::PortFactory as _;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What `armrl join` was asked.
#[derive(Debug, Clone, clap::Args)]
pub struct JoinArgs {
    /// The learner host's endpoint, e.g. quic/learner.local:7447 (with --certs) or
    /// tcp/learner.local:7447 (plaintext).
    #[arg(value_name = "quic/HOST:PORT")]
    pub endpoint: Endpoint,
    /// With a quic/ endpoint: a directory with the run's ca.pem, join.pem and join.key
    /// (copied from the one `armrl certs new` wrote on the learner host).
    #[arg(long, value_name = "DIR")]
    pub certs: Option<PathBuf>,
    /// With a tcp/ endpoint other than loopback: join in plaintext anyway (a network you
    /// trust); a warning says so.
    #[arg(long)]
    pub insecure_plaintext: bool,
    /// The credentials, the same file contents as the learner host's --secret-file
    /// (one `user:password` line, chmod 600).
    #[arg(long, value_name = "FILE")]
    pub secret_file: PathBuf,
    /// Actor processes to run on this host.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub actors: u32,
    /// This host's name for the learner host's log (default: the system's host name).
    #[arg(long)]
    pub host: Option<String>,
    /// Where this host's part of the run is kept (logs, actor summaries):
    /// <RUNS_DIR>/joined/<run-id>-<host>-<first actor id>/.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Unacknowledged steps kept per actor, MiB: past it, actors in simulation mode
    /// wait, real-time ones drop their oldest kept step (counted).
    #[arg(long, default_value_t = 256, value_name = "MIB")]
    pub max_unacked_mib: usize,
    /// How long to wait for the learner host: to connect at the start, and for its
    /// return when it is gone during the run (then this host's actors are stopped).
    #[arg(long, default_value_t = 60.0, value_name = "SECONDS", value_parser = crate::parse_seconds)]
    pub patience_s: f64,
    /// No progress lines.
    #[arg(long, short)]
    pub quiet: bool,
    /// Serve this host's actors live over the Foxglove WebSocket protocol (as `armrl train
    /// --live`): this host's first actor records every episode the experiment's `record`
    /// says, into this host's run.mcap, served on ws://ADDR (127.0.0.1:8765 without one).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live: Option<String>,
}

impl JoinArgs {
    /// Unacknowledged steps kept per actor, bytes.
    pub fn max_unacked_bytes(&self) -> usize {
        self.max_unacked_mib.saturating_mul(1 << 20)
    }

    /// How long to wait for the learner host.
    pub fn patience(&self) -> Duration {
        Duration::from_secs_f64(self.patience_s)
    }
}

/// Joins the run at `args.endpoint`; the exit code (0: the learner host ended the run,
/// 130: stopped here, 1: failed, 2: refused input).
pub fn join(args: &JoinArgs) -> Result<i32> {
    let shutdown = crate::supervisor::Shutdown::on_signals();
    let secret = match Secret::read(&args.secret_file) {
        Ok(s) => s,
        Err(e) => {
            armrl_proto::log_line!("armrl: {e}");
            return Ok(2);
        }
    };
    if args.actors == 0 || args.actors as usize > armrl_proto::MAX_ACTORS {
        armrl_proto::log_line!(
            "armrl: --actors {}: a host runs 1 to {} actors",
            args.actors,
            armrl_proto::MAX_ACTORS
        );
        return Ok(2);
    }
    let live = match super::check_live(args.live.as_deref(), true, std::path::Path::new("")) {
        Ok(l) => l,
        Err(e) => {
            armrl_proto::log_line!("armrl: {e}");
            return Ok(2);
        }
    };
    let host = args.host.clone().unwrap_or_else(host_name);
    if let Some(why) = args
        .endpoint
        .plaintext_refusal(args.insecure_plaintext)
        .map_err(anyhow::Error::msg)?
    {
        armrl_proto::log_line!("armrl: {why}");
        return Ok(2);
    }
    if let Some(w) = args.endpoint.plaintext_warning() {
        armrl_proto::log_line!("armrl: {w}");
    }
    let tls = match (args.endpoint.scheme(), &args.certs) {
        (armrl_gateway::Scheme::Quic, Some(dir)) => Some(armrl_gateway::Credentials::join_in(dir)?),
        (armrl_gateway::Scheme::Quic, None) => anyhow::bail!(
            "{} needs the run's certificates: copy ca.pem, join.pem and join.key from the directory `armrl certs new` wrote on the learner host into a directory here and give --certs DIR",
            args.endpoint
        ),
        (armrl_gateway::Scheme::Tcp, Some(_)) => anyhow::bail!(
            "--certs is for quic/ endpoints; {} is plaintext TCP",
            args.endpoint
        ),
        (armrl_gateway::Scheme::Tcp, None) => None,
    };
    armrl_proto::log_line!("armrl: connecting to {} as {host} …", args.endpoint);
    let session = match armrl_gateway::session::connect_with(
        &args.endpoint,
        &secret,
        args.patience(),
        tls.as_ref(),
    ) {
        Ok(s) => s,
        Err(e) => {
            armrl_proto::log_line!("armrl: {e}");
            // Credentials the learner host refuses are the user's to fix, like bad input.
            let refused = matches!(
                e,
                armrl_gateway::LinkError::Refused { .. }
                    | armrl_gateway::LinkError::RefusedTls { .. }
            );
            return Ok(if refused { 2 } else { 1 });
        }
    };
    let hello = match armrl_gateway::hello::ask(
        &session,
        &args.endpoint,
        &host,
        args.actors,
        Duration::from_secs(10),
    ) {
        Ok(h) => h,
        Err(e) => {
            armrl_proto::log_line!("armrl: {e}");
            armrl_gateway::session::close(session);
            return Ok(match e {
                HelloError::Refused { .. } | HelloError::OtherVersion { .. } => 2,
                _ => 1,
            });
        }
    };
    let offer = hello.offer;
    let (dir, exp, info) = match prepare(&args.runs_dir, &host, &offer, live.is_some()) {
        Ok(x) => x,
        Err(e) => {
            armrl_proto::log_line!("armrl: cannot take part in run {}: {e:#}", offer.run_id);
            armrl_gateway::session::close(session);
            return Ok(1);
        }
    };
    let first = offer.first_actor_id as usize;
    let ids: Vec<usize> = (first..first + offer.actors as usize).collect();
    armrl_proto::log_line!(
        "armrl: joined run {} ({}, {} env steps over every host): actors {}..{} here, logs in {}",
        offer.run_id,
        exp.experiment,
        exp.total_env_steps,
        ids[0],
        ids[ids.len() - 1],
        dir.path().display()
    );
    clean_stale_resources();
    let ctx = crate::rundir::context(&exp, &info);
    let facts = RunFacts {
        run_id: offer.run_id.clone(),
        services: info.run_id.clone(),
        shape: ctx.shape,
        frame_bytes: ctx.spec.frame.bytes(),
    };
    let options = ActorOptions {
        realtime: exp.actors.mode == armrl_actor::Mode::Realtime,
        max_unacked_bytes: args.max_unacked_bytes(),
        resend_after: Duration::from_secs(1),
    };
    let link = ActorLink::start(session, facts, &host, offer.first_actor_id, options)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let outcome = supervise(&exp, &dir, &ctx, &ids, link, args, live, shutdown);
    outcome.map(|o| o.code)
}

/// The system's host name.
fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most `buf.len()` bytes into `buf`.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let end = buf.iter().position(|&b| b == 0).unwrap_or(0);
    match std::str::from_utf8(&buf[..end]) {
        Ok(name) if ok && !name.is_empty() => name.to_owned(),
        _ => "actor-host".to_owned(),
    }
}

/// This host's run directory for `offer`, with the experiment as offered (its actor count
/// reaching this host's last id, so each actor's id is in range) and the run's facts.
/// `live`: this host's first actor records (for the live view), whatever the offer says.
fn prepare(
    runs_dir: &std::path::Path,
    host: &str,
    offer: &armrl_gateway::RunOffer,
    live: bool,
) -> Result<(RunDir, Experiment, RunInfo)> {
    let mut info: RunInfo = serde_json::from_value(offer.context.clone())
        .context("the learner host's run facts cannot be read")?;
    info.shared_budget = true;
    // This host's actors and gateway name their shared-memory services apart from the
    // learner host's: the two may share a machine (and its /dev/shm).
    info.run_id = armrl_gateway::forward::actor_host_services(&offer.run_id, offer.first_actor_id);
    let name = armrl_gateway::forward::plain_name(host);
    let dir = RunDir::new(
        runs_dir
            .join("joined")
            .join(format!("{}-{name}-{}", offer.run_id, offer.first_actor_id)),
    );
    for sub in ["logs", "roles"] {
        std::fs::create_dir_all(dir.path().join(sub))
            .with_context(|| format!("cannot create {}", dir.path().display()))?;
    }
    let offered = dir.path().join("offered.yaml");
    std::fs::write(&offered, &offer.experiment_yaml)
        .with_context(|| format!("cannot write {}", offered.display()))?;
    let mut exp = Experiment::load(&offered).map_err(anyhow::Error::from)?;
    exp.actors.count = (offer.first_actor_id + offer.actors) as usize;
    if live {
        exp.record.enabled = true;
        exp.record.actors = offer.first_actor_id as usize + 1;
        if exp.record.every_episodes == 0 {
            exp.record.every_episodes = 1;
        }
    }
    // The robot and the task must load here too (a URDF this host lacks is said now).
    armrl_actor::make_env(&exp.env).map_err(|e| anyhow::anyhow!("{e}"))?;
    dir.write_start(&exp, &info)?;
    Ok((dir, exp, info))
}

/// How the join ended.
struct Outcome {
    code: i32,
}

/// This host's actors while the run goes on, and what the loop keeps of them: their deaths,
/// each one's newest episode, the episodes counted and the newest return, the progress
/// line.
struct Watch<'a> {
    exp: &'a Experiment,
    dir: &'a RunDir,
    args: &'a JoinArgs,
    ids: &'a [usize],
    started: Instant,
    roles: Vec<Role>,
    deaths: Deaths,
    /// Each actor's newest finished episode: (id, its env steps so far).
    last_episode: Vec<Option<(u64, u64)>>,
    n_episodes: u64,
    last_return: Option<f32>,
    /// An actor is killed when its heartbeats stop for this long.
    hang: Duration,
    /// Between progress lines.
    interval: Duration,
    /// The progress line is rewritten in place (a terminal, not `--quiet`).
    in_place: bool,
    last_print: Instant,
    /// Steps forwarded at the last progress line.
    forwarded_before: u64,
}

impl<'a> Watch<'a> {
    /// Starts the actors `ids` in `dir`, each under the experiment's supervision.
    fn open(
        exp: &'a Experiment,
        dir: &'a RunDir,
        args: &'a JoinArgs,
        ids: &'a [usize],
        started: Instant,
    ) -> Result<Self> {
        let mut roles = Vec::new();
        for &id in ids {
            roles.push(Role::spawn(dir, Kind::Actor(id), &[], 0)?);
        }
        let mut deaths = Deaths::new(started);
        let hang = Duration::from_secs_f64(exp.supervisor.heartbeat_timeout_s);
        let interval = Duration::from_secs_f64(exp.supervisor.progress_interval_s);
        let tty = std::io::stderr().is_terminal();
        let in_place = tty && !args.quiet;
        deaths.newline_first = in_place;
        Ok(Self {
            exp,
            dir,
            args,
            ids,
            started,
            roles,
            deaths,
            last_episode: vec![None; armrl_proto::MAX_ACTORS],
            n_episodes: 0,
            last_return: None,
            hang,
            interval,
            in_place,
            last_print: Instant::now(),
            forwarded_before: 0,
        })
    }

    /// Counts the episodes the actors finished, keeping each actor's newest and the newest
    /// return.
    fn take_episodes(&mut self, episodes: &Subscriber<ipc::Ipc, EpisodeStats, ()>) {
        while let Ok(Some(e)) = episodes.receive() {
            let e: EpisodeStats = *e;
            if let Some(slot) = self.last_episode.get_mut(e.actor_id as usize) {
                *slot = Some((e.episode_id, e.actor_steps_total));
            }
            self.n_episodes += 1;
            self.last_return = Some(e.episode_return);
        }
    }

    /// Hands the heartbeats that came to the actors.
    fn take_heartbeats(&mut self, heartbeats: &Subscriber<ipc::Ipc, Heartbeat, ()>) {
        while let Ok(Some(b)) = heartbeats.receive() {
            let b: Heartbeat = *b;
            for r in self.roles.iter_mut() {
                r.heard(&b);
            }
        }
    }

    /// Kills the actors whose heartbeats stopped, records the dead ones and restarts those
    /// whose restart is due; why this host fails, if an actor's restarts are spent.
    fn tend_actors(&mut self) -> Result<Option<String>> {
        let mut failure = None;
        for r in self.roles.iter_mut() {
            r.kill_if_hung(self.hang);
            if let Some(st) = r.newly_dead()
                && let Verdict::Spent(why) =
                    self.deaths
                        .record(r, st, r.kind.policy(&self.exp.supervisor.restart))
            {
                failure = Some(why);
            }
            if r.restart_due() {
                let extra = match r.kind {
                    Kind::Actor(id) => super::actor_restart_args(r, self.last_episode[id], 0),
                    _ => Vec::new(),
                };
                r.respawn(self.dir, &extra)?;
            }
        }
        Ok(failure)
    }

    /// How the loop ends, if it does now: `failure` or the link's (1), the learner host
    /// ending the run (0) or gone for longer than the patience (1), a stop asked here (130),
    /// or every actor done (0); with why it failed.
    fn end(
        &mut self,
        failure: Option<String>,
        link: &mut ActorLink,
        shutdown: Shutdown,
    ) -> Option<(i32, Option<String>)> {
        if let Some(why) = failure.or_else(|| link.failure()) {
            return Some((1, Some(why)));
        }
        if let Some(why) = link.expelled() {
            return Some((
                1,
                Some(format!(
                    "the learner host disconnected this host: it sent {why}. This host and the learner host must run one armrl build (`armrl --version` on both); what replay acknowledged of this host's actors stays in the run"
                )),
            ));
        }
        if link.learner_says_stop() {
            return Some((0, None));
        }
        if let Some(gone) = link.learner_gone_for()
            && gone > self.args.patience()
        {
            return Some((
                1,
                Some(format!(
                    "the learner host at {} has been gone for {:.0} s (--patience-s {})",
                    self.args.endpoint,
                    gone.as_secs_f64(),
                    self.args.patience().as_secs_f64()
                )),
            ));
        }
        if shutdown.requested() {
            if self.in_place {
                armrl_proto::log_line!();
            }
            armrl_proto::log_line!(
                "armrl: stopping this host's actors (the run goes on on the other hosts; a second Ctrl-C kills them at once)"
            );
            return Some((130, None));
        }
        if self.roles.iter_mut().all(Role::finished) {
            return Some((0, None));
        }
        None
    }

    /// Prints the progress line once per interval (not with `--quiet`): steps sent and
    /// their rate since the last line, episodes, weights received.
    fn progress(&mut self, link: &ActorLink) {
        if !self.args.quiet && self.last_print.elapsed() >= self.interval {
            let c = link.counts();
            let rate = (c.steps_forwarded - self.forwarded_before) as f64
                / self.last_print.elapsed().as_secs_f64().max(1e-9);
            self.forwarded_before = c.steps_forwarded;
            let line = format!(
                "[{:>6.0}s] steps sent {:>9} ({:>6.0}/s) unacknowledged {:>6} resent {:>6} | episodes {:>5} return {} | weights received {}{}",
                self.started.elapsed().as_secs_f64(),
                c.steps_forwarded,
                rate,
                c.steps_unacknowledged,
                c.steps_resent,
                self.n_episodes,
                self.last_return.map_or("-".into(), |r| format!("{r:>8.1}")),
                c.weights_received,
                if link.replay_heard() {
                    ""
                } else {
                    " | waiting for the learner host's replay"
                },
            );
            if self.in_place {
                armrl_proto::log_part!("\r\x1b[2K{line}");
            } else {
                armrl_proto::log_line!("{line}");
            }
            self.last_print = Instant::now();
        }
    }

    /// The loop ended with `code` (and why, if it failed): stops the actors, the gateway
    /// saying goodbye with their summaries, then writes this host's summary and says how
    /// it went.
    fn finish(
        mut self,
        code: i32,
        why: Option<String>,
        link: ActorLink,
        ctx: &armrl_proto::RunContext,
        shutdown: Shutdown,
    ) -> Result<Outcome> {
        if self.in_place && code != 130 {
            armrl_proto::log_line!();
        }
        if code == 0 {
            armrl_proto::log_line!(
                "armrl: the learner host is ending the run; stopping this host's actors"
            );
        }
        // The actors send what they have and wait for replay's acknowledgement, the gateway
        // still forwarding, then the gateway says goodbye with their summaries.
        // A host disconnected gets no more acknowledgements: its actors are not waited for.
        let patience = match link.expelled() {
            Some(_) => Duration::from_secs(2),
            None => Duration::from_secs_f64(self.exp.supervisor.stop_timeout_s),
        };
        let mut group: Vec<&mut Role> = self.roles.iter_mut().collect();
        process::stop(&mut group, patience, || shutdown.forced());
        let summaries: Vec<serde_json::Value> = self
            .ids
            .iter()
            .map(|&id| self.dir.read_role_summary(&Kind::Actor(id).name()))
            .filter(|v| !v.is_null())
            .collect();
        let sent: u64 = summaries
            .iter()
            .filter_map(|s| s["steps_sent"].as_u64())
            .sum();
        let acknowledged: u64 = summaries
            .iter()
            .filter_map(|s| s["steps_acknowledged"].as_u64())
            .sum();
        let counts = link.close(summaries.clone());
        let status = match (code, &why) {
            (_, Some(_)) => "failed",
            (130, _) => "interrupted",
            _ => "completed",
        };
        write_json(
            &self.dir.summary(),
            &serde_json::json!({
                "run_id": armrl_gateway::forward::run_of_actor_host_services(&ctx.run_id),
                "services": ctx.run_id,
                "status": status,
                "failure": why,
                "endpoint": self.args.endpoint.to_string(),
                "wall_time_s": self.started.elapsed().as_secs_f64(),
                "actor_ids": self.ids,
                "steps_sent": sent,
                "steps_acknowledged": acknowledged,
                "link": counts,
                "deaths": self.deaths.events,
                "actors": summaries,
            }),
        )?;
        if let Some(why) = &why {
            armrl_proto::log_line!("armrl: {why}");
        }
        armrl_proto::log_line!(
            "armrl: {status}: {} steps sent by this host's actors, {} acknowledged by replay, {} sent again (unacknowledged for a second); summary in {}",
            sent,
            acknowledged,
            counts.steps_resent,
            self.dir.summary().display()
        );
        Ok(Outcome { code })
    }
}

/// Runs this host's actors until the run ends, this host is stopped, or the learner host
/// is gone for longer than the patience; stops them and says goodbye.
#[allow(clippy::too_many_arguments)]
fn supervise(
    exp: &Experiment,
    dir: &RunDir,
    ctx: &armrl_proto::RunContext,
    ids: &[usize],
    mut link: ActorLink,
    args: &JoinArgs,
    live: Option<std::net::SocketAddr>,
    shutdown: Shutdown,
) -> Result<Outcome> {
    let started = Instant::now();
    let node = ipc::node(&format!("armrl-join-{}", ctx.run_id))?;
    let episodes = ipc::episodes_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("episodes subscriber: {e:?}"))?;
    let heartbeats = ipc::heartbeats_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("heartbeats subscriber: {e:?}"))?;
    // The live view: a recorder of this host's services, up before any actor sends it a
    // frame (iceoryx2 delivers nothing to a subscriber that connects later).
    let mut recorder = match live {
        Some(addr) => {
            let args = [
                "--live".to_string(),
                addr.to_string(),
                "--first-actor".to_string(),
                ids[0].to_string(),
            ];
            let mut r = Role::spawn(dir, Kind::Recorder, &args, 0)?;
            let frames = ipc::frames_service(&node, &ctx.run_id, &ctx.shape)?;
            let timeout = Duration::from_secs_f64(exp.supervisor.start_timeout_s);
            if let Some(why) = r.wait_until_up(
                timeout,
                || shutdown.requested(),
                || frames.dynamic_config().number_of_subscribers() > 0,
            ) {
                armrl_proto::log_line!("armrl: no live view: {why}");
            } else {
                armrl_proto::log_line!(
                    "armrl: live view of this host's actors on ws://{addr} (Foxglove: Open connection → Foxglove WebSocket; layout deploy/foxglove/armrl.json)"
                );
            }
            Some(r)
        }
        None => None,
    };
    let mut watch = Watch::open(exp, dir, args, ids, started)?;
    let (code, why) = loop {
        watch.take_episodes(&episodes);
        watch.take_heartbeats(&heartbeats);
        let failure = watch.tend_actors()?;
        if let Some(end) = watch.end(failure, &mut link, shutdown) {
            break end;
        }
        watch.progress(&link);
        std::thread::sleep(Duration::from_millis(50));
    };
    let outcome = watch.finish(code, why, link, ctx, shutdown);
    // The recorder after the actors: it writes what they sent.
    if let Some(r) = &mut recorder {
        process::stop(&mut [r], Duration::from_secs(10), || shutdown.forced());
    }
    outcome
}
