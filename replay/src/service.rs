//! The replay process loop: drain steps from the actors into the ring, answer the learner's
//! sample requests as the rate limiter allows, publish the limiter's insert credit.
//!
//! The receiver polls and sleeps `idle_sleep_us` only when a whole pass found nothing to do.
//! A purely event-driven receiver would sleep on every message and pay the wake-up of an idle
//! core per step; a pure spin would take a core from the actors
//! and the learner on a 2-core machine. `armrl bench transport` measures both.

use crate::Config;
use crate::buffer::{InsertError, StepRing};
use crate::queue::{Fragment, FragmentQueue, QueueCounts, write_batch};
use crate::rate_limiter::SampleToInsertRatio;
use crate::sampler::UniformSampler;
use crate::snapshot;
use armrl_proto::ipc::{self, IpcError};
use armrl_proto::{
    Algorithm, BatchHeader, BatchLayout, MAX_ACTORS, ReplayStatus, RunContext, role_kind,
};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use serde::Serialize;
use std::collections::VecDeque;
use std::path::PathBuf;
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
    /// Steps refused as repeats of a step already accounted for, over the run.
    pub duplicates_total: u64,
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
    /// Fragments still queued or being filled at the end (PPO runs; on-policy data is not
    /// kept in snapshots: a resumed PPO run starts from an empty queue).
    pub queue_left: Option<u64>,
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

/// Accounts for each actor id's steps by their counter: a gap is lost steps, a repeat a
/// duplicate.
fn account(counts: &mut snapshot::Counts, actor: usize, seq: u32) -> bool {
    let expected = counts.next_seq[actor];
    let ahead = seq.wrapping_sub(expected as u32) as i32;
    if ahead < 0 {
        counts.duplicates += 1;
        return false;
    }
    counts.lost += ahead as u64;
    counts.lost_per_actor[actor] += ahead as u64;
    counts.next_seq[actor] = expected + ahead as u64 + 1;
    true
}

type PendingRequest = ActiveRequest<ipc::Ipc, armrl_proto::SampleRequest, (), [f32], BatchHeader>;

/// The ring's counts as a snapshot stores them.
fn snapshot_counts(
    counts: &mut snapshot::Counts,
    limiter: &SampleToInsertRatio,
    summary: &ReplaySummary,
) -> snapshot::Counts {
    counts.inserts = limiter.inserts();
    counts.samples = limiter.samples();
    counts.rejected = summary.rejected_total;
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
) {
    match written {
        Ok(()) => {
            summary.snapshots += 1;
            summary.snapshot_s = took.as_secs_f64();
        }
        Err(e) => {
            summary.snapshot_failures += 1;
            heart.write_failed();
            tracing::warn!(
                "armrl replay: {e}; replay goes on, the previous snapshot stays ({} failed so far)",
                summary.snapshot_failures
            );
            summary.snapshot_error = Some(e);
        }
    }
}

/// Writes a snapshot of the ring and the counts now, if `persist` names a file; replay
/// waits meanwhile (the stop's snapshot, or [`Persist::background`] off). Gives how long
/// it took.
fn write_snapshot(
    persist: &Persist,
    ring: &StepRing,
    counts: &mut snapshot::Counts,
    limiter: &SampleToInsertRatio,
    summary: &mut ReplaySummary,
    heart: &mut ipc::Heart,
) -> Duration {
    let Some(path) = &persist.snapshot else {
        return Duration::ZERO;
    };
    let t0 = Instant::now();
    let counts = snapshot_counts(counts, limiter, summary);
    let written = snapshot::write(path, ring, &counts);
    let took = t0.elapsed();
    snapshot_written(written, took, summary, heart);
    took
}

/// A snapshot being written on its own thread from a copy of the ring (its frames shared
/// copy-on-write), while replay goes on.
struct Writing {
    thread: std::thread::JoinHandle<Result<(), String>>,
    started: Instant,
}

