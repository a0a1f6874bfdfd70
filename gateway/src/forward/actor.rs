//! An actor host's end of the link: its actors' steps out in batches, each kept until
//! replay acknowledges it, and replay's status and the weights into this host's services.

use super::{GatewayError, Goodbye, Keys, MAX_BATCH_BYTES, RunFacts, Threads, zenoh_err};
use crate::resend::{KeepError, Unacked};
use crate::wire::{self};
use armrl_proto::ipc::{self};
use armrl_proto::{MAX_ACTORS, ReplayStatus, Step, WeightsHeader};
use iceoryx2::prelude::AllocationStrategy;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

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
    /// The learner host disconnected this host: why.
    expelled: Mutex<Option<String>>,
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
            expelled: Mutex::new(None),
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
        let token_key = keys.host(host, first_actor_id);
        let control = {
            let (shared, ours) = (shared.clone(), token_key.clone());
            session
                .declare_subscriber(&keys.control)
                .callback(
                    move |sample| match wire::Control::decode(&sample.payload().to_bytes()) {
                        Some(wire::Control::Stop) => {
                            shared.learner_says_stop.store(true, Ordering::Relaxed);
                        }
                        Some(wire::Control::Expel { token, why }) if token == ours => {
                            *shared.expelled.lock().unwrap_or_else(|e| e.into_inner()) = Some(why);
                        }
                        _ => {}
                    },
                )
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

    /// The learner host disconnected this host, for what it sent: why.
    pub fn expelled(&self) -> Option<String> {
        self.shared
            .expelled
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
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
    /// A new replay process was heard: every kept step goes to it at the next send, not
    /// after [`ActorOptions::resend_after`] without an acknowledgement.
    resend_now: bool,
}

/// The uplink's steps between the host's actors and the link: a box of kept steps per
/// actor, replay's newest status, and the steps taken that wait for room.
struct Outboxes<'a> {
    shared: &'a ActorShared,
    options: &'a ActorOptions,
    /// One per actor id, opened at the actor's first step.
    boxes: Vec<Option<Outbox>>,
    /// The number of the newest status taken (each is numbered as it comes).
    status_seen: u64,
    newest: Option<ReplayStatus>,
    /// Steps taken from shared memory that did not fit, in order (simulation mode waits
    /// for room).
    held: std::collections::VecDeque<(usize, u64, Vec<u8>)>,
}

