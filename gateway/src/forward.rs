//! The gateways: threads that carry a run's messages between one host's iceoryx2 services
//! and the Zenoh link.
//!
//! - On the learner host, [`LearnerLink`] answers hellos (giving each joining host its actor
//!   ids), publishes the steps, episodes and frames that arrive into the host's services
//!   (replay, the supervisor and the recorder take them as they take local actors'), and
//!   sends replay's status and the newest weights out.
//! - On an actor host, [`ActorLink`] does the reverse: it forwards its actors' steps in
//!   batches, keeping each until replay acknowledges it and sending it again if the
//!   acknowledgements stop (a link that dropped), and publishes replay's status and the
//!   newest weights into the host's services for its actors.
//!
//! Ordering is kept at the learner host's end: a batch that does not follow what replay
//! has of its actor (a batch sent while the link was down was lost) is discarded, and its
//! host sends the kept steps again once no acknowledgement comes; steps replay has already
//! are skipped. So replay sees each actor's steps once and in order, and counts nothing
//! lost that a resend brings back.

use crate::resend::{KeepError, Unacked};
use crate::wire::{self, WireError};
use armrl_proto::ipc::{self, Ipc, IpcError, RunShape};
use armrl_proto::{
    EpisodeStats, FrameHeader, Heartbeat, MAX_ACTORS, ReplayStatus, Step, Topic, WeightsHeader,
    service_name,
};
use iceoryx2::prelude::{AllocationStrategy, BackpressureStrategy};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// The Zenoh keys of one run (the iceoryx2 service names, and a few of the link's own).
#[derive(Debug, Clone)]
pub struct Keys {
    /// Actor hosts → learner host: [`StepBatch`]es.
    pub steps: String,
    /// Actor hosts → learner host: [`EpisodeStats`].
    pub episodes: String,
    /// Actor hosts → learner host: actors' [`Heartbeat`]s.
    pub heartbeats: String,
    /// Actor hosts → learner host: recorded episodes' frames.
    pub frames: String,
    /// Learner host → actor hosts: the newest weights.
    pub weights: String,
    /// Learner host → actor hosts: replay's status (credit and acknowledgements).
    pub status: String,
    /// Learner host → actor hosts: "stop".
    pub control: String,
    /// Actor hosts → learner host: their actors' summaries as they leave.
    pub summaries: String,
    /// Liveliness tokens of the actor hosts, `…/hosts/<host>-<first actor id>`.
    pub hosts: String,
    /// Liveliness token of the learner host.
    pub learner: String,
}

impl Keys {
    /// The keys of run `run_id`.
    pub fn of(run_id: &str) -> Self {
        let k = |t| service_name(run_id, t);
        Self {
            steps: k(Topic::Steps),
            episodes: k(Topic::Episodes),
            heartbeats: k(Topic::Heartbeats),
            frames: k(Topic::Frames),
            weights: k(Topic::Weights),
            status: k(Topic::ReplayStatus),
            control: format!("armrl/{run_id}/control"),
            summaries: format!("armrl/{run_id}/actor-summaries"),
            hosts: format!("armrl/{run_id}/hosts"),
            learner: format!("armrl/{run_id}/learner"),
        }
    }

    /// The liveliness key of the actor host `host` whose ids start at `first_actor_id`.
    pub fn host(&self, host: &str, first_actor_id: u32) -> String {
        format!("{}/{}-{first_actor_id}", self.hosts, plain_name(host))
    }
}

/// What both sides' gateways must know of the run.
#[derive(Debug, Clone)]
pub struct RunFacts {
    /// The run id (service names and keys).
    pub run_id: String,
    /// The host's run shape (its processes' service sizes).
    pub shape: RunShape,
    /// Bytes of the camera frame each step carries (0: none).
    pub frame_bytes: usize,
}

/// The gateway could not start.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    /// A shared-memory service or port.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Zenoh refused a declaration.
    #[error("the Zenoh link cannot declare {what}: {reason}")]
    Zenoh {
        /// What.
        what: &'static str,
        /// Zenoh's error.
        reason: String,
    },
}

fn zenoh_err(what: &'static str) -> impl Fn(zenoh::Error) -> GatewayError {
    move |e| GatewayError::Zenoh {
        what,
        reason: e.to_string(),
    }
}

/// Largest message of steps: a batch is cut before it passes this (many state steps, one
/// image step), so that a message fits one Zenoh transport batch (64 KiB) unfragmented.
const MAX_BATCH_BYTES: usize = 60 << 10;

