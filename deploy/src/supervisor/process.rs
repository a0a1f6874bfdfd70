//! The role processes of a run: what each kind of role is started with and restarted
//! with, and the supervisor's handle on one process (start, heartbeat, death, stop).

use crate::config::{RestartConfig, RestartPolicy};
use crate::rundir::{RunDir, SummaryUnwritten};
use anyhow::{Context, Result};
use armrl_proto::ipc;
use armrl_proto::role_kind;
use armrl_run::records::Death;
use iceoryx2::prelude::*;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The kinds of role of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    /// The replay service (one).
    Replay,
    /// The MCAP recorder (one, if recording).
    Recorder,
    /// The learner (one).
    Learner,
    /// Actor `id`.
    Actor(usize),
}

impl Kind {
    /// The role's name: its log file, its summary file, its name in messages.
    pub(super) fn name(self) -> String {
        match self {
            Kind::Replay => "replay".into(),
            Kind::Recorder => "recorder".into(),
            Kind::Learner => "learner".into(),
            Kind::Actor(id) => format!("actor-{id}"),
        }
    }

    /// The `armrl role` subcommand and its fixed arguments.
    fn args(self) -> Vec<String> {
        match self {
            Kind::Actor(id) => vec!["actor".into(), "--id".into(), id.to_string()],
            other => vec![other.name()],
        }
    }

    /// Its restart policy.
    pub(super) fn policy(self, restart: &RestartConfig) -> &RestartPolicy {
        match self {
            Kind::Replay => &restart.replay,
            Kind::Recorder => &restart.recorder,
            Kind::Learner => &restart.learner,
            Kind::Actor(_) => &restart.actor,
        }
    }

    /// Whether its death past its restarts fails the run (the recorder's only ends the
    /// recording).
    pub(super) fn fatal(self) -> bool {
        self != Kind::Recorder
    }

    /// Whether a heartbeat of `kind` and `id` (the proto's) is this role's.
    fn beats_as(self, kind: u32, id: u32) -> bool {
        match self {
            Kind::Replay => kind == role_kind::REPLAY,
            Kind::Recorder => kind == role_kind::RECORDER,
            Kind::Learner => kind == role_kind::LEARNER,
            Kind::Actor(a) => kind == role_kind::ACTOR && id as usize == a,
        }
    }

    /// What a write failure of this role's was, and what it kept (the warning's words).
    pub(super) fn what_it_writes(self) -> (&'static str, &'static str) {
        match self {
            Kind::Learner => ("a checkpoint", "the previous ones are intact"),
            Kind::Replay => (
                "its snapshot or its log",
                "the previous snapshot is intact; acknowledgements wait for the log",
            ),
            Kind::Recorder => (
                "the recording",
                "it stopped, the file keeps what was written before",
            ),
            Kind::Actor(_) => ("a file", "nothing else is lost"),
        }
    }

    /// What a restarted process's log says it starts from.
    pub(super) fn restart_note(self) -> &'static str {
        match self {
            Kind::Replay => "it died; from its snapshot and its log",
            Kind::Recorder => "it died; a new segment",
            Kind::Learner | Kind::Actor(_) => "it died",
        }
    }
}

/// A process that did its work: it exited 0, or could not write its summary only
/// ([`SummaryUnwritten`]).
fn ended_well(s: &ExitStatus) -> bool {
    s.success() || s.code() == Some(SummaryUnwritten::EXIT_CODE)
}

/// The supervisor's handle on one role: its current process and what it knows of it.
pub(super) struct Role {
    pub(super) kind: Kind,
    pub(super) name: String,
    child: Child,
    status: Option<ExitStatus>,
    /// Earlier processes of this role in this session (0: the first is running).
    pub(super) incarnation: u32,
    /// The process died and a new one starts at this time.
    restart_at: Option<Instant>,
    /// The first episode id of an actor's current process.
    pub(super) first_episode: u64,
    /// The number this session's first process of the role was given: added to
    /// [`Self::incarnation`] it numbers each new process (its `--incarnation`, from which it
    /// draws its noise, or the recorder's `--segment`). Non-zero in a resumed run, whose
    /// processes draw other noise than the first run's and whose recording's segments
    /// follow the old ones.
    pub(super) number_base: u32,
    /// The current process's newest heartbeat (its start, before the first).
    last_beat: Instant,
    /// Why the supervisor killed the current process, if it did (it hung).
    killed_because: Option<String>,
    /// Its restarts are spent and its death did not fail the run (the recorder): no
    /// longer supervised.
    pub(super) given_up: bool,
    /// Files the current process could not write (its heartbeats say).
    write_failures: u32,
    /// Files its earlier processes could not write.
    write_failures_before: u64,
    /// [`Self::write_failures`] when last reported, and when.
    write_failures_reported: u64,
    write_warned_at: Option<Instant>,
}