impl Outboxes<'_> {
    /// Takes the newest status from the learner host, if another came, and lets each box
    /// release the steps replay acknowledged.
    fn acknowledge(&mut self) {
        {
            let slot = self.shared.status.lock().unwrap_or_else(|e| e.into_inner());
            if slot.0 != self.status_seen {
                self.status_seen = slot.0;
                let restarted = self
                    .newest
                    .zip(slot.1)
                    .is_some_and(|(old, new)| old.epoch != new.epoch);
                if restarted {
                    for b in self.boxes.iter_mut().flatten() {
                        b.resend_now = true;
                    }
                }
                self.newest = slot.1;
            }
        }
        if let Some(s) = &self.newest {
            for (id, b) in self.boxes.iter_mut().enumerate() {
                if let Some(b) = b {
                    let ack = s.next_seq_per_actor[id];
                    b.unacked.acknowledge(ack);
                    if ack > b.acknowledged {
                        (b.acknowledged, b.ack_moved) = (ack, Instant::now());
                    }
                }
            }
        }
    }

    /// Keeps the held steps, oldest first, until one does not fit (it waits on); whether
    /// all did, so that there is room to take more.
    fn keep_held(&mut self) -> bool {
        let mut room = true;
        while let Some((id, seq, bytes)) = self.held.pop_front() {
            let b = self.boxes[id].as_mut().expect("held steps have a box");
            match b.unacked.keep(seq, &bytes) {
                Ok(()) => {
                    b.fresh_from.get_or_insert(seq);
                }
                Err(KeepError::Full { .. }) => {
                    self.held.push_front((id, seq, bytes));
                    room = false;
                    break;
                }
            }
        }
        room
    }

    /// Keeps step `head` with its `frame` in its actor's box (opened at the actor's first
    /// step), or holds it if it does not fit or an earlier step waits (no `room`): a
    /// real-time host drops its oldest kept step instead (counted). Whether there is room
    /// still.
    fn keep(&mut self, head: Step, frame: &[u8], room: bool) -> bool {
        let id = head.actor_id as usize;
        if id >= MAX_ACTORS {
            return room;
        }
        let b = self.boxes[id].get_or_insert_with(|| {
            let start = self.newest.map_or(0, |s| s.next_seq_per_actor[id]);
            Outbox {
                unacked: Unacked::new(self.options.max_unacked_bytes),
                acknowledged: start,
                ack_moved: Instant::now(),
                resent: Instant::now(),
                fresh_from: None,
                start,
                resend_now: false,
            }
        });
        let next = self
            .held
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
            self.held.push_back((id, seq, parts.concat()));
            return false;
        }
        let mut kept = b.unacked.keep_parts(seq, &parts);
        if kept.is_err() && self.options.realtime {
            // Real time never waits: the oldest kept step makes room, counted (replay
            // counts it lost unless it arrived already).
            b.unacked.drop_oldest();
            self.shared.counts().steps_dropped += 1;
            kept = b.unacked.keep_parts(seq, &parts);
        }
        match kept {
            Ok(()) => {
                if b.fresh_from.is_none_or(|f| seq < f) {
                    b.fresh_from = Some(seq);
                }
                true
            }
            Err(KeepError::Full { .. }) => {
                self.held.push_back((id, seq, parts.concat()));
                false
            }
        }
    }

    /// Sends each box's steps taken this round, and all it keeps again when replay
    /// acknowledged none of them for [`ActorOptions::resend_after`]; counts what was sent
    /// and what is kept.
    fn send(&mut self, z_steps: &zenoh::pubsub::Publisher<'_>) -> Result<(), String> {
        let (mut forwarded, mut resent, mut messages) = (0, 0, 0);
        let (mut kept, mut max_kept) = (0u64, 0u64);
        for (id, b) in self.boxes.iter_mut().enumerate() {
            let Some(b) = b else { continue };
            if let Some(from) = b.fresh_from.take() {
                let (before, fresh) = b.unacked.pending_from(from);
                let fresh: Vec<(u64, &[u8])> = fresh.collect();
                forwarded += fresh.len() as u64;
                messages += send_steps(
                    z_steps,
                    id as u32,
                    before,
                    b.unacked.acknowledged(),
                    fresh.into_iter(),
                )?;
            }
            let quiet = b.ack_moved.elapsed().min(b.resent.elapsed());
            let resend = std::mem::take(&mut b.resend_now) || quiet > self.options.resend_after;
            if !b.unacked.is_empty() && resend {
                resent += b.unacked.len() as u64;
                messages += send_steps(
                    z_steps,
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
        let mut c = self.shared.counts();
        c.steps_forwarded += forwarded;
        c.steps_resent += resent;
        c.batches += messages;
        c.steps_unacknowledged = kept;
        c.max_kept_bytes = c.max_kept_bytes.max(max_kept);
        Ok(())
    }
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
        ipc::node(&format!("armrl-gateway-up-{}", facts.services)).map_err(|e| e.to_string())?;
    let steps = ipc::steps_service(&node, &facts.services, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .buffer_size(facts.shape.step_buffer)
        .create()
        .map_err(|e| format!("steps subscriber: {e:?}"))?;
    let episodes = ipc::episodes_service(&node, &facts.services, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("episodes subscriber: {e:?}"))?;
    let heartbeats = ipc::heartbeats_service(&node, &facts.services, &facts.shape)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("heartbeats subscriber: {e:?}"))?;
    let frames = ipc::frames_service(&node, &facts.services, &facts.shape)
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

    let mut out = Outboxes {
        shared,
        options,
        boxes: (0..MAX_ACTORS).map(|_| None).collect(),
        status_seen: 0,
        newest: None,
        held: Default::default(),
    };
    loop {
        let stopping = shared.stop.load(Ordering::Relaxed);
        let mut idle = true;
        out.acknowledge();
        // Steps, unless one waits for room.
        let mut room = out.keep_held();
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
                room = out.keep(head, frame, room);
            }
        }
        out.send(&z_steps)?;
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
        if stopping && idle && out.held.is_empty() {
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
        ipc::node(&format!("armrl-gateway-down-{}", facts.services)).map_err(|e| e.to_string())?;
    let status = ipc::replay_status_service(&node, &facts.services, &facts.shape)
        .map_err(|e| e.to_string())?
        .publisher_builder()
        .create()
        .map_err(|e| format!("replay-status publisher: {e:?}"))?;
    let weights_service =
        ipc::weights_service(&node, &facts.services, &facts.shape).map_err(|e| e.to_string())?;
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
}
