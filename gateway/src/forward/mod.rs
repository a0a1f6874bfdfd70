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
//!
//! The two sides live apart: [`learner`] (the learner host's end) and [`actor`] (an actor
//! host's); what they share is here.

mod actor;
mod learner;

pub use actor::{ActorCounts, ActorLink, ActorOptions};
pub use learner::{LearnerCounts, LearnerLink, RemoteHost};

use armrl_proto::ipc::{self, Ipc, IpcError, RunShape};
use armrl_proto::{Step, Topic, service_name};
use iceoryx2::prelude::BackpressureStrategy;
use std::thread::JoinHandle;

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
    /// The run id (the link's keys).
    pub run_id: String,
    /// What this host's shared-memory services are named under: the run id on the learner
    /// host; on an actor host the run id and the host's place in the run (see
    /// [`actor_host_services`]), so that an actor host on the learner host's own machine
    /// keeps its services apart from the learner host's.
    pub services: String,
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

/// The name an actor host's shared-memory services go under, for run `run_id` and the
/// host's first actor id: `<run id>.host<first id>` (each host's first id is its own).
pub fn actor_host_services(run_id: &str, first_actor_id: u32) -> String {
    format!("{run_id}.host{first_actor_id}")
}

/// The run id of an actor host's service name ([`actor_host_services`]).
pub fn run_of_actor_host_services(services: &str) -> &str {
    services
        .rsplit_once(".host")
        .map_or(services, |(run, _)| run)
}

/// A published step that waits for replay, up to [`ipc::STEPS_GIVE_UP`] (as the actors'
/// own publishers do).
fn steps_publisher(
    node: &iceoryx2::node::Node<Ipc>,
    facts: &RunFacts,
    strategy: BackpressureStrategy,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [u8], Step>, IpcError> {
    ipc::steps_publisher(
        node,
        &facts.services,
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

/// What an actor host sends as it leaves.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Goodbye {
    token: String,
    summaries: Vec<serde_json::Value>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_keys_are_plain_key_chunks() {
        let k = Keys::of("r1");
        assert_eq!(k.host("lab-2.local", 4), "armrl/r1/hosts/lab-2.local-4");
        assert_eq!(k.host("a/b*c", 0), "armrl/r1/hosts/a_b_c-0");
        assert_eq!(k.steps, "armrl/r1/steps");
        let services = actor_host_services("20261225T051320Z-4a22", 3);
        assert_eq!(services, "20261225T051320Z-4a22.host3");
        assert_eq!(
            run_of_actor_host_services(&services),
            "20261225T051320Z-4a22"
        );
    }
}
