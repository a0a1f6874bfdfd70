//! The replay process loop: drain steps from the actors into the ring, answer the learner's
//! sample requests as the rate limiter allows, publish the limiter's insert credit.
//!
//! The receiver polls and sleeps `idle_sleep_us` only when a whole pass found nothing to do.
//! A purely event-driven receiver would sleep on every message and pay the wake-up of an idle
//! core (about 45 µs on these VMs) per step; a pure spin would take a core from the actors
//! and the learner on a 2-core machine. `armrl bench transport` measures both.

use crate::Config;
use crate::buffer::{InsertError, StepRing};
use crate::rate_limiter::SampleToInsertRatio;
use crate::sampler::UniformSampler;
use armrl_proto::ipc::{self, IpcError};
use armrl_proto::{BatchHeader, BatchLayout, MAX_ACTORS, ReplayStatus, RunContext, role_kind};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::update_connections::UpdateConnections;
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why the replay service stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Shared-memory setup failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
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
}

type PendingRequest = ActiveRequest<ipc::Ipc, armrl_proto::SampleRequest, (), [f32], BatchHeader>;

/// Runs the replay service until `shutdown` is set, then drains what the actors already sent
/// and returns the counts.
pub fn run(
    config: &Config,
    ctx: &RunContext,
    seed: u64,
    shutdown: &AtomicBool,
) -> Result<ReplaySummary, ReplayError> {
    let node = ipc::node(&format!("armrl-replay-{}", ctx.run_id))?;
    let steps = ipc::steps_service(&node, &ctx.run_id, &ctx.shape)?;
    let status_svc = ipc::replay_status_service(&node, &ctx.run_id, &ctx.shape)?;
    let sample_svc = ipc::sample_service(&node, &ctx.run_id, &ctx.shape)?;

    let subscriber = steps
        .subscriber_builder()
        .buffer_size(ctx.shape.step_buffer)
        .create()
        .map_err(|e| IpcError::port("subscriber", "steps", e))?;
    let status_pub = status_svc
        .publisher_builder()
        .create()
        .map_err(|e| IpcError::port("publisher", "replay-status", e))?;
    let max_layout = BatchLayout {
        frame_bytes: ctx.spec.frame.bytes(),
        frame_stack: ctx.frame_stack,
        ..BatchLayout::state(ctx.batch_size, ctx.spec.obs_dim, ctx.spec.action_dim)
    };
    let server = sample_svc
        .server_builder()
        .initial_max_slice_len(max_layout.len())
        .max_loaned_responses_per_request(1)
        .create()
        .map_err(|e| IpcError::port("server", "sample", e))?;

    let mut ring = StepRing::with_frames(
        config.capacity,
        ctx.spec.obs_dim,
        ctx.spec.action_dim,
        ctx.spec.frame.bytes(),
    );
    let mut limiter = SampleToInsertRatio::new(config.rate_limiter());
    let mut sampler = UniformSampler::new(seed);
    let mut summary = ReplaySummary::default();
    let mut per_actor = [0u64; MAX_ACTORS];
    let mut pending: VecDeque<PendingRequest> = VecDeque::new();
    let idle = Duration::from_micros(config.idle_sleep_us);
    let mut last_status = Instant::now();
    let mut status_dirty = true;
    let mut draining_since: Option<Instant> = None;

    let mut heart = ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::REPLAY, 0)?;
    loop {
        heart.beat();
        let mut busy = false;

        // Steps: copy out of shared memory at once, so the actors' buffers stay free.
        for _ in 0..4096 {
            let Some(sample) = subscriber
                .receive()
                .map_err(|e| port_err("receive step", e))?
            else {
                break;
            };
            busy = true;
            let step = *sample.user_header();
            match ring.insert_with_frame(&step, sample.payload()) {
                Ok(()) => {
                    limiter.on_insert();
                    per_actor[step.actor_id as usize] += 1;
                }
                Err(e) => {
                    summary.rejected_total += 1;
                    if summary.first_rejection.is_none() {
                        summary.first_rejection = Some(e.to_string());
                    }
                    // A misshapen step from a valid actor id still counts as received, so the
                    // actor's wait for its acknowledgement ends.
                    if !matches!(e, InsertError::ActorId { .. }) {
                        per_actor[step.actor_id as usize] += 1;
                    }
                }
            }
            status_dirty = true;
        }

        // Sample requests, served in arrival order as the limiter allows.
        while let Some(request) = server
            .receive()
            .map_err(|e| port_err("receive request", e))?
        {
            pending.push_back(request);
            busy = true;
        }
        while let Some(request) = pending.front() {
            let n = request.batch_size as usize;
            if n == 0 || n > ctx.batch_size {
                // A malformed request: answer nothing and drop it, which closes the stream.
                pending.pop_front();
                continue;
            }
            if !request.is_connected() {
                // Its learner is gone (it died and is being restarted): nobody to answer.
                pending.pop_front();
                summary.requests_abandoned += 1;
                continue;
            }
            if !limiter.can_sample(n as u64) || ring.num_transitions() == 0 {
                break;
            }
            let request = pending.pop_front().expect("front exists");
            let layout = BatchLayout {
                batch_size: n,
                ..max_layout
            };
            let mut response = match request.loan_slice(layout.len()) {
                Ok(r) => r,
                // The learner went away between the check and the loan.
                Err(_) if !request.is_connected() => {
                    summary.requests_abandoned += 1;
                    continue;
                }
                Err(e) => return Err(port_err("loan batch", e)),
            };
            sampler.sample_into(&ring, &layout, response.payload_mut());
            *response.user_header_mut() = BatchHeader {
                seq: request.seq,
                batch_size: n as u32,
                obs_dim: layout.obs_dim as u32,
                action_dim: layout.action_dim as u32,
                frame_stack: layout.frame_stack as u32,
                replay_size: ring.len() as u64,
                inserts_total: limiter.inserts(),
                frame_bytes: layout.frame_bytes as u32,
                reserved: 0,
            };
            if let Err(e) = response.send() {
                if request.is_connected() {
                    return Err(port_err("send batch", e));
                }
                summary.requests_abandoned += 1;
                continue;
            }
            // Counted once delivered: a batch its learner never got is not a sample.
            limiter.on_sample(n as u64);
            summary.batches_served += 1;
            busy = true;
            status_dirty = true;
        }

        // Fresh credit matters to actors in simulation mode; a heartbeat keeps late
        // subscribers and the supervisor informed when nothing changes.
        let since_status = last_status.elapsed();
        if (status_dirty && since_status >= Duration::from_micros(200))
            || since_status >= Duration::from_millis(100)
        {
            let mut status = ReplayStatus::zeroed();
            status.size = ring.len() as u64;
            status.inserts_total = limiter.inserts();
            status.samples_total = limiter.samples();
            status.rejected_total = summary.rejected_total;
            status.insert_credit = limiter.insert_credit();
            status.inserts_per_actor = per_actor;
            status_pub
                .send_copy(status)
                .map_err(|e| port_err("publish status", e))?;
            status_pub
                .update_connections()
                .map_err(|e| port_err("update connections", e))?;
            last_status = Instant::now();
            status_dirty = false;
        }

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

    summary.size = ring.len() as u64;
    summary.inserts_total = limiter.inserts();
    summary.samples_total = limiter.samples();
    summary.transitions = ring.num_transitions() as u64;
    let used = per_actor.iter().rposition(|&n| n > 0).map_or(0, |i| i + 1);
    summary.inserts_per_actor = per_actor[..used].to_vec();
    Ok(summary)
}