/// A published step that waits for replay, up to [`ipc::STEPS_GIVE_UP`] (as the actors'
/// own publishers do).
fn steps_publisher(
    node: &iceoryx2::node::Node<Ipc>,
    facts: &RunFacts,
    strategy: BackpressureStrategy,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [u8], Step>, IpcError> {
    ipc::steps_publisher(
        node,
        &facts.run_id,
        &facts.shape,
        facts.frame_bytes,
        strategy,
    )
}

/// A gateway's threads, each named for what it carries. They run until the gateway closes,
/// or fail.
#[derive(Default)]
struct Threads(Vec<(&'static str, JoinHandle<Result<(), String>>)>);

impl Threads {
    fn spawn(
        &mut self,
        name: &'static str,
        f: impl FnOnce() -> Result<(), String> + Send + 'static,
    ) -> Result<(), GatewayError> {
        let handle = std::thread::Builder::new()
            .name(format!("gateway-{name}"))
            .spawn(f)
            .map_err(|e| GatewayError::Zenoh {
                what: "a gateway thread",
                reason: e.to_string(),
            })?;
        self.0.push((name, handle));
        Ok(())
    }

    /// Why a thread ended, if one did (before the gateway closes, only a failure ends one).
    fn failure(&mut self) -> Option<String> {
        let i = self.0.iter().position(|(_, h)| h.is_finished())?;
        let (name, h) = self.0.remove(i);
        let why = match h.join() {
            Ok(Ok(())) => "ended".to_string(),
            Ok(Err(e)) => e,
            Err(_) => "panicked".to_string(),
        };
        Some(format!("gateway {name}: {why}"))
    }

    fn join(self) {
        for (_, h) in self.0 {
            let _ = h.join();
        }
    }
}

/// `host` as a plain name: letters, digits, `.`, `_` and `-`, anything else `_` (a Zenoh
/// key chunk, a directory name).
pub fn plain_name(host: &str) -> String {
    host.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// A remote actor host, as the learner host knows it.
#[derive(Debug, Clone)]
pub struct RemoteHost {
    /// The name it gave.
    pub name: String,
    /// Its first actor id.
    pub first_actor_id: u32,
    /// Its actor ids: `first_actor_id .. first_actor_id + actors`.
    pub actors: u32,
    /// Its link is up (its liveliness token is seen).
    pub connected: bool,
    /// It said goodbye with its actors' summaries.
    pub left: bool,
    /// Its link was up at some time (a host given ids that never came, because it failed
    /// before it started its actors, has not).
    pub came: bool,
    token: String,
    /// Its link went down at this time, not yet said (a goodbye may still be on its way).
    lost_at: Option<Instant>,
}

/// What the learner host's gateway has done, for the supervisor.
#[derive(Debug, Clone, Default)]
pub struct LearnerCounts {
    /// Steps published into replay.
    pub steps_in: u64,
    /// Steps skipped because replay had them already (sent again after a link fault).
    pub repeats_skipped: u64,
    /// Batches discarded because they did not follow what replay had of their actor (their
    /// host sends them again).
    pub batches_out_of_order: u64,
    /// Messages refused: damaged, of another protocol version, or for actor ids no host
    /// was given.
    pub messages_refused: u64,
    /// Weights versions sent out.
    pub weights_sent: u64,
    /// Recorded frames from actor hosts that no recorder took (none running, or it fell
    /// more than a second behind).
    pub frames_dropped: u64,
}

#[derive(Default)]
struct LearnerState {
    hosts: Vec<RemoteHost>,
    next_actor_id: u32,
    counts: LearnerCounts,
    notices: Vec<String>,
    last_beat: Vec<Option<Instant>>,
    /// Sentences said once (a peer of another version).
    said: Vec<String>,
}

impl LearnerState {
    fn notice(&mut self, text: String) {
        self.notices.push(text);
    }

    fn notice_once(&mut self, text: String) {
        if !self.said.contains(&text) {
            self.said.push(text.clone());
            self.notices.push(text);
        }
    }

    fn given(&self, actor_id: u32) -> bool {
        self.hosts
            .iter()
            .any(|h| (h.first_actor_id..h.first_actor_id + h.actors).contains(&actor_id))
    }
}

struct LearnerShared {
    stop: AtomicBool,
    stop_remote: AtomicBool,
    state: Mutex<LearnerState>,
}

impl LearnerShared {
    fn state(&self) -> std::sync::MutexGuard<'_, LearnerState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The learner host's gateway: serves the run to actor hosts until [`Self::close`].
pub struct LearnerLink {
    session: zenoh::Session,
    shared: Arc<LearnerShared>,
    threads: Threads,
    _declared: (
        zenoh::query::Queryable<()>,
        zenoh::pubsub::Subscriber<()>,
        zenoh::pubsub::Subscriber<()>,
        zenoh::pubsub::Subscriber<()>,
        zenoh::liveliness::LivelinessToken,
    ),
}

impl LearnerLink {
    /// Starts serving run `facts` on `session`: hellos are answered with `offer` (the ids
    /// filled in per host, from `first_free_actor_id`), summaries of remote actors are
    /// written to `summaries_dir/actor-<id>.json`.
    pub fn start(
        session: zenoh::Session,
        facts: RunFacts,
        offer: crate::RunOffer,
        first_free_actor_id: u32,
        summaries_dir: PathBuf,
    ) -> Result<Self, GatewayError> {
        let keys = Keys::of(&facts.run_id);
        let shared = Arc::new(LearnerShared {
            stop: AtomicBool::new(false),
            stop_remote: AtomicBool::new(false),
            state: Mutex::new(LearnerState {
                next_actor_id: first_free_actor_id,
                last_beat: vec![None; MAX_ACTORS],
                ..Default::default()
            }),
        });
        let hello = {
            let shared = shared.clone();
            let refused = shared.clone();
            let keys = keys.clone();
            crate::hello::serve(
                &session,
                move |host, n| {
                    let mut st = shared.state();
                    let left = MAX_ACTORS as u32 - st.next_actor_id.min(MAX_ACTORS as u32);
                    if n == 0 {
                        return Err("it asked for no actors (--actors 0)".into());
                    }
                    if n > left {
                        return Err(format!(
                            "it asked for {n} actors and the run has {left} actor ids left (of {MAX_ACTORS}, never given twice in a run)"
                        ));
                    }
                    let first = st.next_actor_id;
                    st.next_actor_id += n;
                    st.hosts.push(RemoteHost {
                        name: host.to_owned(),
                        first_actor_id: first,
                        actors: n,
                        connected: false,
                        left: false,
                        came: false,
                        token: keys.host(host, first),
                        lost_at: None,
                    });
                    Ok(crate::RunOffer {
                        first_actor_id: first,
                        actors: n,
                        ..offer.clone()
                    })
                },
                move |why| refused.state().notice(why),
            )
            .map_err(zenoh_err("the hello queryable"))?
        };
        let liveliness = {
            let shared = shared.clone();
            session
                .liveliness()
                .declare_subscriber(format!("{}/*", keys.hosts))
                .history(true)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str().to_owned();
                    let up = sample.kind() == SampleKind::Put;
                    let mut st = shared.state();
                    let Some(i) = st.hosts.iter().position(|h| h.token == key) else {
                        return;
                    };
                    let was = st.hosts[i].connected;
                    st.hosts[i].connected = up;
                    let name = st.hosts[i].name.clone();
                    if was && !up {
                        // Said later, unless its goodbye comes meanwhile.
                        st.hosts[i].lost_at = Some(Instant::now());
                    } else if !was && up {
                        if !st.hosts[i].came {
                            st.hosts[i].came = true;
                            let (first, n) = (st.hosts[i].first_actor_id, st.hosts[i].actors);
                            let ids = if n == 1 {
                                format!("1 actor (id {first})")
                            } else {
                                format!("{n} actors (ids {first}..{})", first + n - 1)
                            };
                            st.notice(format!("actor host {name} joined with {ids}"));
                        } else if st.hosts[i].lost_at.take().is_none() && st.said.contains(&key) {
                            st.notice(format!("actor host {name}: link back"));
                        }
                        if !st.said.contains(&key) {
                            st.said.push(key);
                        }
                    }
                })
                .wait()
                .map_err(zenoh_err("the hosts' liveliness subscriber"))?
        };
        let beats = {
            let shared = shared.clone();
            session
                .declare_subscriber(&keys.heartbeats)
                .callback(move |sample| {
                    if let Ok(b) = wire::open_pod::<Heartbeat>(&sample.payload().to_bytes())
                        && let Some(slot) = shared.state().last_beat.get_mut(b.id as usize)
                    {
                        *slot = Some(Instant::now());
                    }
                })
                .wait()
                .map_err(zenoh_err("the heartbeats subscriber"))?
        };
        let summaries = {
            let shared = shared.clone();
            session
                .declare_subscriber(&keys.summaries)
                .callback(move |sample| {
                    let bytes = sample.payload().to_bytes();
                    let Ok(body) = wire::open(&bytes) else { return };
                    let Ok(bye) = serde_json::from_slice::<Goodbye>(body) else {
                        return;
                    };
                    let mut st = shared.state();
                    for s in &bye.summaries {
                        let id = s["actor_id"].as_u64().unwrap_or(u64::MAX);
                        if id < MAX_ACTORS as u64 && st.given(id as u32) {
                            let path = summaries_dir.join(format!("actor-{id}.json"));
                            let _ = std::fs::write(
                                &path,
                                serde_json::to_string_pretty(s).unwrap_or_default(),
                            );
                        }
                    }
                    if let Some(h) = st.hosts.iter_mut().find(|h| h.token == bye.token) {
                        h.left = true;
                        let name = h.name.clone();
                        let n = bye.summaries.len();
                        st.notice(format!(
                            "actor host {name} left ({n} actor {})",
                            if n == 1 { "summary" } else { "summaries" }
                        ));
                    }
                })
                .wait()
                .map_err(zenoh_err("the summaries subscriber"))?
        };
        let token = session
            .liveliness()
            .declare_token(&keys.learner)
            .wait()
            .map_err(zenoh_err("the learner host's liveliness token"))?;

        let mut threads = Threads::default();
        for (name, f) in [
            ("uplink", learner_uplink as LearnerThread),
            ("weights", learner_weights),
            ("status", learner_status),
        ] {
            let (session, facts, keys, shared) =
                (session.clone(), facts.clone(), keys.clone(), shared.clone());
            threads.spawn(name, move || {
                let r = f(&session, &facts, &keys, &shared);
                if r.is_err() {
                    shared.stop.store(true, Ordering::Relaxed);
                }
                r
            })?;
        }
        Ok(Self {
            session,
            shared,
            threads,
            _declared: (hello, liveliness, beats, summaries, token),
        })
    }

    /// The actor hosts that joined so far.
    pub fn hosts(&self) -> Vec<RemoteHost> {
        self.shared.state().hosts.clone()
    }

    /// Remote actors whose heartbeat came within `within`.
    pub fn actors_alive(&self, within: Duration) -> usize {
        self.shared
            .state()
            .last_beat
            .iter()
            .filter(|b| b.is_some_and(|t| t.elapsed() < within))
            .count()
    }

    /// What happened since the last call (hosts joining, leaving, refused), one sentence
    /// each, for the log.
    pub fn take_notices(&self) -> Vec<String> {
        let mut st = self.shared.state();
        let mut lost = Vec::new();
        for h in &mut st.hosts {
            if let Some(t) = h.lost_at
                && t.elapsed() > Duration::from_secs(1)
            {
                h.lost_at = None;
                if !h.left {
                    lost.push(format!(
                        "actor host {}: link lost (what it kept comes again once it is back)",
                        h.name
                    ));
                }
            }
        }
        for l in lost {
            st.notice(l);
        }
        std::mem::take(&mut st.notices)
    }

    /// The counts so far.
    pub fn counts(&self) -> LearnerCounts {
        self.shared.state().counts.clone()
    }

    /// The gateway failed: the reason (its threads stopped).
    pub fn failure(&mut self) -> Option<String> {
        self.threads.failure()
    }

    /// Asks every actor host to stop its actors (they send what they kept, then their
    /// summaries, then leave).
    pub fn stop_remote_actors(&self) {
        self.shared.stop_remote.store(true, Ordering::Relaxed);
    }

    /// Hosts still connected that have not said goodbye.
    pub fn hosts_staying(&self) -> usize {
        self.shared
            .state()
            .hosts
            .iter()
            .filter(|h| h.connected && !h.left)
            .count()
    }

    /// Stops the gateway's threads and closes the link; the final counts.
    pub fn close(self) -> LearnerCounts {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.threads.join();
        let counts = self.shared.state().counts.clone();
        drop(self._declared);
        let _ = self.session.close().wait();
        counts
    }
}

/// What an actor host sends as it leaves.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Goodbye {
    token: String,
    summaries: Vec<serde_json::Value>,
}

type LearnerThread = fn(&zenoh::Session, &RunFacts, &Keys, &LearnerShared) -> Result<(), String>;

/// Steps, episodes and frames from the actor hosts into this host's services.
fn learner_uplink(
    session: &zenoh::Session,
    facts: &RunFacts,
    keys: &Keys,
    shared: &LearnerShared,
) -> Result<(), String> {
    let text = |e: &dyn std::fmt::Display| e.to_string();
    let node = ipc::node(&format!("armrl-gateway-in-{}", facts.run_id)).map_err(|e| text(&e))?;
    let steps = steps_publisher(&node, facts, BackpressureStrategy::RetryUntilDelivered)
        .map_err(|e| text(&e))?;
    let episodes = ipc::episodes_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| text(&e))?
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| format!("episodes publisher: {e:?}"))?;
    // A recorder that falls behind a burst of frames (a recorded episode arrives at once)
    // is waited for a little, then its frames are dropped and counted.
    let frames = ipc::frames_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| text(&e))?
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .set_backpressure_handler(ipc::give_up_after(
            BackpressureStrategy::RetryUntilDelivered,
            Duration::from_secs(1),
        ))
        .initial_max_slice_len(64 << 10)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| format!("frames publisher: {e:?}"))?;
    let status = ipc::replay_status_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| text(&e))?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("replay-status subscriber: {e:?}"))?;
    // A full channel holds Zenoh's receiving thread, and so the link: backpressure from
    // replay reaches the actor hosts.
    let z_steps = session
        .declare_subscriber(&keys.steps)
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| text(&e))?;
    let z_episodes = session
        .declare_subscriber(&keys.episodes)
        .with(FifoChannel::new(1024))
        .wait()
        .map_err(|e| text(&e))?;
    let z_frames = session
        .declare_subscriber(&keys.frames)
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| text(&e))?;

    // The step replay expects next of each actor, as far as this gateway knows: what
    // replay said, or past what this gateway published since.
    let mut expected = [0u64; MAX_ACTORS];
    // After a replay restart, each actor's next batch is taken wherever it starts: the
    // steps the dead replay had acknowledged and its snapshot lacks are gone (replay counts
    // the gap lost), and the actor hosts no longer keep them.
    let mut resync = [false; MAX_ACTORS];
    let mut epoch = None;
    let mut waiting = None;
    while !shared.stop.load(Ordering::Relaxed) {
        while let Ok(Some(s)) = status.receive() {
            let s = *s;
            if epoch != Some(s.epoch) {
                // A replay (re)started from its snapshot: it knows what it knows.
                if epoch.is_some() {
                    resync = [true; MAX_ACTORS];
                }
                epoch = Some(s.epoch);
                expected = s.next_seq_per_actor;
            }
            for (e, n) in expected.iter_mut().zip(s.next_seq_per_actor) {
                *e = (*e).max(n);
            }
        }
        let mut idle = true;
        for _ in 0..64 {
            let Some(sample) = waiting.take().or_else(|| z_steps.try_recv().ok().flatten()) else {
                break;
            };
            idle = false;
            let bytes = sample.payload().to_bytes();
            let batch = match wire::StepsView::parse(&bytes) {
                Ok(b) => b,
                Err(e) => {
                    refuse(shared, &e);
                    continue;
                }
            };
            let id = batch.actor_id as usize;
            if id >= MAX_ACTORS || !shared.state().given(batch.actor_id) {
                let mut st = shared.state();
                st.counts.messages_refused += 1;
                st.notice_once(format!(
                    "steps of actor {id} arrived, an id no actor host was given: refused"
                ));
                continue;
            }
            let starts = batch.first_seq - u64::from(batch.lead).min(batch.first_seq);
            let resynced = std::mem::take(&mut resync[id]);
            if starts > expected[id] && !resynced {
                // Steps before it were lost on the link: it comes again, after them.
                shared.state().counts.batches_out_of_order += 1;
                continue;
            }
            let (mut published, mut skipped) = (0, 0);
            // State steps go into replay batched, as local actors send theirs.
            let mut out = ipc::StepBatch::default();
            for (i, bytes) in batch.steps.iter().copied().enumerate() {
                let seq = batch.first_seq + i as u64;
                if seq < expected[id] {
                    skipped += 1;
                    continue;
                }
                let Some(head) = bytes.get(..size_of::<Step>()) else {
                    refuse(
                        shared,
                        &WireError::Malformed("a step shorter than its header"),
                    );
                    break;
                };
                let mut step: Step = bytemuck::pod_read_unaligned(head);
                if step.actor_id != batch.actor_id || step.seq != seq as u32 {
                    refuse(
                        shared,
                        &WireError::Malformed("a step of another actor or counter"),
                    );
                    break;
                }
                step.seq = seq as u32;
                let mut frame = &bytes[size_of::<Step>()..];
                if frame.len() != facts.frame_bytes {
                    // Replay refuses (and counts) a step of the wrong shape.
                    frame = &[];
                }
                expected[id] = seq + 1;
                published += 1;
                if frame.is_empty() {
                    if out.push(step) {
                        out.send(&steps)?;
                    }
                    continue;
                }
                out.send(&steps)?;
                let mut sample = steps
                    .loan_slice_uninit(frame.len())
                    .map_err(|e| format!("loan step: {e:?}"))?;
                *sample.user_header_mut() = step;
                sample
                    .write_from_slice(frame)
                    .send()
                    .map_err(|e| format!("publish step: {e:?}"))?;
            }
            out.send(&steps)?;
            let mut st = shared.state();
            st.counts.steps_in += published;
            st.counts.repeats_skipped += skipped;
        }
        while let Ok(Some(sample)) = z_episodes.try_recv() {
            idle = false;
            match wire::open_pod::<EpisodeStats>(&sample.payload().to_bytes()) {
                Ok(e) if shared.state().given(e.actor_id) => {
                    let _ = episodes.send_copy(e);
                }
                Ok(_) => shared.state().counts.messages_refused += 1,
                Err(e) => refuse(shared, &e),
            }
        }
        while let Ok(Some(sample)) = z_frames.try_recv() {
            idle = false;
            let bytes = sample.payload().to_bytes();
            match wire::open_headed::<FrameHeader>(&bytes) {
                Ok((h, body)) => {
                    let delivered = frames.loan_slice_uninit(body.len()).ok().and_then(|s| {
                        let mut s = s;
                        *s.user_header_mut() = h;
                        s.write_from_slice(body).send().ok()
                    });
                    if delivered.unwrap_or(0) == 0 {
                        // Counted in instants, as the actors count theirs.
                        let n = armrl_proto::frames_of(&h, body).map_or(1, |i| i.count());
                        shared.state().counts.frames_dropped += n as u64;
                    }
                }
                Err(e) => refuse(shared, &e),
            }
        }
        if idle {
            // Woken by the next message of steps rather than a timer.
            waiting = z_steps
                .recv_timeout(Duration::from_micros(500))
                .ok()
                .flatten();
        }
    }
    Ok(())
}

