//! The replay process loop: drain steps from the actors into the ring, answer the learner's
//! sample requests as the rate limiter allows, publish the limiter's insert credit.
//!
//! The receiver polls and sleeps `idle_sleep_us` only when a whole pass found nothing to do.
//! A purely event-driven receiver would sleep on every message and pay the wake-up of an idle
//! core per step; a pure spin would take a core from the actors
//! and the learner on a 2-core machine. `armrl bench transport` measures both.

use crate::buffer::{InsertError, StepRing};
use crate::durable::{self, Durable, News};
use crate::log::{Commit, Kind, Record};
use crate::queue::{Fragment, FragmentQueue, QueueCounts, write_batch};
use crate::rate_limiter::SampleToInsertRatio;
use crate::sampler::UniformSampler;
use crate::snapshot;
use crate::{Config, Durability};
use armrl_proto::ipc::{self, IpcError};
use armrl_proto::{
    Algorithm, BatchHeader, BatchLayout, MAX_ACTORS, ReplayStatus, RunContext, Step, role_kind,
};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use serde::Serialize;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why the replay service stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Shared-memory setup failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A snapshot could not be written or read.
    #[error("{0}")]
    Snapshot(String),
    /// The write-ahead log could not be opened, or read back at a restore (damage other
    /// than a torn last record, a log that does not follow its snapshot): named with its
    /// file and offset; nothing of it was taken as data.
    #[error("armrl replay: {0}")]
    Log(String),
    /// A port operation failed while running.
    #[error("replay: {what} failed: {reason}")]
    Port {
        /// The operation.
        what: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
}

fn port_err(what: &'static str, e: impl std::fmt::Debug) -> ReplayError {
    ReplayError::Port {
        what,
        reason: format!("{e:?}"),
    }
}

/// What the replay service did, written to the run directory at the end.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplaySummary {
    /// Steps stored at the end.
    pub size: u64,
    /// Steps inserted.
    pub inserts_total: u64,
    /// Steps inserted from each actor id (only ids that sent anything are listed).
    pub inserts_per_actor: Vec<u64>,
    /// Steps refused.
    pub rejected_total: u64,
    /// The first refusal, as a message.
    pub first_rejection: Option<String>,
    /// Transitions sampled.
    pub samples_total: u64,
    /// Batches sent to the learner.
    pub batches_served: u64,
    /// Sample requests dropped unanswered because their learner had gone (it died).
    pub requests_abandoned: u64,
    /// Valid transitions in the ring at the end.
    pub transitions: u64,
    /// Steps lost: gaps in the actors' step counters (sent to a replay process that died
    /// after its last snapshot, or dropped by realtime actors), over the run.
    pub lost_total: u64,
    /// Steps lost per actor id (only ids that sent anything are listed).
    pub lost_per_actor: Vec<u64>,
    /// Steps refused as repeats of a step already accounted for, over the run (a sender
    /// that sent a step twice without marking it sent again: a fault).
    pub duplicates_total: u64,
    /// Steps marked sent again that replay already had (after a restart, the steps kept
    /// and sent again race those in flight), refused, by this process.
    pub resent_repeats_total: u64,
    /// Steps of keeping senders discarded past a gap, before the sender's stream was in
    /// order with this (restarted) process: they came again. By this process.
    pub out_of_order_total: u64,
    /// The snapshot this process started from.
    pub restored_from: Option<PathBuf>,
    /// Snapshots written by this process.
    pub snapshots: u64,
    /// Seconds the last snapshot took to write (on its own thread while replay goes on, but
    /// for the stop's).
    pub snapshot_s: f64,
    /// The longest replay stopped for a periodic snapshot, s: the copy of the ring (its
    /// steps and index; the frames are shared copy-on-write), or the whole write with
    /// [`Persist::background`] off. (The stop's snapshot, written once the actors are
    /// stopped, is not counted.)
    pub snapshot_pause_s: f64,
    /// Snapshots that could not be written (a full disk): each left the previous snapshot
    /// intact, and replay went on.
    pub snapshot_failures: u64,
    /// Why the last of them failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub snapshot_error: Option<String>,
    /// The queue table's counts (PPO runs): transitions built, fragments in and out,
    /// fragments dropped as too old for the learner, breaks in the actors' streams.
    pub queue: Option<QueueCounts>,
    /// Fragments still queued or being filled at the end (PPO runs; kept in the
    /// snapshot, so a resumed run's queue goes on from them).
    pub queue_left: Option<u64>,
    /// When steps were acknowledged: `log` (once in the write-ahead log on disk) or `none`
    /// (once received).
    pub durability: String,
    /// Bytes of steps this process wrote to the log.
    pub log_bytes: u64,
    /// Times the log became durable further (groups synced; groups that finish between two
    /// looks count once).
    pub log_syncs: u64,
    /// Writes of the log that failed (a full disk) and were tried again until they went
    /// through; acknowledgements waited meanwhile.
    pub log_failures: u64,
    /// Why the last of them failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log_error: Option<String>,
    /// Records of the log this process read back at its start (those after its snapshot),
    /// and the steps they held.
    pub restored_log_records: u64,
    /// See `restored_log_records`.
    pub restored_log_steps: u64,
    /// Seconds this process took to restore its snapshot and its log.
    pub restore_s: f64,
    /// The torn last record of the log this process cut at its start (a crash during its
    /// write: never acknowledged): its segment, offset and bytes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub torn_log: Option<String>,
}

/// Fragments taken for a learner that went away go back to the front of the queue, for the
/// next one: none is lost.
fn give_back(queue: &mut Option<FragmentQueue>, fragments: Option<Vec<Fragment>>) {
    if let (Some(q), Some(f)) = (queue.as_mut(), fragments) {
        q.give_back(f);
    }
}

/// Where replay keeps its snapshots, and how it writes them.
#[derive(Debug, Clone)]
pub struct Persist {
    /// The snapshot file (`None`: no snapshots).
    pub snapshot: Option<PathBuf>,
    /// Start from the snapshot there, if there is one (a restart or a resumed run).
    pub restore: bool,
    /// Write the periodic snapshots on a thread of their own from a copy of the ring, replay
    /// going on meanwhile (the default); off, replay waits for each (the baseline of
    /// `armrl bench snapshot`).
    pub background: bool,
}

/// What replay does with a step, by its actor's counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    /// Taken in (a gap before it counted lost).
    Accept,
    /// A step already accounted for: refused (a duplicate, or a repeat its sender marked as
    /// sent again, counted apart).
    Repeat,
    /// A step past a gap from a sender that keeps its steps, before its stream is in order
    /// with this replay process again: discarded, it comes again.
    Ahead,
}

