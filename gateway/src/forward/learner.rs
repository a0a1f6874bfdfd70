//! The learner host's end of the link: hellos answered, steps, episodes and frames from the
//! actor hosts published into this host's services, replay's status and the weights out.

use super::{
    GatewayError, Goodbye, Keys, MAX_BATCH_BYTES, RunFacts, Threads, steps_publisher, zenoh_err,
};
use crate::wire::{self, Control, WireError};
use armrl_proto::ipc::{self, Ipc};
use armrl_proto::{EpisodeStats, FrameHeader, Heartbeat, MAX_ACTORS, ReplayStatus, Step};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::{AllocationStrategy, BackpressureStrategy};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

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
    /// It was disconnected for what it sent (a message under its actor ids that could not
    /// be read): why. Nothing under its ids is taken from then on.
    pub expelled: Option<String>,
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
    /// was given (or of a host disconnected).
    pub messages_refused: u64,
    /// Hosts disconnected for a message of steps that could not be read.
    pub hosts_expelled: u64,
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
    /// Hosts disconnected, to be told so: their liveliness key, why, and since when.
    expelling: Vec<(String, String, Instant)>,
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

    /// The host given `actor_id`.
    fn owner(&mut self, actor_id: u32) -> Option<&mut RemoteHost> {
        self.hosts
            .iter_mut()
            .find(|h| (h.first_actor_id..h.first_actor_id + h.actors).contains(&actor_id))
    }

    /// `actor_id` was given to a host, not disconnected: what comes under it is taken.
    fn given(&mut self, actor_id: u32) -> bool {
        self.owner(actor_id).is_some_and(|h| h.expelled.is_none())
    }

    /// The host given `actor_id` sent `e` under it: it is disconnected (told so, everything
    /// under its ids refused from now on; what replay has of its actors stays), counted and
    /// said. The message is refused and counted either way. Whether a host was
    /// disconnected (one that already was, or an id no host was given: no).
    fn expel(&mut self, actor_id: u32, e: &WireError) -> bool {
        self.counts.messages_refused += 1;
        let why = e.to_string();
        let Some(h) = self.owner(actor_id).filter(|h| h.expelled.is_none()) else {
            self.notice_once(format!("refused from an actor host: {why}"));
            return false;
        };
        h.expelled = Some(why.clone());
        let (name, token) = (h.name.clone(), h.token.clone());
        self.counts.hosts_expelled += 1;
        self.notice(format!(
            "actor host {name} sent {why} under actor id {actor_id}: refused and disconnected (what replay acknowledged of its actors stays; nothing under its ids is taken from now on)"
        ));
        self.expelling.push((token, why, Instant::now()));
        true
    }

    /// Gives `host`, which asks for `n` actors, the next `n` actor ids (never given twice in
    /// a run) and adds it to the hosts: `offer` with its ids filled in, or why not.
    fn give_ids(
        &mut self,
        keys: &Keys,
        offer: &crate::RunOffer,
        host: &str,
        n: u32,
    ) -> Result<crate::RunOffer, String> {
        let left = MAX_ACTORS as u32 - self.next_actor_id.min(MAX_ACTORS as u32);
        if n == 0 {
            return Err("it asked for no actors (--actors 0)".into());
        }
        if n > left {
            return Err(format!(
                "it asked for {n} actors and the run has {left} actor ids left (of {MAX_ACTORS}, never given twice in a run)"
            ));
        }
        let first = self.next_actor_id;
        self.next_actor_id += n;
        self.hosts.push(RemoteHost {
            name: host.to_owned(),
            first_actor_id: first,
            actors: n,
            connected: false,
            left: false,
            came: false,
            expelled: None,
            token: keys.host(host, first),
            lost_at: None,
        });
        Ok(crate::RunOffer {
            first_actor_id: first,
            actors: n,
            ..offer.clone()
        })
    }

    /// The liveliness token `key` of a host was put (`up`) or deleted: its link is up or
    /// down. A host is said as it joins and when its link comes back; a lost link is marked
    /// to be said later.
    fn host_link(&mut self, key: String, up: bool) {
        let Some(i) = self.hosts.iter().position(|h| h.token == key) else {
            return;
        };
        let was = self.hosts[i].connected;
        self.hosts[i].connected = up;
        let name = self.hosts[i].name.clone();
        if was && !up {
            // Said later, unless its goodbye comes meanwhile.
            self.hosts[i].lost_at = Some(Instant::now());
        } else if !was && up {
            if !self.hosts[i].came {
                self.hosts[i].came = true;
                let (first, n) = (self.hosts[i].first_actor_id, self.hosts[i].actors);
                let ids = if n == 1 {
                    format!("1 actor (id {first})")
                } else {
                    format!("{n} actors (ids {first}..{})", first + n - 1)
                };
                self.notice(format!("actor host {name} joined with {ids}"));
            } else if self.hosts[i].lost_at.take().is_none() && self.said.contains(&key) {
                self.notice(format!("actor host {name}: link back"));
            }
            if !self.said.contains(&key) {
                self.said.push(key);
            }
        }
    }

    /// A host's goodbye `bye`: the summaries of actors with ids some host was given are
    /// written to `summaries_dir/actor-<id>.json`, and the host is marked as left and said.
    fn goodbye(&mut self, bye: &Goodbye, summaries_dir: &Path) {
        for s in &bye.summaries {
            let id = s["actor_id"].as_u64().unwrap_or(u64::MAX);
            if id < MAX_ACTORS as u64 && self.given(id as u32) {
                let path = summaries_dir.join(format!("actor-{id}.json"));
                let _ = std::fs::write(&path, serde_json::to_string_pretty(s).unwrap_or_default());
            }
        }
        if let Some(h) = self.hosts.iter_mut().find(|h| h.token == bye.token) {
            h.left = true;
            let name = h.name.clone();
            let n = bye.summaries.len();
            self.notice(format!(
                "actor host {name} left ({n} actor {})",
                if n == 1 { "summary" } else { "summaries" }
            ));
        }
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
                move |host, n| shared.state().give_ids(&keys, &offer, host, n),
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
                    shared.state().host_link(key, up);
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
                    shared.state().goodbye(&bye, &summaries_dir);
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

    /// Hosts still connected that have not said goodbye (nor were disconnected).
    pub fn hosts_staying(&self) -> usize {
        self.shared
            .state()
            .hosts
            .iter()
            .filter(|h| h.connected && !h.left && h.expelled.is_none())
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

type LearnerThread = fn(&zenoh::Session, &RunFacts, &Keys, &LearnerShared) -> Result<(), String>;

/// Steps, episodes and frames from the actor hosts into this host's services.
fn learner_uplink(
    session: &zenoh::Session,
    facts: &RunFacts,
    keys: &Keys,
    shared: &LearnerShared,
) -> Result<(), String> {
    let text = |e: &dyn std::fmt::Display| e.to_string();
    let node = ipc::node(&format!("armrl-gateway-in-{}", facts.services)).map_err(|e| text(&e))?;
    let steps = steps_publisher(&node, facts, BackpressureStrategy::RetryUntilDelivered)
        .map_err(|e| text(&e))?;
    let episodes = ipc::episodes_service(&node, &facts.services, &facts.shape)
        .map_err(|e| text(&e))?
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| format!("episodes publisher: {e:?}"))?;
    // A recorder that falls behind a burst of frames (a recorded episode arrives at once)
    // is waited for a little, then its frames are dropped and counted.
    let frames = ipc::frames_service(&node, &facts.services, &facts.shape)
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
    let status = ipc::replay_status_service(&node, &facts.services, &facts.shape)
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

    let mut expected = Expected::default();
    let mut waiting = None;
    while !shared.stop.load(Ordering::Relaxed) {
        while let Ok(Some(s)) = status.receive() {
            expected.heard(*s);
        }
        let mut idle = true;
        for _ in 0..64 {
            let Some(sample) = waiting.take().or_else(|| z_steps.try_recv().ok().flatten()) else {
                break;
            };
            idle = false;
            let bytes = sample.payload().to_bytes();
            steps_in(shared, facts, &steps, &mut expected, &bytes)?;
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
            frame_in(shared, &frames, &bytes);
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

/// What this gateway knows of the steps replay has of each actor.
///
/// The actor hosts keep every step until replay acknowledges it, and replay acknowledges a
/// step once its log has it on disk: a restarted replay has every step it acknowledged, and
/// the hosts send it the rest again. So the steps go into replay as a keeping sender's
/// ([`armrl_proto::step_flags::KEEPS`]): a replay restarted before this gateway heard it
/// discards what leaves a gap (it comes again) instead of counting the gap lost.
#[derive(Debug)]
struct Expected {
    /// The step replay expects next of each actor, as far as this gateway knows: what
    /// replay said, or past what this gateway published since.
    next: [u64; MAX_ACTORS],
    /// One past the newest step of each actor published into replay, over every replay
    /// process: a step before it may be in replay already (published to a restarted replay
    /// before its status came), and goes as sent again.
    published: [u64; MAX_ACTORS],
    /// The newest acknowledgement heard of each actor: the actor hosts keep its steps from
    /// it on.
    acked: [u64; MAX_ACTORS],
    /// After the restart of a replay without its log (`durability: none`) that lacks steps
    /// it had acknowledged: no host keeps them any more, so the actor's next batch is taken
    /// wherever it starts and the gap declared lost.
    resync: [bool; MAX_ACTORS],
    /// The epoch of the replay heard last (`None` before its first status).
    epoch: Option<u64>,
}

impl Default for Expected {
    fn default() -> Self {
        Self {
            next: [0; MAX_ACTORS],
            published: [0; MAX_ACTORS],
            acked: [0; MAX_ACTORS],
            resync: [false; MAX_ACTORS],
            epoch: None,
        }
    }
}

impl Expected {
    /// Takes replay's status `s`: a replay of a new epoch is believed as it is (an actor
    /// resynced if the replay lacks what an earlier one acknowledged), otherwise no counter
    /// goes back.
    fn heard(&mut self, s: ReplayStatus) {
        if self.epoch != Some(s.epoch) {
            if self.epoch.is_some() {
                for ((r, has), acked) in self
                    .resync
                    .iter_mut()
                    .zip(s.received_seq_per_actor)
                    .zip(self.acked)
                {
                    *r = has < acked;
                }
            }
            self.epoch = Some(s.epoch);
            self.next = s.received_seq_per_actor;
        }
        for (e, n) in self.next.iter_mut().zip(s.received_seq_per_actor) {
            *e = (*e).max(n);
        }
        for (a, n) in self.acked.iter_mut().zip(s.next_seq_per_actor) {
            *a = (*a).max(n);
        }
    }

    /// Marks `step` (counter `seq`, its actor `id`'s next to publish) as a keeping sender's
    /// for replay: sent again if it may have been published before, and past a gap (steps
    /// its host declared it no longer has, or a resync's) with the gap declared.
    fn stamp(&self, id: usize, seq: u64, step: &mut Step) {
        use armrl_proto::step_flags::{KEEPS, RESENT};
        step.flags = (step.flags & !RESENT) | KEEPS;
        step.lead = 0;
        let next = self.next[id];
        if seq > next {
            step.flags |= RESENT;
            step.lead = u32::try_from(seq - next).unwrap_or(u32::MAX);
        } else if seq < self.published[id] {
            step.flags |= RESENT;
        }
    }
}

/// One message of steps from an actor host, `bytes`, into replay through `steps`: refused
/// if damaged or of an actor id no host was given, discarded if it does not follow what
/// replay has of its actor (it comes again), else the steps replay lacks are published and
/// counted.
fn steps_in(
    shared: &LearnerShared,
    facts: &RunFacts,
    steps: &Publisher<Ipc, [u8], Step>,
    expected: &mut Expected,
    bytes: &[u8],
) -> Result<(), String> {
    let max = wire::max_steps_message(MAX_BATCH_BYTES, facts.frame_bytes);
    let parsed = if bytes.len() > max {
        Err(WireError::Oversized {
            bytes: bytes.len(),
            max,
        })
    } else {
        wire::StepsView::parse(bytes)
    };
    let batch = match parsed {
        Ok(b) => b,
        Err(e) => {
            // A host that sends what it cannot have made (a bug, another build, a hostile
            // peer holding the run's credentials) is disconnected.
            match wire::claimed_actor(bytes) {
                Some(id) => {
                    shared.state().expel(id, &e);
                }
                None => refuse(shared, &e),
            }
            return Ok(());
        }
    };
    let id = batch.actor_id as usize;
    if id >= MAX_ACTORS || !shared.state().given(batch.actor_id) {
        let mut st = shared.state();
        st.counts.messages_refused += 1;
        st.notice_once(format!(
            "steps of actor {id} arrived, an id no actor host was given: refused"
        ));
        return Ok(());
    }
    let starts = batch.first_seq - u64::from(batch.lead).min(batch.first_seq);
    let resynced = std::mem::take(&mut expected.resync[id]);
    if starts > expected.next[id] && !resynced {
        // Steps before it were lost on the link: it comes again, after them.
        shared.state().counts.batches_out_of_order += 1;
        return Ok(());
    }
    let (published, skipped) = publish_steps(shared, facts, steps, &batch, expected)?;
    let mut st = shared.state();
    st.counts.steps_in += published;
    st.counts.repeats_skipped += skipped;
    Ok(())
}

/// Publishes the steps of `batch` from the one replay expects next of the actor on
/// (`expected`, moved past each step published) through `steps`: state steps batched, a
/// step with a frame alone. Stops at a malformed step (refused). The steps published, and
/// those skipped because replay has them.
fn publish_steps(
    shared: &LearnerShared,
    facts: &RunFacts,
    steps: &Publisher<Ipc, [u8], Step>,
    batch: &wire::StepsView<'_>,
    expected: &mut Expected,
) -> Result<(u64, u64), String> {
    let id = batch.actor_id as usize;
    let (mut published, mut skipped) = (0, 0);
    // State steps go into replay batched, as local actors send theirs.
    let mut out = ipc::StepBatch::default();
    for (i, bytes) in batch.steps.iter().copied().enumerate() {
        let seq = batch.first_seq + i as u64;
        if seq < expected.next[id] {
            skipped += 1;
            continue;
        }
        let Some(head) = bytes.get(..size_of::<Step>()) else {
            let e = WireError::Malformed("a step shorter than its header");
            shared.state().expel(batch.actor_id, &e);
            break;
        };
        let mut step: Step = bytemuck::pod_read_unaligned(head);
        if step.actor_id != batch.actor_id || step.seq != seq as u32 {
            let e = WireError::Malformed("a step of another actor or counter");
            shared.state().expel(batch.actor_id, &e);
            break;
        }
        step.seq = seq as u32;
        expected.stamp(id, seq, &mut step);
        let mut frame = &bytes[size_of::<Step>()..];
        if frame.len() != facts.frame_bytes {
            // Replay refuses (and counts) a step of the wrong shape.
            frame = &[];
        }
        expected.next[id] = seq + 1;
        expected.published[id] = expected.published[id].max(seq + 1);
        published += 1;
        if frame.is_empty() {
            if out.push(step) {
                out.send(steps)?;
            }
            continue;
        }
        out.send(steps)?;
        let mut sample = steps
            .loan_slice_uninit(frame.len())
            .map_err(|e| format!("loan step: {e:?}"))?;
        *sample.user_header_mut() = step;
        sample
            .write_from_slice(frame)
            .send()
            .map_err(|e| format!("publish step: {e:?}"))?;
    }
    out.send(steps)?;
    Ok((published, skipped))
}

/// One recorded frame message from an actor host, `bytes`, published to the recorder
/// through `frames`; refused if damaged, counted dropped (in instants) if no recorder
/// took it.
fn frame_in(shared: &LearnerShared, frames: &Publisher<Ipc, [u8], FrameHeader>, bytes: &[u8]) {
    match wire::open_headed::<FrameHeader>(bytes) {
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
    let node = ipc::node(&format!("armrl-gateway-weights-{}", facts.services))
        .map_err(|e| e.to_string())?;
    let weights = ipc::weights_service(&node, &facts.services, &facts.shape)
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
    let node = ipc::node(&format!("armrl-gateway-status-{}", facts.services))
        .map_err(|e| e.to_string())?;
    let status = ipc::replay_status_service(&node, &facts.services, &facts.shape)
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
        if stop_at.elapsed() > Duration::from_millis(200) {
            let mut say = Vec::new();
            if shared.stop_remote.load(Ordering::Relaxed) {
                say.push(Control::Stop);
            }
            // A disconnected host is told so for a while (a message may be lost on a
            // congested link); it closes its link as it hears it.
            shared
                .state()
                .expelling
                .retain(|(_, _, since)| since.elapsed() < Duration::from_secs(30));
            for (token, why, _) in &shared.state().expelling {
                say.push(Control::Expel {
                    token: token.clone(),
                    why: why.clone(),
                });
            }
            for c in say {
                session
                    .put(&keys.control, c.encode())
                    .wait()
                    .map_err(|e| e.to_string())?;
            }
            stop_at = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use armrl_proto::step_flags::{KEEPS, RESENT};

    fn status(epoch: u64, acked: u64, received: u64) -> ReplayStatus {
        let mut s: ReplayStatus = bytemuck::Zeroable::zeroed();
        s.epoch = epoch;
        s.next_seq_per_actor[0] = acked;
        s.received_seq_per_actor[0] = received;
        s
    }

    fn stamped(e: &Expected, seq: u64) -> (u32, u32) {
        let mut step = Step::zeroed();
        step.flags = RESENT;
        e.stamp(0, seq, &mut step);
        (step.flags & (KEEPS | RESENT), step.lead)
    }

    #[test]
    fn a_host_that_sends_what_it_cannot_have_made_is_disconnected_once() {
        let keys = Keys::of("r1");
        let offer = crate::RunOffer {
            run_id: "r1".into(),
            experiment_yaml: String::new(),
            context: serde_json::Value::Null,
            first_actor_id: 0,
            actors: 0,
        };
        let mut st = LearnerState::default();
        st.give_ids(&keys, &offer, "a", 2).unwrap();
        st.give_ids(&keys, &offer, "b", 1).unwrap();
        assert!(st.given(1) && st.given(2));
        let lying = WireError::Malformed("more steps than bytes");
        assert!(st.expel(1, &lying));
        // Both of its ids are closed; the other host's stays open.
        assert!(!st.given(0) && !st.given(1) && st.given(2));
        assert!(!st.expel(0, &lying), "disconnected once");
        assert!(!st.expel(9, &lying), "an id no host was given");
        assert_eq!(
            (st.counts.hosts_expelled, st.counts.messages_refused),
            (1, 3)
        );
        assert_eq!(st.expelling.len(), 1);
        assert_eq!(st.expelling[0].0, keys.host("a", 0));
        let said = st.notices.join("\n");
        assert!(
            said.contains("actor host a sent a malformed steps message (more steps than bytes) under actor id 1: refused and disconnected"),
            "{said}"
        );
        assert_eq!(
            st.hosts[0].expelled.as_deref(),
            Some(lying.to_string().as_str())
        );
    }

    #[test]
    fn a_restarted_replay_with_its_log_is_waited_for_and_one_without_is_resynced() {
        let mut e = Expected::default();
        e.heard(status(1, 100, 120));
        assert_eq!(e.next[0], 120);
        // An older status of the same replay moves nothing back.
        e.heard(status(1, 90, 110));
        assert_eq!((e.next[0], e.acked[0]), (120, 100));
        // Published up to 150, then replay restarted with everything it acknowledged (and
        // more): believed as it is, no resync — the hosts keep the rest.
        e.next[0] = 150;
        e.published[0] = 150;
        e.heard(status(2, 110, 110));
        assert_eq!((e.next[0], e.resync[0]), (110, 110 < 100));
        // A step before the newest published goes as sent again; the next new one plainly.
        assert_eq!(stamped(&e, 110), (KEEPS | RESENT, 0));
        e.next[0] = 149;
        assert_eq!(stamped(&e, 149), (KEEPS | RESENT, 0));
        e.next[0] = 150;
        assert_eq!(stamped(&e, 150), (KEEPS, 0));
        // A step past a gap its host declared: sent again, the gap declared.
        assert_eq!(stamped(&e, 160), (KEEPS | RESENT, 10));
        // A replay without its log that lacks what was acknowledged (110): resynced.
        e.heard(status(3, 50, 50));
        assert!(e.resync[0]);
        assert_eq!(e.next[0], 50);
        assert!(!e.resync[1], "an actor without steps is not resynced");
    }
}