fn refuse(shared: &LearnerShared, e: &WireError) {
    let mut st = shared.state();
    st.counts.messages_refused += 1;
    st.notice_once(format!("refused from an actor host: {e}"));
}

/// The newest weights out, each version once (reliably: a host behind gets the newest,
/// never a backlog, since only the newest is taken).
fn learner_weights(
    session: &zenoh::Session,
    facts: &RunFacts,
    keys: &Keys,
    shared: &LearnerShared,
) -> Result<(), String> {
    let node =
        ipc::node(&format!("armrl-gateway-weights-{}", facts.run_id)).map_err(|e| e.to_string())?;
    let weights = ipc::weights_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("weights subscriber: {e:?}"))?;
    let publisher = session
        .declare_publisher(&keys.weights)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| e.to_string())?;
    // The newest version, and whether it is yet to be sent.
    let mut newest: Option<Vec<u8>> = None;
    let mut unsent = false;
    let mut sent_version = 0;
    let mut sent_at = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        while let Ok(Some(w)) = weights.receive() {
            let h = *w.user_header();
            if h.version > sent_version {
                newest = Some(wire::seal(&[
                    bytemuck::bytes_of(&h),
                    bytemuck::cast_slice(w.payload()),
                ]));
                (sent_version, unsent) = (h.version, true);
            }
        }
        // Sent again now and then, for a host that joined between versions.
        let again = sent_at.elapsed() > Duration::from_secs(2);
        match &newest {
            Some(message) if unsent || again => {
                publisher
                    .put(message.clone())
                    .wait()
                    .map_err(|e| e.to_string())?;
                if unsent {
                    shared.state().counts.weights_sent += 1;
                }
                (unsent, sent_at) = (false, Instant::now());
            }
            _ => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    Ok(())
}