impl Role {
    /// Starts the role's first process of this session, with `extra` arguments after its
    /// fixed ones (a resumed run's: where to go on from).
    pub(super) fn spawn(
        run_dir: &RunDir,
        kind: Kind,
        extra: &[String],
        number_base: u32,
    ) -> Result<Role> {
        let name = kind.name();
        let mut args = kind.args();
        args.extend_from_slice(extra);
        Ok(Role {
            kind,
            child: start(run_dir, &name, &args, number_base > 0)?,
            name,
            status: None,
            incarnation: 0,
            restart_at: None,
            first_episode: 0,
            number_base,
            last_beat: Instant::now(),
            killed_because: None,
            given_up: false,
            write_failures: 0,
            write_failures_before: 0,
            write_failures_reported: 0,
            write_warned_at: None,
        })
    }

    /// The number of the next process: its `--incarnation` or `--segment`.
    pub(super) fn next_number(&self) -> u32 {
        self.number_base + self.incarnation + 1
    }

    /// Starts the role's next process, with `extra` arguments after its fixed ones; its
    /// log goes on in the same file, after a line saying why.
    pub(super) fn respawn(&mut self, run_dir: &RunDir, extra: &[String]) -> Result<()> {
        // A log that cannot be written (a full disk) does not stop the restart.
        if let Ok(mut log) = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(run_dir.log(&self.name))
        {
            let _ = writeln!(
                log,
                "--- armrl: restart {} of {} ({}) ---",
                self.incarnation + 1,
                self.name,
                self.kind.restart_note()
            );
        }
        // The dead process's ports still hold places in the services: free them first.
        clean_stale_resources();
        let mut args = self.kind.args();
        args.extend_from_slice(extra);
        self.child = start(run_dir, &self.name, &args, true)?;
        self.status = None;
        self.restart_at = None;
        self.incarnation += 1;
        self.last_beat = Instant::now();
        self.killed_because = None;
        self.write_failures_before += u64::from(self.write_failures);
        self.write_failures = 0;
        Ok(())
    }

    pub(super) fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// The process ended badly, and no restart is scheduled yet.
    pub(super) fn newly_dead(&mut self) -> Option<ExitStatus> {
        if self.restart_at.is_some() || self.given_up {
            return None;
        }
        self.poll().filter(|s| !ended_well(s))
    }

    /// The process ended well (and is not waiting for a restart).
    pub(super) fn finished(&mut self) -> bool {
        self.restart_at.is_none() && self.poll().is_some_and(|s| ended_well(&s))
    }

    /// What ended the process: what the supervisor killed it for, or its exit status.
    pub(super) fn cause(&mut self, status: ExitStatus) -> String {
        self.killed_because
            .take()
            .unwrap_or_else(|| describe(status))
    }

    /// A restart is scheduled and due.
    pub(super) fn restart_due(&self) -> bool {
        self.restart_at.is_some_and(|t| Instant::now() >= t)
    }

    /// Notes a heartbeat of `kind`, `id`, `pid` if it is from this role's current process
    /// (a beat of a dead predecessor still in the queue must not keep its successor alive).
    pub(super) fn heard(&mut self, beat: &armrl_proto::Heartbeat) {
        if self.kind.beats_as(beat.kind, beat.id) && self.child.id() == beat.pid {
            self.last_beat = Instant::now();
            self.write_failures = self.write_failures.max(beat.write_failures);
        }
    }

    /// The count of [`Self::write_failures`] to report: at the first failure, then when it
    /// grew at most every [`Self::WRITE_WARNING_EVERY`].
    pub(super) fn new_write_failures(&mut self) -> Option<u64> {
        let n = self.write_failures();
        let due = self
            .write_warned_at
            .is_none_or(|t| t.elapsed() >= Self::WRITE_WARNING_EVERY);
        (n > self.write_failures_reported && due).then(|| {
            self.write_failures_reported = n;
            self.write_warned_at = Some(Instant::now());
            n
        })
    }

    /// Write failures after the first are reported at most this often.
    const WRITE_WARNING_EVERY: Duration = Duration::from_secs(30);

    /// Files this role's processes could not write so far (a full disk), its summary
    /// included.
    pub(super) fn write_failures(&self) -> u64 {
        let summary = self
            .status
            .is_some_and(|s| s.code() == Some(SummaryUnwritten::EXIT_CODE));
        self.write_failures_before + u64::from(self.write_failures) + u64::from(summary)
    }

    /// Counts the role as heard from now (its silence is measured from here).
    pub(super) fn heard_now(&mut self) {
        self.last_beat = Instant::now();
    }

    /// How long since the role's last heartbeat.
    pub(super) fn silent_for(&self) -> Duration {
        self.last_beat.elapsed()
    }

    /// Asks the process to stop (SIGTERM).
    pub(super) fn terminate(&self) {
        self.signal(libc::SIGTERM);
    }

    /// Kills the process, for `why`, and reaps it.
    pub(super) fn kill_and_reap(&mut self, why: String) {
        if self.poll().is_none() {
            self.killed_because = Some(why);
            self.kill_now();
        }
    }

    /// SIGKILL, then waits for the process's end.
    fn kill_now(&mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.wait().map(|s| self.status = Some(s));
    }