/// Per actor id, whether its stream is in order with this replay process: a restarted
/// replay discards a keeping sender's steps past a gap until it is (see
/// [`armrl_proto::step_flags::KEEPS`]).
#[derive(Debug, Clone, Copy)]
struct InOrder {
    actors: [bool; MAX_ACTORS],
    /// Reading the log back: every step was accepted when it was written.
    restoring: bool,
}

impl InOrder {
    /// A replay process's start: no actor's stream in order with it yet.
    fn new() -> Self {
        Self {
            actors: [false; MAX_ACTORS],
            restoring: false,
        }
    }
}

/// Per-process counts of the verdicts other than `Accept`'s plain case.
#[derive(Debug, Clone, Copy, Default)]
struct Refusals {
    out_of_order: u64,
    resent_repeats: u64,
}

/// Accounts for each actor id's steps by their counter: a gap is lost steps, a repeat a
/// duplicate (or a repeat expected, of a step marked sent again), a keeping sender's step
/// past a gap out of order until its stream is in order.
fn account(
    counts: &mut snapshot::Counts,
    order: &mut InOrder,
    refusals: &mut Refusals,
    actor: usize,
    step: &Step,
) -> Verdict {
    use armrl_proto::step_flags::{KEEPS, RESENT};
    let expected = counts.next_seq[actor];
    let ahead = step.seq.wrapping_sub(expected as u32) as i32;
    let resent = step.flags & RESENT != 0;
    if ahead < 0 {
        match resent {
            true => refusals.resent_repeats += 1,
            false => counts.duplicates += 1,
        }
        return Verdict::Repeat;
    }
    let declared = if resent {
        step.lead.min(ahead as u32)
    } else {
        0
    };
    let in_order = order.restoring || order.actors[actor] || ahead == 0 || resent;
    if ahead as u32 > declared && step.flags & KEEPS != 0 && !in_order {
        refusals.out_of_order += 1;
        return Verdict::Ahead;
    }
    order.actors[actor] = true;
    counts.lost += ahead as u64;
    counts.lost_per_actor[actor] += ahead as u64;
    counts.next_seq[actor] = expected + ahead as u64 + 1;
    Verdict::Accept
}

/// The payload of a queue record ([`Kind::Taken`], [`Kind::Stale`]): fragments handed out
/// and the learner's oldest weights version.
fn queue_payload(n: u32, min_version: u32) -> [u8; 8] {
    let mut b = [0; 8];
    b[..4].copy_from_slice(&n.to_le_bytes());
    b[4..].copy_from_slice(&min_version.to_le_bytes());
    b
}

/// See [`queue_payload`].
fn queue_record(payload: &[u8]) -> Option<(u32, u32)> {
    let b: [u8; 8] = payload.try_into().ok()?;
    Some((
        u32::from_le_bytes(b[..4].try_into().ok()?),
        u32::from_le_bytes(b[4..].try_into().ok()?),
    ))
}

/// Deletes the log's segments in `dir` (a log that no snapshot names any more).
fn remove_segments(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.extension().is_some_and(|e| e == "wal") {
            let _ = std::fs::remove_file(&path);
        }
    }
}

type PendingRequest = ActiveRequest<ipc::Ipc, armrl_proto::SampleRequest, (), [f32], BatchHeader>;

/// The ring's counts as a snapshot stores them, with the log's position it covers up to (a
/// new segment of the log starts there).
fn snapshot_counts(
    counts: &mut snapshot::Counts,
    limiter: &SampleToInsertRatio,
    summary: &ReplaySummary,
    log: Option<&mut Durable>,
) -> snapshot::Counts {
    counts.inserts = limiter.inserts();
    counts.samples = limiter.samples();
    counts.rejected = summary.rejected_total;
    if let Some(log) = log {
        counts.log_id = log.log_id();
        counts.log_lsn = log.roll();
    }
    counts.clone()
}

/// Accounts for a snapshot written (or not: a full disk) in `took`. A snapshot that cannot
/// be written leaves the previous one intact; it is reported in the log, the summary and to
/// the supervisor (the heartbeat's count), and replay goes on.
fn snapshot_written(
    written: Result<(), String>,
    took: Duration,
    summary: &mut ReplaySummary,
    heart: &mut ipc::Heart,
) -> bool {
    match written {
        Ok(()) => {
            summary.snapshots += 1;
            summary.snapshot_s = took.as_secs_f64();
            true
        }
        Err(e) => {
            summary.snapshot_failures += 1;
            heart.write_failed();
            tracing::warn!(
                "armrl replay: {e}; replay goes on, the previous snapshot stays ({} failed so far)",
                summary.snapshot_failures
            );
            summary.snapshot_error = Some(e);
            false
        }
    }
}

/// What a snapshot is taken of: the ring, PPO's queue, the counts, and the log to roll.
struct Parts<'r> {
    ring: &'r StepRing,
    queue: Option<&'r FragmentQueue>,
    counts: &'r mut snapshot::Counts,
    limiter: &'r SampleToInsertRatio,
    summary: &'r mut ReplaySummary,
    log: Option<&'r mut Durable>,
}

/// Writes a snapshot of the ring, the queue and the counts now, if `persist` names a file;
/// replay waits meanwhile (the stop's snapshot, or [`Persist::background`] off); the log's
/// segments it covers are then deleted. Gives how long it took.
fn write_snapshot(persist: &Persist, parts: Parts, heart: &mut ipc::Heart) -> Duration {
    let Some(path) = &persist.snapshot else {
        return Duration::ZERO;
    };
    let t0 = Instant::now();
    let Parts {
        ring,
        queue,
        counts,
        limiter,
        summary,
        mut log,
    } = parts;
    let counts = snapshot_counts(counts, limiter, summary, log.as_deref_mut());
    let written = snapshot::write(path, ring, queue, &counts);
    let took = t0.elapsed();
    if snapshot_written(written, took, summary, heart)
        && let Some(log) = log
    {
        log.forget_below(counts.log_lsn);
    }
    took
}

/// A snapshot being written on its own thread from a copy of the ring (its frames shared
/// copy-on-write), while replay goes on.
struct Writing {
    thread: std::thread::JoinHandle<Result<(), String>>,
    started: Instant,
    /// The log's position the snapshot covers up to.
    log_lsn: u64,
}