/// Replay's status out, whenever it changed (and every 100 ms regardless, since a status
/// may be dropped on a congested link), and "stop" once asked.
fn learner_status(
    session: &zenoh::Session,
    facts: &RunFacts,
    keys: &Keys,
    shared: &LearnerShared,
) -> Result<(), String> {
    let node =
        ipc::node(&format!("armrl-gateway-status-{}", facts.run_id)).map_err(|e| e.to_string())?;
    let status = ipc::replay_status_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("replay-status subscriber: {e:?}"))?;
    let publisher = session
        .declare_publisher(&keys.status)
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(|e| e.to_string())?;
    let mut newest: Option<ReplayStatus> = None;
    let (mut changed, mut sent_at, mut stop_at) = (false, Instant::now(), Instant::now());
    while !shared.stop.load(Ordering::Relaxed) {
        while let Ok(Some(s)) = status.receive() {
            newest = Some(*s);
            changed = true;
        }
        if let Some(s) = newest
            && (changed || sent_at.elapsed() > Duration::from_millis(100))
        {
            publisher
                .put(wire::seal(&[bytemuck::bytes_of(&s)]))
                .wait()
                .map_err(|e| e.to_string())?;
            (changed, sent_at) = (false, Instant::now());
        }
        if shared.stop_remote.load(Ordering::Relaxed)
            && stop_at.elapsed() > Duration::from_millis(200)
        {
            session
                .put(&keys.control, wire::seal(&[b"stop"]))
                .wait()
                .map_err(|e| e.to_string())?;
            stop_at = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// How an actor host's gateway keeps and forwards its steps.
#[derive(Debug, Clone)]
pub struct ActorOptions {
    /// The host's actors run in real time: when the kept steps reach the bound, the oldest
    /// is dropped (and counted) rather than the actors held.
    pub realtime: bool,
    /// Bytes of unacknowledged steps kept per actor.
    pub max_unacked_bytes: usize,
    /// Kept steps are sent again when replay acknowledged none of them for this long.
    pub resend_after: Duration,
}

/// What an actor host's gateway has done.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ActorCounts {
    /// Steps taken from the host's actors and sent.
    pub steps_forwarded: u64,
    /// Steps sent again (no acknowledgement came).
    pub steps_resent: u64,
    /// Steps dropped from the full store (real-time actors only; replay counts them lost).
    pub steps_dropped: u64,
    /// Messages of steps sent.
    pub batches: u64,
    /// Samples of the host's actors that were not whole steps (refused; replay counts
    /// their steps lost).
    pub samples_refused: u64,
    /// Steps kept, not yet acknowledged.
    pub steps_unacknowledged: u64,
    /// Most bytes kept at once by one actor.
    pub max_kept_bytes: u64,
    /// Weights versions received and published to the actors.
    pub weights_received: u64,
}

struct ActorShared {
    stop: AtomicBool,
    learner_says_stop: AtomicBool,
    /// The newest status from the learner host, numbered.
    status: Mutex<(u64, Option<ReplayStatus>)>,
    weights: Mutex<Option<Vec<u8>>>,
    subscribed: AtomicBool,
    learner_alive: Mutex<(bool, Instant)>,
    counts: Mutex<ActorCounts>,
}

impl ActorShared {
    fn counts(&self) -> std::sync::MutexGuard<'_, ActorCounts> {
        self.counts.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// An actor host's gateway: runs until [`Self::close`].
pub struct ActorLink {
    session: zenoh::Session,
    keys: Keys,
    token_key: String,
    shared: Arc<ActorShared>,
    threads: Threads,
    _declared: (
        zenoh::pubsub::Subscriber<()>,
        zenoh::pubsub::Subscriber<()>,
        zenoh::pubsub::Subscriber<()>,
        zenoh::pubsub::Subscriber<()>,
        zenoh::liveliness::LivelinessToken,
    ),
}

impl ActorLink {
    /// Starts forwarding run `facts` over `session` for the host's actors from
    /// `first_actor_id`; `host` names it to the learner host.
    pub fn start(
        session: zenoh::Session,
        facts: RunFacts,
        host: &str,
        first_actor_id: u32,
        options: ActorOptions,
    ) -> Result<Self, GatewayError> {
        let keys = Keys::of(&facts.run_id);
        let shared = Arc::new(ActorShared {
            stop: AtomicBool::new(false),
            learner_says_stop: AtomicBool::new(false),
            status: Mutex::new((0, None)),
            weights: Mutex::new(None),
            subscribed: AtomicBool::new(false),
            learner_alive: Mutex::new((true, Instant::now())),
            counts: Mutex::new(ActorCounts::default()),
        });
        let status = {
            let shared = shared.clone();
            session
                .declare_subscriber(&keys.status)
                .callback(move |sample| {
                    if let Ok(s) = wire::open_pod::<ReplayStatus>(&sample.payload().to_bytes()) {
                        let mut slot = shared.status.lock().unwrap_or_else(|e| e.into_inner());
                        *slot = (slot.0 + 1, Some(s));
                    }
                })
                .wait()
                .map_err(zenoh_err("the status subscriber"))?
        };
        let weights = {
            let shared = shared.clone();
            session
                .declare_subscriber(&keys.weights)
                .callback(move |sample| {
                    *shared.weights.lock().unwrap_or_else(|e| e.into_inner()) =
                        Some(sample.payload().to_bytes().into_owned());
                })
                .wait()
                .map_err(zenoh_err("the weights subscriber"))?
        };
        let control = {
            let shared = shared.clone();
            session
                .declare_subscriber(&keys.control)
                .callback(move |sample| {
                    if wire::open(&sample.payload().to_bytes()) == Ok(b"stop") {
                        shared.learner_says_stop.store(true, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(zenoh_err("the control subscriber"))?
        };
        let learner = {
            let shared = shared.clone();
            session
                .liveliness()
                .declare_subscriber(&keys.learner)
                .history(true)
                .callback(move |sample| {
                    *shared
                        .learner_alive
                        .lock()
                        .unwrap_or_else(|e| e.into_inner()) =
                        (sample.kind() == SampleKind::Put, Instant::now());
                })
                .wait()
                .map_err(zenoh_err("the learner host's liveliness subscriber"))?
        };
        let token_key = keys.host(host, first_actor_id);
        let token = session
            .liveliness()
            .declare_token(&token_key)
            .wait()
            .map_err(zenoh_err("this host's liveliness token"))?;
        let mut threads = Threads::default();
        {
            let (session, facts, keys, shared) =
                (session.clone(), facts.clone(), keys.clone(), shared.clone());
            threads.spawn("uplink", move || {
                actor_uplink(&session, &facts, &keys, &shared, &options)
            })?;
        }
        {
            let (facts, shared) = (facts.clone(), shared.clone());
            threads.spawn("downlink", move || actor_downlink(&facts, &shared))?;
        }
        Ok(Self {
            session,
            keys,
            token_key,
            shared,
            threads,
            _declared: (status, weights, control, learner, token),
        })
    }

    /// The learner host asked this host to stop its actors.
    pub fn learner_says_stop(&self) -> bool {
        self.shared.learner_says_stop.load(Ordering::Relaxed)
    }

    /// How long the learner host has been gone (its liveliness token unseen), if it is.
    pub fn learner_gone_for(&self) -> Option<Duration> {
        let (alive, since) = *self
            .shared
            .learner_alive
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        (!alive).then(|| since.elapsed())
    }

    /// Has a status of replay come from the learner host (and been published here)?
    pub fn replay_heard(&self) -> bool {
        self.shared
            .status
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .1
            .is_some()
    }

    /// The counts so far.
    pub fn counts(&self) -> ActorCounts {
        self.shared.counts().clone()
    }

    /// The gateway failed: the reason.
    pub fn failure(&mut self) -> Option<String> {
        self.threads.failure()
    }

    /// Sends what is left, then the actors' `summaries` to the learner host, and closes the
    /// link; the final counts.
    pub fn close(self, summaries: Vec<serde_json::Value>) -> ActorCounts {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.threads.join();
        let bye = Goodbye {
            token: self.token_key.clone(),
            summaries,
        };
        let body = serde_json::to_vec(&bye).unwrap_or_default();
        let _ = self
            .session
            .put(&self.keys.summaries, wire::seal(&[&body]))
            .congestion_control(CongestionControl::Block)
            .wait();
        let counts = self.shared.counts().clone();
        drop(self._declared);
        // Zenoh sends what it holds before the session ends.
        let _ = self.session.close().wait();
        counts
    }
}

/// The full 64-bit counter of `seq` (a step's 32-bit one) near `next`.
fn extend(next: u64, seq: u32) -> u64 {
    let d = seq.wrapping_sub(next as u32) as i32;
    (next as i64 + i64::from(d)).max(0) as u64
}

/// One actor's steps at the actor host's gateway.
struct Outbox {
    unacked: Unacked,
    acknowledged: u64,
    ack_moved: Instant,
    resent: Instant,
    /// The first step taken this round (all kept from it on are to send).
    fresh_from: Option<u64>,
    /// The counter the next step should have when the box opened (replay's
    /// acknowledgement then).
    start: u64,
}

/// Sends `steps` (in order) of `actor` in messages of consecutive steps of at most
/// [`MAX_BATCH_BYTES`] (a larger step alone), each with its lead: the kept step `before`
/// the first (if any) and replay's acknowledgement `acknowledged` say which steps before it
/// will never come. The number of messages.
fn send_steps<'a>(
    publisher: &zenoh::pubsub::Publisher<'_>,
    actor: u32,
    before: Option<u64>,
    acknowledged: u64,
    steps: impl Iterator<Item = (u64, &'a [u8])>,
) -> Result<u64, String> {
    let (mut batch, mut first, mut lead, mut bytes, mut messages) = (Vec::new(), 0, 0, 0, 0);
    let mut flush = |batch: &mut Vec<&[u8]>, first: u64, lead: u32| -> Result<(), String> {
        if !batch.is_empty() {
            publisher
                .put(wire::encode_steps(actor, first, lead, batch))
                .wait()
                .map_err(|e| e.to_string())?;
            batch.clear();
            messages += 1;
        }
        Ok(())
    };
    let mut last = before;
    for (seq, step) in steps {
        let follows = last.is_some_and(|l| seq == l + 1);
        if !batch.is_empty() && (!follows || bytes + step.len() > MAX_BATCH_BYTES) {
            flush(&mut batch, first, lead)?;
            bytes = 0;
        }
        if batch.is_empty() {
            first = seq;
            lead = crate::resend::lead(seq, last, acknowledged);
        }
        batch.push(step);
        bytes += step.len() + 4;
        last = Some(seq);
    }
    flush(&mut batch, first, lead)?;
    Ok(messages)
}

/// The host's actors' steps, episodes, heartbeats and frames to the learner host.
fn actor_uplink(
    session: &zenoh::Session,
    facts: &RunFacts,
    keys: &Keys,
    shared: &ActorShared,
    options: &ActorOptions,
) -> Result<(), String> {
    let node =
        ipc::node(&format!("armrl-gateway-up-{}", facts.run_id)).map_err(|e| e.to_string())?;
    let steps = ipc::steps_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .buffer_size(facts.shape.step_buffer)
        .create()
        .map_err(|e| format!("steps subscriber: {e:?}"))?;
    let episodes = ipc::episodes_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("episodes subscriber: {e:?}"))?;
    let heartbeats = ipc::heartbeats_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("heartbeats subscriber: {e:?}"))?;
    let frames = ipc::frames_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("frames subscriber: {e:?}"))?;
    // The actors may publish now: their steps have a subscriber.
    shared.subscribed.store(true, Ordering::Release);
    let z_steps = session
        .declare_publisher(&keys.steps)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| e.to_string())?;
    let z_small = |key: &str, cc| {
        session
            .declare_publisher(key.to_owned())
            .congestion_control(cc)
            .wait()
            .map_err(|e| e.to_string())
    };
    let z_episodes = z_small(&keys.episodes, CongestionControl::Block)?;
    let z_beats = z_small(&keys.heartbeats, CongestionControl::Drop)?;
    // Recorded episodes are whole or useless: their frames wait for the link as steps do.
    let z_frames = z_small(&keys.frames, CongestionControl::Block)?;

    let mut boxes: Vec<Option<Outbox>> = (0..MAX_ACTORS).map(|_| None).collect();
    let mut status_seen = 0;
    let mut newest: Option<ReplayStatus> = None;
    // Steps taken from shared memory that did not fit, in order (simulation mode waits for
    // room).
    let mut held: std::collections::VecDeque<(usize, u64, Vec<u8>)> = Default::default();
    loop {
        let stopping = shared.stop.load(Ordering::Relaxed);
        let mut idle = true;
        // Acknowledgements.
        {
            let slot = shared.status.lock().unwrap_or_else(|e| e.into_inner());
            if slot.0 != status_seen {
                status_seen = slot.0;
                newest = slot.1;
            }
        }
        if let Some(s) = &newest {
            for (id, b) in boxes.iter_mut().enumerate() {
                if let Some(b) = b {
                    let ack = s.next_seq_per_actor[id];
                    b.unacked.acknowledge(ack);
                    if ack > b.acknowledged {
                        (b.acknowledged, b.ack_moved) = (ack, Instant::now());
                    }
                }
            }
        }
        // Steps, unless one waits for room.
        let mut room = true;
        while let Some((id, seq, bytes)) = held.pop_front() {
            let b = boxes[id].as_mut().expect("held steps have a box");
            match b.unacked.keep(seq, &bytes) {
                Ok(()) => {
                    b.fresh_from.get_or_insert(seq);
                }
                Err(KeepError::Full { .. }) => {
                    held.push_front((id, seq, bytes));
                    room = false;
                    break;
                }
            }
        }
        while room {
            let Ok(Some(sample)) = steps.receive() else {
                break;
            };
            idle = false;
            // One step, or a batch of state steps: each is kept (and acknowledged) alone.
            let Ok(steps) = armrl_proto::steps_of(sample.user_header(), sample.payload()) else {
                shared.counts().samples_refused += 1;
                continue;
            };
            for (head, frame) in steps {
                let id = head.actor_id as usize;
                if id >= MAX_ACTORS {
                    continue;
                }
                let b = boxes[id].get_or_insert_with(|| {
                    let start = newest.map_or(0, |s| s.next_seq_per_actor[id]);
                    Outbox {
                        unacked: Unacked::new(options.max_unacked_bytes),
                        acknowledged: start,
                        ack_moved: Instant::now(),
                        resent: Instant::now(),
                        fresh_from: None,
                        start,
                    }
                });
                let next = held
                    .iter()
                    .rev()
                    .find(|(i, _, _)| *i == id)
                    .map(|(_, seq, _)| seq + 1)
                    .or_else(|| b.unacked.next())
                    .unwrap_or(b.start);
                let seq = extend(next, head.seq);
                let parts = [bytemuck::bytes_of(&head), frame];
                if !room {
                    // An earlier step of the sample waits for room: this one after it.
                    held.push_back((id, seq, parts.concat()));
                    continue;
                }
                let mut kept = b.unacked.keep_parts(seq, &parts);
                if kept.is_err() && options.realtime {
                    // Real time never waits: the oldest kept step makes room, counted (replay
                    // counts it lost unless it arrived already).
                    b.unacked.drop_oldest();
                    shared.counts().steps_dropped += 1;
                    kept = b.unacked.keep_parts(seq, &parts);
                }
                match kept {
                    Ok(()) => {
                        if b.fresh_from.is_none_or(|f| seq < f) {
                            b.fresh_from = Some(seq);
                        }
                    }
                    Err(KeepError::Full { .. }) => {
                        held.push_back((id, seq, parts.concat()));
                        room = false;
                    }
                }
            }
        }
        let (mut forwarded, mut resent, mut messages) = (0, 0, 0);
        let (mut kept, mut max_kept) = (0u64, 0u64);
        for (id, b) in boxes.iter_mut().enumerate() {
            let Some(b) = b else { continue };
            if let Some(from) = b.fresh_from.take() {
                let (before, fresh) = b.unacked.pending_from(from);
                let fresh: Vec<(u64, &[u8])> = fresh.collect();
                forwarded += fresh.len() as u64;
                messages += send_steps(
                    &z_steps,
                    id as u32,
                    before,
                    b.unacked.acknowledged(),
                    fresh.into_iter(),
                )?;
            }
            let quiet = b.ack_moved.elapsed().min(b.resent.elapsed());
            if !b.unacked.is_empty() && quiet > options.resend_after {
                resent += b.unacked.len() as u64;
                messages += send_steps(
                    &z_steps,
                    id as u32,
                    None,
                    b.unacked.acknowledged(),
                    b.unacked.pending(),
                )?;
                b.resent = Instant::now();
            }
            kept += b.unacked.len() as u64;
            max_kept = max_kept.max(b.unacked.bytes() as u64);
        }
        {
            let mut c = shared.counts();
            c.steps_forwarded += forwarded;
            c.steps_resent += resent;
            c.batches += messages;
            c.steps_unacknowledged = kept;
            c.max_kept_bytes = c.max_kept_bytes.max(max_kept);
        }
        while let Ok(Some(e)) = episodes.receive() {
            idle = false;
            z_episodes
                .put(wire::seal(&[bytemuck::bytes_of(&*e)]))
                .wait()
                .map_err(|e| e.to_string())?;
        }
        while let Ok(Some(b)) = heartbeats.receive() {
            let _ = z_beats.put(wire::seal(&[bytemuck::bytes_of(&*b)])).wait();
        }
        while let Ok(Some(f)) = frames.receive() {
            idle = false;
            let _ = z_frames
                .put(wire::seal(&[
                    bytemuck::bytes_of(f.user_header()),
                    f.payload(),
                ]))
                .wait();
        }
        if stopping && idle && held.is_empty() {
            return Ok(());
        }
        if idle {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

/// Replay's status and the newest weights from the learner host, published to the host's
/// actors.
fn actor_downlink(facts: &RunFacts, shared: &ActorShared) -> Result<(), String> {
    let node =
        ipc::node(&format!("armrl-gateway-down-{}", facts.run_id)).map_err(|e| e.to_string())?;
    let status = ipc::replay_status_service(&node, &facts.run_id, &facts.shape)
        .map_err(|e| e.to_string())?
        .publisher_builder()
        .create()
        .map_err(|e| format!("replay-status publisher: {e:?}"))?;
    let weights_service =
        ipc::weights_service(&node, &facts.run_id, &facts.shape).map_err(|e| e.to_string())?;
    let mut weights = None;
    let mut seen = 0;
    while !shared.stop.load(Ordering::Relaxed) {
        let mut idle = true;
        // The first status only once the steps have their subscriber: an actor's first
        // status proves it may publish.
        if shared.subscribed.load(Ordering::Acquire) {
            let newest = {
                let slot = shared.status.lock().unwrap_or_else(|e| e.into_inner());
                (slot.0 != seen).then(|| {
                    seen = slot.0;
                    slot.1
                })
            };
            if let Some(Some(s)) = newest {
                status
                    .send_copy(s)
                    .map_err(|e| format!("publish status: {e:?}"))?;
                idle = false;
            }
        }
        let message = shared
            .weights
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take();
        if let Some(m) = message
            && let Ok((h, body)) = wire::open_headed::<WeightsHeader>(&m)
            && body.len() == h.param_count as usize * 4
        {
            idle = false;
            if weights.is_none() {
                weights = Some(
                    weights_service
                        .publisher_builder()
                        .initial_max_slice_len(h.param_count as usize)
                        .allocation_strategy(AllocationStrategy::PowerOfTwo)
                        .create()
                        .map_err(|e| format!("weights publisher: {e:?}"))?,
                );
            }
            let publisher = weights.as_ref().expect("just made");
            let values: Vec<f32> = body
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            let mut sample = publisher
                .loan_slice_uninit(values.len())
                .map_err(|e| format!("loan weights: {e:?}"))?;
            *sample.user_header_mut() = h;
            sample
                .write_from_slice(&values)
                .send()
                .map_err(|e| format!("publish weights: {e:?}"))?;
            shared.counts().weights_received += 1;
        }
        if idle {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_counters_are_extended_to_64_bits_near_the_expected_one() {
        assert_eq!(extend(10, 10), 10);
        assert_eq!(extend(10, 12), 12);
        // A restarted actor numbering from an earlier acknowledgement.
        assert_eq!(extend(10, 7), 7);
        // Across the 32-bit wrap.
        let next = u64::from(u32::MAX) - 1;
        assert_eq!(extend(next, 3), u64::from(u32::MAX) + 4);
        assert_eq!(extend(5, u32::MAX), 0);
    }

    #[test]
    fn host_keys_are_plain_key_chunks() {
        let k = Keys::of("r1");
        assert_eq!(k.host("lab-2.local", 4), "armrl/r1/hosts/lab-2.local-4");
        assert_eq!(k.host("a/b*c", 0), "armrl/r1/hosts/a_b_c-0");
        assert_eq!(k.steps, "armrl/r1/steps");
    }
}