    /// Kills a process whose heartbeats stopped more than `timeout` ago.
    pub(super) fn kill_if_hung(&mut self, timeout: Duration) {
        if timeout.is_zero() || self.restart_at.is_some() || self.poll().is_some() {
            return;
        }
        let silent = self.silent_for();
        if silent > timeout {
            self.killed_because = Some(format!(
                "hung: no heartbeat for {:.1} s; killed",
                silent.as_secs_f64()
            ));
            self.signal(libc::SIGKILL);
        }
    }

    fn signal(&self, sig: libc::c_int) {
        if self.status.is_none() {
            // SAFETY: kill(2) on our own child's pid; it has not been reaped (no status
            // yet), so the pid is still its.
            unsafe {
                libc::kill(self.child.id() as libc::pid_t, sig);
            }
        }
    }

    /// Waits until `up` says the role is ready; the failure if it exits first, takes
    /// longer than `timeout`, or `stop` says the run is being stopped meanwhile.
    pub(super) fn wait_until_up(
        &mut self,
        timeout: Duration,
        stop: impl Fn() -> bool,
        mut up: impl FnMut() -> bool,
    ) -> Option<String> {
        let t0 = Instant::now();
        loop {
            if up() {
                return None;
            }
            if let Some(st) = self.poll() {
                return Some(format!(
                    "{} exited during start-up ({})",
                    self.name,
                    describe(st)
                ));
            }
            if t0.elapsed() > timeout || stop() {
                return Some(format!("{} did not come up", self.name));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

pub(super) fn describe(status: ExitStatus) -> String {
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
        .arg(run_dir.path())
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        // Own process group: a Ctrl-C in the terminal reaches only the supervisor, which
        // then stops the roles in order (actors, learner, replay).
        .process_group(0);
    // The child gets SIGTERM when the supervisor dies, so no role outlives its run. A
    // supervisor that died between the fork and the prctl would never send it: the child
    // then sees another parent and gives up before it becomes a role.
    let supervisor = std::process::id() as libc::pid_t;
    // SAFETY: the closure runs in the forked child before exec and calls only
    // async-signal-safe functions (prctl, getppid); it allocates nothing (an io::Error from
    // a raw OS code holds no heap data).
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != supervisor {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
    }
    cmd.spawn()
        .with_context(|| format!("cannot start role {name}"))
}

/// Stops the given roles: SIGTERM, wait up to `timeout` (or until `forced` says stop
/// now), then SIGKILL.
pub(super) fn stop(roles: &mut [&mut Role], timeout: Duration, forced: impl Fn() -> bool) {
    for r in roles.iter() {
        r.terminate();
    }
    let t0 = Instant::now();
    while roles.iter_mut().any(|r| r.poll().is_none()) {
        if t0.elapsed() > timeout || forced() {
            for r in roles.iter_mut() {
                if r.poll().is_none() {
                    armrl_proto::log_line!(
                        "armrl: {} did not stop within {:.1?}; killing it",
                        r.name,
                        timeout
                    );
                    r.kill_now();
                }
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Removes the shared-memory resources of iceoryx2 nodes whose process is gone.
pub(super) fn clean_stale_resources() -> usize {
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

/// What becomes of a role that died.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Verdict {
    /// Its restart is scheduled.
    Restarting,
    /// Its restarts are spent: why it failed.
    Spent(String),
}

/// The supervisor's record of deaths and restarts, printed as they happen.
pub(super) struct Deaths {
    pub(super) events: Vec<Death>,
    started: Instant,
    /// Leave a progress line being rewritten in place before printing.
    pub(super) newline_first: bool,
}

impl Deaths {
    pub(super) fn new(started: Instant) -> Self {
        Self {
            events: Vec::new(),
            started,
            newline_first: false,
        }
    }

    /// `role` ended with `status`: records it and schedules its restart under `policy`,
    /// or says that its restarts are spent.
    pub(super) fn record(
        &mut self,
        role: &mut Role,
        status: ExitStatus,
        policy: &RestartPolicy,
    ) -> Verdict {
        let cause = role.cause(status);
        let restart = role.incarnation < policy.max_restarts;
        self.events.push(Death {
            role: role.name.clone(),
            at_s: self.started.elapsed().as_secs_f64(),
            cause: cause.clone(),
            restarted: restart,
        });
        if restart {
            let wait = policy.backoff(role.incarnation + 1);
            armrl_proto::log_line!(
                "{}armrl: {} died ({cause}); restarting it in {:.1} s (restart {} of {})",
                if self.newline_first { "\n" } else { "" },
                role.name,
                wait.as_secs_f64(),
                role.incarnation + 1,
                policy.max_restarts
            );
            role.restart_at = Some(Instant::now() + wait);
            Verdict::Restarting
        } else {
            Verdict::Spent(format!(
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

    /// Restarts of the roles whose names start with `prefix`.
    pub(super) fn restarts(&self, prefix: &str) -> usize {
        self.events
            .iter()
            .filter(|d| d.restarted && d.role.starts_with(prefix))
            .count()
    }
}