impl Writing {
    /// Starts writing a snapshot of the ring as it is now, if `persist` names a file;
    /// replay waits only for the copy.
    fn start(persist: &Persist, parts: Parts) -> Option<Self> {
        let path = persist.snapshot.clone()?;
        let started = Instant::now();
        let Parts {
            ring,
            queue,
            counts,
            limiter,
            summary,
            log,
        } = parts;
        let counts = snapshot_counts(counts, limiter, summary, log);
        let copy = ring.clone();
        let queue = queue.cloned();
        summary.snapshot_pause_s = summary
            .snapshot_pause_s
            .max(started.elapsed().as_secs_f64());
        let log_lsn = counts.log_lsn;
        let thread = std::thread::Builder::new()
            .name("armrl-snapshot".into())
            .spawn(move || snapshot::write(&path, &copy, queue.as_ref(), &counts));
        match thread {
            Ok(thread) => Some(Self {
                thread,
                started,
                log_lsn,
            }),
            Err(e) => {
                tracing::warn!(
                    "armrl replay: cannot start the snapshot thread ({e}); this snapshot is skipped"
                );
                None
            }
        }
    }

    /// Waits for the snapshot to be written and accounts for it; the log's segments it
    /// covers are then deleted.
    fn finish(
        self,
        summary: &mut ReplaySummary,
        heart: &mut ipc::Heart,
        log: Option<&mut Durable>,
    ) {
        let written = self
            .thread
            .join()
            .unwrap_or_else(|_| Err("the snapshot thread panicked".into()));
        if snapshot_written(written, self.started.elapsed(), summary, heart)
            && let Some(log) = log
        {
            log.forget_below(self.log_lsn);
        }
    }
}

/// The replay process's ports.
struct Ports {
    /// The actors' steps.
    steps: Subscriber<ipc::Ipc, [u8], armrl_proto::Step>,
    /// Replay's status (counts, insert credit, acknowledgements) to the actors and the
    /// supervisor.
    status: Publisher<ipc::Ipc, ReplayStatus, ()>,
    /// The learner's sample requests.
    server: Server<ipc::Ipc, armrl_proto::SampleRequest, (), [f32], BatchHeader>,
    /// The heartbeat.
    heart: ipc::Heart,
    // Last: the ports above are dropped before their node.
    _node: Node<ipc::Ipc>,
}

impl Ports {
    /// The heartbeat first (restoring a large snapshot takes a while), then the run's steps,
    /// status and sample services; batches up to `max_layout`.
    fn open(ctx: &RunContext, max_layout: &BatchLayout) -> Result<Self, ReplayError> {
        let node = ipc::node(&format!("armrl-replay-{}", ctx.run_id))?;
        let heart = ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::REPLAY, 0)?;
        let steps_svc = ipc::steps_service(&node, &ctx.run_id, &ctx.shape)?;
        let status_svc = ipc::replay_status_service(&node, &ctx.run_id, &ctx.shape)?;
        let sample_svc = ipc::sample_service(&node, &ctx.run_id, &ctx.shape, ctx.algorithm)?;
        let steps = steps_svc
            .subscriber_builder()
            .buffer_size(ctx.shape.step_buffer)
            .create()
            .map_err(|e| IpcError::port("subscriber", "steps", e))?;
        let status = status_svc
            .publisher_builder()
            .create()
            .map_err(|e| IpcError::port("publisher", "replay-status", e))?;
        let server = sample_svc
            .server_builder()
            .initial_max_slice_len(max_layout.len())
            .max_loaned_responses_per_request(1)
            .create()
            .map_err(|e| IpcError::port("server", "sample", e))?;
        Ok(Self {
            steps,
            status,
            server,
            heart,
            _node: node,
        })
    }
}

/// The largest batch a run's learner asks for: PPO's whole batches of fragments from the
/// queue, or the uniform table's transitions (with their frames, for visual tasks).
fn max_layout(ctx: &RunContext) -> BatchLayout {
    match ctx.algorithm {
        Algorithm::Ppo => {
            BatchLayout::on_policy(ctx.batch_size, ctx.spec.obs_dim, ctx.spec.action_dim)
        }
        Algorithm::Sac => BatchLayout {
            frame_bytes: ctx.spec.frame.bytes(),
            frame_stack: ctx.frame_stack,
            ..BatchLayout::uniform(ctx.batch_size, ctx.spec.obs_dim, ctx.spec.action_dim)
        },
    }
}

/// What replay holds and counts: the ring (or PPO's queue), the rate limiter, the sampler,
/// the requests waiting for credit, and when it last published its status and its snapshot.
struct Replay<'a> {
    ctx: &'a RunContext,
    persist: &'a Persist,
    ring: StepRing,
    /// PPO's queue of trajectory fragments in place of the uniform table's ring.
    queue: Option<FragmentQueue>,
    counts: snapshot::Counts,
    limiter: SampleToInsertRatio,
    sampler: UniformSampler,
    summary: ReplaySummary,
    max_layout: BatchLayout,
    /// A new value per process: actors learn from it that replay restarted.
    epoch: u64,
    pending: VecDeque<PendingRequest>,
    last_status: Instant,
    status_dirty: bool,
    writing: Option<Writing>,
    last_snapshot: Instant,
    snapshot_every: Option<Duration>,
    /// The write-ahead log (`durability: log` with snapshots): acknowledgements wait for it.
    log: Option<Durable>,
    order: InOrder,
    refusals: Refusals,
}