impl Writing {
    /// Starts writing a snapshot of the ring as it is now, if `persist` names a file;
    /// replay waits only for the copy.
    fn start(
        persist: &Persist,
        ring: &StepRing,
        counts: &mut snapshot::Counts,
        limiter: &SampleToInsertRatio,
        summary: &mut ReplaySummary,
    ) -> Option<Self> {
        let path = persist.snapshot.clone()?;
        let started = Instant::now();
        let counts = snapshot_counts(counts, limiter, summary);
        let copy = ring.clone();
        summary.snapshot_pause_s = summary
            .snapshot_pause_s
            .max(started.elapsed().as_secs_f64());
        let thread = std::thread::Builder::new()
            .name("armrl-snapshot".into())
            .spawn(move || snapshot::write(&path, &copy, &counts));
        match thread {
            Ok(thread) => Some(Self { thread, started }),
            Err(e) => {
                tracing::warn!(
                    "armrl replay: cannot start the snapshot thread ({e}); this snapshot is skipped"
                );
                None
            }
        }
    }

    /// Waits for the snapshot to be written and accounts for it.
    fn finish(self, summary: &mut ReplaySummary, heart: &mut ipc::Heart) {
        let written = self
            .thread
            .join()
            .unwrap_or_else(|_| Err("the snapshot thread panicked".into()));
        snapshot_written(written, self.started.elapsed(), summary, heart);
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
        Ok(Self {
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
        })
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
            // One step, or a batch of state steps (see `armrl_proto::steps_of`).
            let steps = match armrl_proto::steps_of(sample.user_header(), sample.payload()) {
                Ok(steps) => steps,
                Err(e) => {
                    // Its steps' counters are not readable: they count as lost when the
                    // actor's next step arrives.
                    self.summary.rejected_total += 1;
                    self.summary
                        .first_rejection
                        .get_or_insert_with(|| e.to_string());
                    continue;
                }
            };
            for (step, frame) in steps {
                let actor = step.actor_id as usize;
                if actor < MAX_ACTORS && !account(&mut self.counts, actor, step.seq) {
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
            let fragments = match self.queue.as_mut() {
                Some(q) => {
                    let t = q.fragment_steps();
                    if !n.is_multiple_of(t) {
                        self.pending.pop_front();
                        continue;
                    }
                    match q.pop(n / t, request.min_weights_version) {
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
            status.next_seq_per_actor = self.counts.next_seq;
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

    /// Accounts for a background snapshot that finished, and starts (or writes) the next
    /// when it is due.
    fn snapshot_if_due(&mut self, heart: &mut ipc::Heart) {
        if self
            .writing
            .as_ref()
            .is_some_and(|w| w.thread.is_finished())
        {
            let w = self.writing.take().expect("checked");
            w.finish(&mut self.summary, heart);
        }
        if self.writing.is_none()
            && self
                .snapshot_every
                .is_some_and(|every| self.last_snapshot.elapsed() >= every)
        {
            match self.persist.background {
                true => {
                    self.writing = Writing::start(
                        self.persist,
                        &self.ring,
                        &mut self.counts,
                        &self.limiter,
                        &mut self.summary,
                    )
                }
                false => {
                    let took = write_snapshot(
                        self.persist,
                        &self.ring,
                        &mut self.counts,
                        &self.limiter,
                        &mut self.summary,
                        heart,
                    );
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
            w.finish(&mut self.summary, heart);
        }
        write_snapshot(
            self.persist,
            &self.ring,
            &mut self.counts,
            &self.limiter,
            &mut self.summary,
            heart,
        );
        self.summary.size = self.ring.len() as u64;
        self.summary.inserts_total = self.limiter.inserts();
        self.summary.samples_total = self.limiter.samples();
        self.summary.transitions = self.ring.num_transitions() as u64;
        self.summary.lost_total = self.counts.lost;
        self.summary.duplicates_total = self.counts.duplicates;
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

    #[test]
    fn step_counters_account_for_gaps_as_lost_and_repeats_as_duplicates() {
        let mut c = snapshot::Counts::default();
        assert!(account(&mut c, 3, 0));
        assert!(account(&mut c, 3, 1));
        // Steps 2..5 never arrived (a replay that died after its snapshot had them).
        assert!(account(&mut c, 3, 5));
        assert_eq!((c.lost, c.next_seq[3], c.lost_per_actor[3]), (3, 6, 3));
        // A repeat is refused and changes nothing else.
        assert!(!account(&mut c, 3, 4));
        assert_eq!((c.duplicates, c.next_seq[3], c.lost), (1, 6, 3));
        // Other actors are apart; the counter may wrap around.
        c.next_seq[0] = u64::from(u32::MAX);
        assert!(account(&mut c, 0, u32::MAX));
        assert!(account(&mut c, 0, 0));
        assert_eq!(c.next_seq[0], u64::from(u32::MAX) + 2);
        assert_eq!(c.lost, 3);
    }
}