impl<'a> Replay<'a> {
    /// An empty replay, or the one `persist` restores from its snapshot.
    fn open(
        config: &'a Config,
        ctx: &'a RunContext,
        seed: u64,
        gamma: f32,
        persist: &'a Persist,
    ) -> Result<Self, ReplayError> {
        let queue = (ctx.algorithm == Algorithm::Ppo).then(|| {
            FragmentQueue::new(
                ctx.fragment_steps,
                config.queue_fragments,
                ctx.spec.obs_dim,
                ctx.spec.action_dim,
            )
        });
        let mut queue = queue;
        let t0 = Instant::now();
        let mut summary = ReplaySummary::default();
        let restore = persist
            .snapshot
            .as_ref()
            .filter(|p| persist.restore && p.exists());
        let (ring, counts) = match restore {
            Some(path) => {
                let (ring, counts) = snapshot::read(
                    path,
                    config.capacity,
                    ctx.spec.obs_dim,
                    ctx.spec.action_dim,
                    ctx.spec.frame.bytes(),
                    queue.as_mut(),
                )
                .map_err(ReplayError::Snapshot)?;
                tracing::info!(
                    "armrl replay: restored {} steps ({} inserted so far) from {}",
                    ring.len(),
                    counts.inserts,
                    path.display()
                );
                summary.restored_from = Some(path.clone());
                (ring, counts)
            }
            None => (
                StepRing::with_frames(
                    config.capacity,
                    ctx.spec.obs_dim,
                    ctx.spec.action_dim,
                    ctx.spec.frame.bytes(),
                ),
                snapshot::Counts::default(),
            ),
        };
        let limiter =
            SampleToInsertRatio::resume(config.rate_limiter(), counts.inserts, counts.samples);
        let sampler = UniformSampler::new(seed).with_n_step(crate::NStep {
            steps: config.n_step.max(1),
            gamma,
        });
        summary.rejected_total = counts.rejected;
        let epoch = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_nanos() as u64)
            ^ u64::from(std::process::id());
        let mut replay = Self {
            ctx,
            persist,
            ring,
            queue,
            counts,
            limiter,
            sampler,
            summary,
            max_layout: max_layout(ctx),
            epoch,
            pending: VecDeque::new(),
            last_status: Instant::now(),
            status_dirty: true,
            writing: None,
            last_snapshot: Instant::now(),
            snapshot_every: (config.snapshot_every_s > 0.0)
                .then(|| Duration::from_secs_f64(config.snapshot_every_s)),
            log: None,
            order: InOrder::new(),
            refusals: Refusals::default(),
        };
        if let Some(path) = &persist.snapshot {
            replay.open_log(config, path)?;
        }
        replay.summary.durability = match replay.log {
            Some(_) => "log",
            None => "none",
        }
        .into();
        replay.summary.restore_s = t0.elapsed().as_secs_f64();
        Ok(replay)
    }

    /// Reads back the log after the restored snapshot (if it names one), then opens the log
    /// that goes on from there (`durability: log`). A new log is named by a snapshot before
    /// anything is acknowledged from it; a log left by `durability: log` is read back even if
    /// the run now says `none` (what it acknowledged is not dropped), then retired.
    fn open_log(&mut self, config: &Config, snapshot_path: &Path) -> Result<(), ReplayError> {
        let dir = snapshot_path.with_file_name("log");
        let log_err = |e: crate::log::LogError| ReplayError::Log(e.to_string());
        let mut lsn = 0;
        if self.counts.log_id != 0 {
            let hint = |e: ReplayError| {
                ReplayError::Log(format!(
                    "{}; replay stops rather than read damage as steps (to go on from the snapshot alone, losing the steps the log held after it, remove {})",
                    e.to_string().trim_start_matches("armrl replay: "),
                    dir.display()
                ))
            };
            let (replayed, said) = durable::recover(&dir, self.counts.log_id, self.counts.log_lsn)
                .map_err(log_err)
                .map_err(hint)?;
            for line in said {
                tracing::info!("armrl replay: {line}");
            }
            if let Some(t) = &replayed.torn {
                self.summary.torn_log = Some(format!(
                    "{}: a torn last record at offset {} ({} bytes, never acknowledged) was cut",
                    t.path.display(),
                    t.offset,
                    t.bytes
                ));
            }
            self.apply_log(&replayed.records).map_err(hint)?;
            lsn = replayed.end_lsn;
        }
        let wanted = config.durability == Durability::Log;
        if wanted != (self.counts.log_id != 0) {
            // A snapshot that names the new log (or none) before the old segments go.
            self.counts.log_id = if wanted { durable::new_log_id() } else { 0 };
            self.counts.log_lsn = 0;
            lsn = 0;
            let counts = snapshot_counts(&mut self.counts, &self.limiter, &self.summary, None);
            snapshot::write(snapshot_path, &self.ring, self.queue.as_ref(), &counts)
                .map_err(ReplayError::Snapshot)?;
            remove_segments(&dir);
        }
        if wanted {
            let commit = Commit {
                interval: Duration::from_secs_f64(config.log_commit_ms / 1000.0),
                ..Commit::default()
            };
            let log = Durable::open(
                &dir,
                self.counts.log_id,
                lsn,
                commit,
                self.counts.next_seq,
                self.limiter.samples(),
            )
            .map_err(log_err)?;
            self.log = Some(log);
        }
        Ok(())
    }

    /// Applies the log's records after the snapshot, as they were applied when they were
    /// written: the steps through [`Self::accept`], the queue's stale drops and hand-outs,
    /// the limiter's samples. A record that does not apply as it did (the log does not
    /// follow its snapshot) is refused.
    fn apply_log(&mut self, records: &[Record]) -> Result<(), ReplayError> {
        let before: u64 = self.counts.next_seq.iter().sum();
        let mut samples = self.limiter.samples();
        self.order.restoring = true;
        let applied = self.apply_records(records, &mut samples);
        self.order = InOrder::new();
        applied?;
        self.limiter =
            SampleToInsertRatio::resume(*self.limiter.params(), self.limiter.inserts(), samples);
        self.summary.restored_log_records = records.len() as u64;
        self.summary.restored_log_steps = self.counts.next_seq.iter().sum::<u64>() - before;
        Ok(())
    }

    fn apply_records(&mut self, records: &[Record], samples: &mut u64) -> Result<(), ReplayError> {
        for r in records {
            let refuse = |what: &str| {
                ReplayError::Log(format!(
                    "the record at log position {} ({:?}) {what}: the log does not follow its snapshot",
                    r.lsn, r.kind
                ))
            };
            match r.kind {
                Kind::Steps => {
                    let (header, payload) =
                        durable::sample_of(&r.payload).ok_or_else(|| refuse("is too short"))?;
                    if !self.accept(&header, payload) {
                        return Err(refuse("holds steps the snapshot already counts"));
                    }
                }
                Kind::Counts => {
                    *samples =
                        durable::samples_of(&r.payload).ok_or_else(|| refuse("is misshapen"))?;
                }
                Kind::Stale | Kind::Taken => {
                    let (n, min_version) =
                        queue_record(&r.payload).ok_or_else(|| refuse("is misshapen"))?;
                    let q = self
                        .queue
                        .as_mut()
                        .ok_or_else(|| refuse("is of a queue table this run has not"))?;
                    if r.kind == Kind::Stale {
                        q.drop_stale(min_version);
                    } else if q.pop(n as usize, min_version).is_none() {
                        return Err(refuse("hands out fragments the queue has not"));
                    }
                }
                Kind::GivenBack => return Err(refuse("is of a kind this replay never writes")),
            }
        }
        Ok(())
    }

    /// Takes in one sample of the steps service (its `header` and `payload`, see
    /// [`armrl_proto::steps_of`]): whether it moved an actor's counter (it then goes to the
    /// log; a sample of repeats only changes nothing a restore needs).
    fn accept(&mut self, header: &Step, payload: &[u8]) -> bool {
        // One step, or a batch of state steps (see `armrl_proto::steps_of`).
        let steps = match armrl_proto::steps_of(header, payload) {
            Ok(steps) => steps,
            Err(e) => {
                // Its steps' counters are not readable: they count as lost when the
                // actor's next step arrives.
                self.summary.rejected_total += 1;
                self.summary
                    .first_rejection
                    .get_or_insert_with(|| e.to_string());
                return false;
            }
        };
        let mut counted = false;
        for (step, frame) in steps {
            let actor = step.actor_id as usize;
            if actor < MAX_ACTORS {
                match account(
                    &mut self.counts,
                    &mut self.order,
                    &mut self.refusals,
                    actor,
                    &step,
                ) {
                    Verdict::Accept => {}
                    // Out of order: it comes again.
                    Verdict::Ahead => continue,
                    Verdict::Repeat if step.flags & armrl_proto::step_flags::RESENT != 0 => {
                        continue;
                    }
                    Verdict::Repeat => {
                        // A repeat of a step already accounted for: refused, not stored twice.
                        self.summary.rejected_total += 1;
                        if self.summary.first_rejection.is_none() {
                            self.summary.first_rejection = Some(format!(
                                "step {} of actor {actor} (counter {}) arrived again",
                                step.t, step.seq
                            ));
                        }
                        continue;
                    }
                }
            }
            counted |= actor < MAX_ACTORS;
            let inserted = match self.queue.as_mut() {
                Some(q) => q.insert(&step),
                None => self.ring.insert_with_frame(&step, frame),
            };
            match inserted {
                Ok(()) => {
                    self.limiter.on_insert();
                    self.counts.per_actor[actor] += 1;
                }
                Err(e) => {
                    self.summary.rejected_total += 1;
                    if self.summary.first_rejection.is_none() {
                        self.summary.first_rejection = Some(e.to_string());
                    }
                    // A misshapen step from a valid actor id still counts as received, so
                    // the actor's wait for its acknowledgement ends.
                    if !matches!(e, InsertError::ActorId { .. }) {
                        self.counts.per_actor[actor] += 1;
                    }
                }
            }
        }
        counted
    }

    /// Takes what the actors sent, into the ring or the queue; whether anything came.
    fn take_steps(&mut self, ports: &Ports) -> Result<bool, ReplayError> {
        let mut busy = false;
        // Steps: copy out of shared memory at once, so the actors' buffers stay free.
        for _ in 0..4096 {
            let Some(sample) = ports
                .steps
                .receive()
                .map_err(|e| port_err("receive step", e))?
            else {
                break;
            };
            busy = true;
            self.status_dirty = true;
            let (header, payload) = (sample.user_header(), sample.payload());
            if self.accept(header, payload)
                && let Some(log) = self.log.as_mut()
            {
                log.steps(header, payload);
            }
        }
        if let Some(log) = self.log.as_mut() {
            log.mark(&self.counts.next_seq, self.limiter.samples());
        }
        Ok(busy)
    }

    /// Answers the learner's sample requests in arrival order as the limiter allows;
    /// whether any arrived or was answered.
    fn serve_samples(&mut self, ports: &Ports) -> Result<bool, ReplayError> {
        let mut busy = false;
        // Sample requests, served in arrival order as the limiter allows.
        while let Some(request) = ports
            .server
            .receive()
            .map_err(|e| port_err("receive request", e))?
        {
            self.pending.push_back(request);
            busy = true;
        }
        while let Some(request) = self.pending.front() {
            let n = request.batch_size as usize;
            if n == 0 || n > self.ctx.batch_size {
                // A malformed request: answer nothing and drop it, which closes the stream.
                self.pending.pop_front();
                continue;
            }
            if !request.is_connected() {
                // Its learner is gone (it died and is being restarted): nobody to answer.
                self.pending.pop_front();
                self.summary.requests_abandoned += 1;
                continue;
            }
            let layout = BatchLayout {
                batch_size: n,
                ..self.max_layout
            };
            // The queue hands out whole fragments, once each; the uniform table samples as
            // its rate limiter allows.
            let min_version = request.min_weights_version;
            let fragments = match self.queue.as_mut() {
                Some(q) => {
                    let t = q.fragment_steps();
                    if !n.is_multiple_of(t) {
                        self.pending.pop_front();
                        continue;
                    }
                    // Stale fragments dropped are in the log, as the fragments handed out.
                    if q.drop_stale(min_version) > 0
                        && let Some(log) = self.log.as_mut()
                    {
                        log.record(Kind::Stale, &queue_payload(0, min_version));
                    }
                    match q.pop(n / t, min_version) {
                        Some(f) => Some(f),
                        None => break,
                    }
                }
                None => {
                    if !self.limiter.can_sample(n as u64) || self.ring.num_transitions() == 0 {
                        break;
                    }
                    None
                }
            };
            let request = self.pending.pop_front().expect("front exists");
            let mut response = match request.loan_slice(layout.len()) {
                Ok(r) => r,
                // The learner went away between the check and the loan.
                Err(_) if !request.is_connected() => {
                    self.summary.requests_abandoned += 1;
                    give_back(&mut self.queue, fragments);
                    continue;
                }
                Err(e) => return Err(port_err("loan batch", e)),
            };
            match &fragments {
                Some(f) => {
                    let payload = response.payload_mut();
                    let [o, a, r, d, x] = layout.ranges();
                    let [l, e] = layout.behaviour_ranges();
                    let (head, rest) = payload.split_at_mut(l.start);
                    let (logp, rest) = rest.split_at_mut(l.len());
                    let end = &mut rest[..e.len()];
                    let (obs, head) = head.split_at_mut(o.end);
                    let (act, head) = head.split_at_mut(a.len());
                    let (rew, head) = head.split_at_mut(r.len());
                    let (disc, head) = head.split_at_mut(d.len());
                    let next = &mut head[..x.len()];
                    write_batch(f, [obs, act, rew, disc, next, logp, end]);
                }
                None => {
                    // The ring holds a transition (checked above): the batch is filled.
                    self.sampler
                        .sample_into(&self.ring, &layout, response.payload_mut());
                }
            }
            let size = match &self.queue {
                Some(q) => (q.ready() * q.fragment_steps()) as u64,
                None => self.ring.len() as u64,
            };
            *response.user_header_mut() = BatchHeader {
                seq: request.seq,
                batch_size: n as u32,
                obs_dim: layout.obs_dim as u32,
                action_dim: layout.action_dim as u32,
                frame_stack: layout.frame_stack as u32,
                replay_size: size,
                inserts_total: self.limiter.inserts(),
                frame_bytes: layout.frame_bytes as u32,
                behaviour: u32::from(layout.behaviour),
                obs_stats: u32::from(layout.obs_stats),
                reserved: 0,
            };
            if let Err(e) = response.send() {
                if request.is_connected() {
                    return Err(port_err("send batch", e));
                }
                self.summary.requests_abandoned += 1;
                give_back(&mut self.queue, fragments);
                continue;
            }
            // Fragments handed out leave the queue for good: a restore takes them out too
            // (a crash before this record is durable hands them out again, to a learner
            // that has moved past their weights version: dropped as stale then).
            if let (Some(f), Some(log)) = (&fragments, self.log.as_mut()) {
                log.record(Kind::Taken, &queue_payload(f.len() as u32, min_version));
            }
            // Counted once delivered: a batch its learner never got is not a sample.
            self.limiter.on_sample(n as u64);
            self.summary.batches_served += 1;
            busy = true;
            self.status_dirty = true;
        }
        Ok(busy)
    }

    /// Publishes the status when it changed (at most every 200 µs) and every 100 ms anyway.
    fn publish_status(&mut self, ports: &Ports) -> Result<(), ReplayError> {
        // Fresh credit matters to actors in simulation mode; a heartbeat keeps late
        // subscribers and the supervisor informed when nothing changes.
        let since_status = self.last_status.elapsed();
        if (self.status_dirty && since_status >= Duration::from_micros(200))
            || since_status >= Duration::from_millis(100)
        {
            let mut status = ReplayStatus::zeroed();
            status.size = match &self.queue {
                Some(q) => (q.ready() * q.fragment_steps()) as u64,
                None => self.ring.len() as u64,
            };
            status.inserts_total = self.limiter.inserts();
            status.samples_total = self.limiter.samples();
            status.rejected_total = self.summary.rejected_total;
            status.insert_credit = match &self.queue {
                Some(q) => q.insert_credit(),
                None => self.limiter.insert_credit(),
            };
            status.inserts_per_actor = self.counts.per_actor;
            // Acknowledged: durable (with the log), or received.
            status.next_seq_per_actor = match &self.log {
                Some(log) => log.acked(),
                None => self.counts.next_seq,
            };
            status.received_seq_per_actor = self.counts.next_seq;
            status.lost_total = self.counts.lost;
            status.epoch = self.epoch;
            ports
                .status
                .send_copy(status)
                .map_err(|e| port_err("publish status", e))?;
            ports
                .status
                .update_connections()
                .map_err(|e| port_err("update connections", e))?;
            self.last_status = Instant::now();
            self.status_dirty = false;
        }
        Ok(())
    }

    /// Takes the log's news: acknowledgements that moved (the status goes out), a log that
    /// cannot be written (a full disk: said once per failure, counted, and told to the
    /// supervisor) or is written again.
    fn commit_log(&mut self, heart: &mut ipc::Heart) {
        let Some(log) = self.log.as_mut() else {
            return;
        };
        let (moved, news) = log.pump();
        self.status_dirty |= moved;
        for n in news {
            match n {
                News::Failing(e) => {
                    self.summary.log_failures += 1;
                    heart.write_failed();
                    tracing::warn!(
                        "armrl replay: cannot write its log ({e}): acknowledgements wait until it can; replay goes on taking steps, the actors wait at their bound of steps not yet acknowledged"
                    );
                    self.summary.log_error = Some(e);
                }
                News::Recovered(after_s) => {
                    tracing::info!("armrl replay: its log is written again after {after_s:.1} s");
                }
                News::Segment(e) => {
                    tracing::warn!("armrl replay: {e}; the log goes on in its current segment");
                }
            }
        }
    }

    /// The parts a snapshot is taken of.
    fn parts(&mut self) -> Parts<'_> {
        Parts {
            ring: &self.ring,
            queue: self.queue.as_ref(),
            counts: &mut self.counts,
            limiter: &self.limiter,
            summary: &mut self.summary,
            log: self.log.as_mut(),
        }
    }

    /// Whether the log since the last snapshot holds more than the ring (at least 256 MiB):
    /// a snapshot is then due whatever the period, so that the log on disk (and a restore's
    /// reading of it) stays within the snapshot's size.
    fn log_outgrew_snapshot(&self) -> bool {
        let Some(log) = &self.log else {
            return false;
        };
        let step = (size_of::<Step>() + self.ctx.spec.frame.bytes()) as u64;
        let ring = match &self.queue {
            Some(q) => ((q.ready() + q.open()) * q.fragment_steps()) as u64 * step,
            None => self.ring.len() as u64 * step,
        };
        log.since_roll() > ring.max(256 << 20)
    }

    /// Accounts for a background snapshot that finished, and starts (or writes) the next
    /// when it is due (its period passed, or the log outgrew it).
    fn snapshot_if_due(&mut self, heart: &mut ipc::Heart) {
        if self
            .writing
            .as_ref()
            .is_some_and(|w| w.thread.is_finished())
        {
            let w = self.writing.take().expect("checked");
            w.finish(&mut self.summary, heart, self.log.as_mut());
        }
        let timed = self
            .snapshot_every
            .is_some_and(|every| self.last_snapshot.elapsed() >= every);
        if self.writing.is_none() && (timed || self.log_outgrew_snapshot()) {
            match self.persist.background {
                true => self.writing = Writing::start(self.persist, self.parts()),
                false => {
                    let persist = self.persist;
                    let took = write_snapshot(persist, self.parts(), heart);
                    self.summary.snapshot_pause_s =
                        self.summary.snapshot_pause_s.max(took.as_secs_f64());
                }
            }
            self.last_snapshot = Instant::now();
        }
    }

    /// The stop's snapshot and the counts.
    fn finish(mut self, heart: &mut ipc::Heart) -> ReplaySummary {
        // The stop's snapshot: a resumed run goes on from here, nothing lost.
        if let Some(w) = self.writing.take() {
            w.finish(&mut self.summary, heart, self.log.as_mut());
        }
        let persist = self.persist;
        write_snapshot(persist, self.parts(), heart);
        if let Some(log) = self.log.take() {
            self.summary.log_bytes = log.bytes;
            self.summary.log_syncs = log.syncs;
            // Dropped: the writer deletes the segments the snapshot covers, then ends.
        }
        self.summary.size = self.ring.len() as u64;
        self.summary.inserts_total = self.limiter.inserts();
        self.summary.samples_total = self.limiter.samples();
        self.summary.transitions = self.ring.num_transitions() as u64;
        self.summary.lost_total = self.counts.lost;
        self.summary.duplicates_total = self.counts.duplicates;
        self.summary.out_of_order_total = self.refusals.out_of_order;
        self.summary.resent_repeats_total = self.refusals.resent_repeats;
        let used = self
            .counts
            .per_actor
            .iter()
            .rposition(|&n| n > 0)
            .map_or(0, |i| i + 1);
        self.summary.inserts_per_actor = self.counts.per_actor[..used].to_vec();
        if let Some(q) = &self.queue {
            self.summary.queue = Some(q.counts());
            self.summary.queue_left = Some((q.ready() + q.open()) as u64);
        }
        self.summary.lost_per_actor = self.counts.lost_per_actor[..used].to_vec();
        self.summary
    }
}

/// Restores replay from `persist`'s snapshot and its log as a restarted replay would, and
/// gives its summary (`restore_s`, `restored_log_records`, `restored_log_steps`): for
/// `armrl bench durability`'s recovery time. No ports are opened; the log is left going on
/// from where it ended.
pub fn restore(
    config: &Config,
    ctx: &RunContext,
    persist: &Persist,
) -> Result<ReplaySummary, ReplayError> {
    let replay = Replay::open(config, ctx, 0, 0.99, persist)?;
    Ok(replay.summary.clone())
}

/// Runs the replay service until `shutdown` is set, then drains what the actors already sent,
/// writes a last snapshot, and returns the counts. With `persist.restore` it starts from the
/// snapshot.
pub fn run(
    config: &Config,
    ctx: &RunContext,
    seed: u64,
    gamma: f32,
    persist: &Persist,
    shutdown: &AtomicBool,
) -> Result<ReplaySummary, ReplayError> {
    let mut ports = Ports::open(ctx, &max_layout(ctx))?;
    let mut replay = Replay::open(config, ctx, seed, gamma, persist)?;
    let idle = Duration::from_micros(config.idle_sleep_us);
    let mut draining_since: Option<Instant> = None;
    loop {
        ports.heart.beat();
        let mut busy = replay.take_steps(&ports)?;
        busy |= replay.serve_samples(&ports)?;
        replay.publish_status(&ports)?;
        replay.commit_log(&mut ports.heart);
        replay.snapshot_if_due(&mut ports.heart);
        if shutdown.load(Ordering::Relaxed) {
            // Drain: keep receiving until nothing has arrived for a short while.
            let since = draining_since.get_or_insert_with(Instant::now);
            if busy {
                *since = Instant::now();
            } else if since.elapsed() > Duration::from_millis(50) {
                break;
            }
        }
        if !busy {
            std::thread::sleep(idle);
        }
    }
    Ok(replay.finish(&mut ports.heart))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A step as `account` reads it: its counter, flags and lead.
    fn counted(seq: u32, flags: u32, lead: u32) -> Step {
        Step {
            seq,
            flags,
            lead,
            ..Step::zeroed()
        }
    }

    #[test]
    fn step_counters_account_for_gaps_as_lost_and_repeats_as_duplicates() {
        let mut c = snapshot::Counts::default();
        let mut order = InOrder::new();
        let mut r = Refusals::default();
        let mut take = |c: &mut snapshot::Counts, actor: usize, seq: u32, flags: u32, lead: u32| {
            account(c, &mut order, &mut r, actor, &counted(seq, flags, lead))
        };
        assert_eq!(take(&mut c, 3, 0, 0, 0), Verdict::Accept);
        assert_eq!(take(&mut c, 3, 1, 0, 0), Verdict::Accept);
        // Steps 2..5 never arrived (a sender that does not keep its steps).
        assert_eq!(take(&mut c, 3, 5, 0, 0), Verdict::Accept);
        assert_eq!((c.lost, c.next_seq[3], c.lost_per_actor[3]), (3, 6, 3));
        // A repeat is refused and changes nothing else.
        assert_eq!(take(&mut c, 3, 4, 0, 0), Verdict::Repeat);
        assert_eq!((c.duplicates, c.next_seq[3], c.lost), (1, 6, 3));
        // Other actors are apart; the counter may wrap around.
        c.next_seq[0] = u64::from(u32::MAX);
        assert_eq!(take(&mut c, 0, u32::MAX, 0, 0), Verdict::Accept);
        assert_eq!(take(&mut c, 0, 0, 0, 0), Verdict::Accept);
        assert_eq!(c.next_seq[0], u64::from(u32::MAX) + 2);
        assert_eq!(c.lost, 3);
    }

    #[test]
    fn a_keeping_senders_steps_past_a_gap_wait_for_its_resend_after_a_restart() {
        use armrl_proto::step_flags::{KEEPS, RESENT};
        let mut c = snapshot::Counts::default();
        let mut order = InOrder::new();
        let mut r = Refusals::default();
        // A restarted replay that has actor 1's steps to 10; 14 and 15 were in flight.
        c.next_seq[1] = 10;
        let mut take = |c: &mut snapshot::Counts, seq: u32, flags: u32, lead: u32| {
            account(c, &mut order, &mut r, 1, &counted(seq, flags, lead))
        };
        assert_eq!(take(&mut c, 14, KEEPS, 0), Verdict::Ahead);
        assert_eq!(take(&mut c, 15, KEEPS, 0), Verdict::Ahead);
        assert_eq!(c.next_seq[1], 10);
        // The resend: 12 declares 10 and 11 never coming (a real-time sender's drops).
        assert_eq!(take(&mut c, 12, KEEPS | RESENT, 2), Verdict::Accept);
        assert_eq!((c.next_seq[1], c.lost), (13, 2));
        for seq in 13..16 {
            assert_eq!(take(&mut c, seq, KEEPS | RESENT, 0), Verdict::Accept);
        }
        // A resent step it has is a repeat expected, not a duplicate.
        assert_eq!(take(&mut c, 15, KEEPS | RESENT, 0), Verdict::Repeat);
        assert_eq!(c.duplicates, 0);
        // In order again: a later gap (a step the sender could not deliver) is lost.
        assert_eq!(take(&mut c, 18, KEEPS, 0), Verdict::Accept);
        assert_eq!((c.next_seq[1], c.lost), (19, 4));
        assert_eq!((r.out_of_order, r.resent_repeats), (2, 1));
    }

    fn context(algorithm: Algorithm) -> RunContext {
        RunContext {
            run_id: "durable-test".into(),
            shape: ipc::RunShape {
                n_actors: 2,
                step_buffer: 8,
            },
            spec: armrl_proto::EnvSpec {
                obs_dim: 2,
                action_dim: 1,
                frame: armrl_proto::FrameShape::NONE,
            },
            batch_size: 8,
            frame_stack: 1,
            policy_hidden: vec![8],
            policy_encoder: None,
            policy_log_std_bounds: [-5.0, 2.0],
            algorithm,
            fragment_steps: if algorithm == Algorithm::Ppo { 4 } else { 0 },
        }
    }

    /// Step `seq` of `actor`: episodes of 10 steps.
    fn step(actor: u32, seq: u32) -> Step {
        let mut s = Step::zeroed();
        s.actor_id = actor;
        s.seq = seq;
        s.episode_id = u64::from(seq / 10);
        s.t = seq % 10;
        s.flags = match s.t {
            0 => armrl_proto::step_flags::FIRST,
            9 => armrl_proto::step_flags::LAST,
            _ => 0,
        };
        s.obs_dim = 2;
        s.action_dim = 1;
        s.observation[..2].copy_from_slice(&[seq as f32, actor as f32]);
        s.reward = 1.0;
        s.discount = 1.0;
        s.weights_version = 3;
        s
    }

    /// As `take_steps` takes a sample in: accepted, logged, and the pass marked.
    fn take(replay: &mut Replay, header: &Step, more: &[Step]) {
        let mut h = *header;
        let payload: Vec<u8> = more
            .iter()
            .flat_map(|s| bytemuck::bytes_of(s).to_vec())
            .collect();
        if !more.is_empty() {
            h.flags |= armrl_proto::step_flags::MORE;
        }
        if replay.accept(&h, &payload)
            && let Some(log) = replay.log.as_mut()
        {
            log.steps(&h, &payload);
        }
        if let Some(log) = replay.log.as_mut() {
            log.mark(&replay.counts.next_seq, replay.limiter.samples());
        }
    }

    /// Waits until the log acknowledges `want` steps of actor 0 (a group or two).
    fn acknowledged(replay: &mut Replay, actor: usize, want: u64) {
        let t0 = Instant::now();
        while replay.log.as_ref().unwrap().acked()[actor] < want {
            assert!(t0.elapsed() < Duration::from_secs(10), "no acknowledgement");
            let _ = replay.log.as_mut().unwrap().pump();
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn scratch(name: &str) -> Persist {
        let dir = std::env::temp_dir().join(format!("armrl-replay-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Persist {
            snapshot: Some(dir.join("snapshot.bin")),
            restore: true,
            background: false,
        }
    }

    /// A snapshot as `write_snapshot` takes one (the log rolled, its covered segments
    /// forgotten), without a heartbeat to tell.
    fn snapshot_now(replay: &mut Replay, persist: &Persist) {
        let counts = snapshot_counts(
            &mut replay.counts,
            &replay.limiter,
            &replay.summary,
            replay.log.as_mut(),
        );
        let path = persist.snapshot.as_ref().unwrap();
        snapshot::write(path, &replay.ring, replay.queue.as_ref(), &counts).unwrap();
        replay.log.as_mut().unwrap().forget_below(counts.log_lsn);
    }

    fn ring_bytes(replay: &Replay) -> Vec<u8> {
        let mut b = Vec::new();
        replay.ring.write_to(&mut b).unwrap();
        b
    }

    #[test]
    fn a_replay_that_dies_comes_back_with_every_step_it_acknowledged() {
        let config = Config {
            capacity: 64,
            min_size_to_sample: 1,
            log_commit_ms: 0.5,
            ..Config::default()
        };
        let ctx = context(Algorithm::Sac);
        let persist = scratch("sac");
        let mut replay = Replay::open(&config, &ctx, 1, 0.99, &persist).unwrap();
        assert_eq!(replay.summary.durability, "log");
        // 30 steps of actor 0 one by one, 40 of actor 1 in batches of 8, a snapshot among
        // them, then more steps: each acknowledged only once durable.
        for seq in 0..30 {
            take(&mut replay, &step(0, seq), &[]);
        }
        for k in 0..5 {
            let batch: Vec<Step> = (1..8).map(|i| step(1, k * 8 + i)).collect();
            take(&mut replay, &step(1, k * 8), &batch);
            if k == 2 {
                snapshot_now(&mut replay, &persist);
            }
        }
        take(&mut replay, &step(0, 30), &[]);
        acknowledged(&mut replay, 0, 31);
        acknowledged(&mut replay, 1, 40);
        let (ring, counts, inserts) = (
            ring_bytes(&replay),
            replay.counts.clone(),
            replay.limiter.inserts(),
        );
        // Killed: no stop's snapshot (dropping stops the log's thread, as the kernel would).
        drop(replay);
        let back = Replay::open(&config, &ctx, 1, 0.99, &persist).unwrap();
        assert_eq!(ring_bytes(&back), ring);
        assert_eq!(back.counts.next_seq, counts.next_seq);
        assert_eq!(back.counts.per_actor, counts.per_actor);
        assert_eq!(back.limiter.inserts(), inserts);
        assert_eq!(back.log.as_ref().unwrap().acked(), counts.next_seq);
        // Actor 1's two batches after the snapshot, and actor 0's step 30.
        assert_eq!(back.summary.restored_log_steps, 2 * 8 + 1);
        // A step sent again is refused, never stored twice.
        let mut back = back;
        take(&mut back, &step(0, 30), &[]);
        assert_eq!(back.counts.duplicates, 1);
        assert_eq!(ring_bytes(&back), ring);
        drop(back);

        // A flipped byte inside the log (not its last record) is refused, naming the file.
        let dir = persist.snapshot.as_ref().unwrap().with_file_name("log");
        let seg = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| std::fs::metadata(p).unwrap().len() > 200)
            .min()
            .unwrap();
        let mut bytes = std::fs::read(&seg).unwrap();
        bytes[crate::log::SEGMENT_HEADER + 30] ^= 1;
        std::fs::write(&seg, &bytes).unwrap();
        let err = Replay::open(&config, &ctx, 1, 0.99, &persist)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains(".wal") && err.contains("offset"), "{err}");
        std::fs::remove_dir_all(dir.parent().unwrap()).unwrap();
    }

    #[test]
    fn a_ppo_replay_that_dies_comes_back_with_its_queue_less_what_was_taken() {
        let config = Config {
            queue_fragments: 16,
            log_commit_ms: 0.5,
            ..Config::default()
        };
        let ctx = context(Algorithm::Ppo);
        let persist = scratch("ppo");
        let mut replay = Replay::open(&config, &ctx, 1, 0.99, &persist).unwrap();
        for seq in 0..21 {
            take(&mut replay, &step(0, seq), &[]);
        }
        // A snapshot with fragments queued, then more steps, a stale drop and a hand-out.
        snapshot_now(&mut replay, &persist);
        for seq in 21..40 {
            take(&mut replay, &step(0, seq), &[]);
        }
        let q = replay.queue.as_mut().unwrap();
        assert_eq!(q.drop_stale(0), 0);
        let taken = q.pop(2, 3).unwrap();
        replay
            .log
            .as_mut()
            .unwrap()
            .record(Kind::Taken, &queue_payload(taken.len() as u32, 3));
        take(&mut replay, &step(0, 40), &[]);
        acknowledged(&mut replay, 0, 41);
        let mut want = replay.queue.clone().unwrap();
        drop(replay);
        let mut back = Replay::open(&config, &ctx, 1, 0.99, &persist).unwrap();
        let got = back.queue.as_mut().unwrap();
        assert_eq!(got.counts(), want.counts());
        assert_eq!((got.ready(), got.open()), (want.ready(), want.open()));
        while let Some(f) = want.pop(1, 0) {
            assert_eq!(got.pop(1, 0), Some(f));
        }
        std::fs::remove_dir_all(persist.snapshot.unwrap().parent().unwrap()).unwrap();
    }
}
