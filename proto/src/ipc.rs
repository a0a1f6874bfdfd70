//! The iceoryx2 services of a run, built by one function each so that every process opens
//! them with the same options (an opener whose options differ from the creator's is refused).
//!
//! Service options are part of the protocol: they size the shared memory each port
//! preallocates, so they are chosen here deliberately rather than left at iceoryx2's defaults
//! (which allow only 2 publishers and 2 buffered samples per subscriber).

use crate::{
    Algorithm, BatchHeader, EpisodeStats, FrameHeader, Heartbeat, LearnerStats, PROTOCOL_VERSION,
    ReplayStatus, SampleRequest, Step, Topic, WeightsHeader, service_name,
};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{publish_subscribe, request_response};

/// The iceoryx2 service flavour of all roles: shared memory between processes.
pub type Ipc = ipc::Service;

/// Failure to create a node or open a service.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The node could not be created.
    #[error("cannot create iceoryx2 node {name:?}: {reason}")]
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// The service exists with another message layout: the peer was built from another
    /// protocol version.
    #[error(
        "service {service} was created by a process with another message layout (this process speaks armrl protocol v{PROTOCOL_VERSION}, type {type_name}); rebuild all processes from one version ({reason})"
    )]
    IncompatibleProtocol {
        /// Service name.
        service: String,
        /// Our payload type name.
        type_name: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
    /// The sample service was created for the other algorithm's table: a PPO learner facing
    /// a SAC run's replay, or the reverse.
    #[error(
        "service {service} serves the {theirs} table of a {theirs_algo} run, and this process runs {ours_algo} (learner.algorithm), which needs the {ours} table; start the learner and replay of one run from one experiment file ({reason})"
    )]
    OtherAlgorithm {
        /// Service name.
        service: String,
        /// This process's algorithm.
        ours_algo: &'static str,
        /// Its table.
        ours: &'static str,
        /// The service's algorithm.
        theirs_algo: &'static str,
        /// Its table.
        theirs: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
    /// The service has no room for another port of this kind: every place the run's
    /// processes were counted for is taken.
    #[error(
        "cannot open iceoryx2 service {service}: it has no room for another {what} ({reason}); another process of this run on this machine holds it — a second `armrl train --resume` of the run, or a process left from an earlier session of it (`pgrep -af armrl` shows them): stop it and start again"
    )]
    Full {
        /// Service name.
        service: String,
        /// What could not be added: publisher, subscriber, node, ...
        what: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Any other failure to open or create the service.
    #[error("cannot open iceoryx2 service {service}: {reason}")]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// A port could not be created.
    #[error("cannot create a {port} port on {service}: {reason}")]
    Port {
        /// Which port.
        port: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
}

impl IpcError {
    /// Wraps a port-creation error.
    pub fn port(port: &'static str, service: &str, e: impl std::fmt::Debug) -> Self {
        IpcError::Port {
            port,
            service: service.to_owned(),
            reason: format!("{e:?}"),
        }
    }
}

/// What an iceoryx2 error `DoesNotSupportRequestedAmountOf<Kind>s` lacks room for, in
/// words (`publisher`, `subscriber`, ...).
fn full_of(reason: &str) -> Option<String> {
    let (_, rest) = reason.split_once("DoesNotSupportRequestedAmountOf")?;
    let kind: String = rest.chars().take_while(char::is_ascii_alphabetic).collect();
    let kind = kind.strip_suffix('s').unwrap_or(&kind);
    Some(kind.to_ascii_lowercase())
}

fn service_error(service: &str, type_name: &'static str, e: impl std::fmt::Debug) -> IpcError {
    let reason = format!("{e:?}");
    if reason.contains("Incompatible") {
        IpcError::IncompatibleProtocol {
            service: service.to_owned(),
            type_name,
            reason,
        }
    } else if let Some(what) = full_of(&reason) {
        IpcError::Full {
            service: service.to_owned(),
            what,
            reason,
        }
    } else {
        IpcError::Service {
            service: service.to_owned(),
            reason,
        }
    }
}

/// iceoryx2 configuration shared by every process of every run: iceoryx2's defaults
/// (without looking for a config file) in a domain of the user's own: files prefixed
/// `armrl<uid>_`, service and node records under `/tmp/armrl-<uid>/iceoryx2/`. Two users'
/// runs never meet, and the data segments iceoryx2 creates are the owner's alone (mode
/// 0600); [`node`] narrows the one file it makes for everybody (the domain's node counter).
pub fn config() -> Config {
    use iceoryx2_bb_system_types::{file_name::FileName, path::Path};
    let mut c = Config::default();
    // SAFETY: getuid cannot fail.
    let uid = unsafe { libc::getuid() };
    if let Ok(prefix) = FileName::new(format!("armrl{uid}_").as_bytes()) {
        c.global.prefix = prefix;
    }
    if let Ok(root) = Path::new(format!("/tmp/armrl-{uid}/iceoryx2/").as_bytes()) {
        c.global.set_root_path(&root);
    }
    c
}

/// Makes the domain's global management file (iceoryx2 creates it readable and writable
/// by all) the owner's alone. It lives in `/dev/shm` on Linux.
fn narrow_global_segment(config: &Config) {
    use std::os::unix::fs::PermissionsExt;
    let prefix = config.global.prefix.to_string();
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with(&prefix)
            && name.ends_with(".global_mgmt")
            && let Ok(meta) = entry.metadata()
            && meta.permissions().mode() & 0o077 != 0
        {
            let _ = std::fs::set_permissions(entry.path(), std::fs::Permissions::from_mode(0o600));
        }
    }
}

/// A node named `name`. iceoryx2's own signal handling is disabled: each role is told to
/// stop through the shutdown flag its binary owns.
pub fn node(name: &str) -> Result<Node<Ipc>, IpcError> {
    let err = |e: &dyn std::fmt::Debug| IpcError::Node {
        name: name.to_owned(),
        reason: format!("{e:?}"),
    };
    let node_name: NodeName = name.try_into().map_err(|e| err(&e))?;
    let config = config();
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| err(&e))?;
    narrow_global_segment(&config);
    Ok(node)
}

fn name_of(run_id: &str, topic: Topic) -> Result<(String, ServiceName), IpcError> {
    let s = service_name(run_id, topic);
    let n: ServiceName = s.as_str().try_into().map_err(|e| IpcError::Service {
        service: s.clone(),
        reason: format!("invalid service name: {e:?}"),
    })?;
    Ok((s, n))
}

/// Sizes that every process of a run must agree on.
#[derive(Debug, Clone, Copy)]
pub struct RunShape {
    /// Actor processes (publishers of steps and episodes).
    pub n_actors: usize,
    /// Steps a subscriber may buffer per publisher before the publisher waits.
    pub step_buffer: usize,
}

impl RunShape {
    /// Extra ports kept free for observers (the supervisor, benchmarks, tests).
    const OBSERVERS: usize = 4;

    /// Actors, supervisor, replay, learner, recorder, and the observers.
    fn nodes(&self) -> usize {
        self.n_actors + 4 + Self::OBSERVERS
    }
}

/// The steps service: N actors publish, replay subscribes. Each sample is one step: the
/// [`Step`] as its header and the step's camera frame as its byte payload (empty for
/// state-only tasks), so a frame travels once, in the same message as its step. Overflow is
/// unsafe (off) so a full buffer makes the publisher wait or drop, as its backpressure
/// strategy says, and no step is overwritten silently.
pub fn steps_service(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
) -> Result<publish_subscribe::PortFactory<Ipc, [u8], Step>, IpcError> {
    let (s, name) = name_of(run_id, Topic::Steps)?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<Step>()
        .max_publishers(shape.n_actors + RunShape::OBSERVERS)
        .max_subscribers(1 + RunShape::OBSERVERS)
        .max_nodes(shape.nodes())
        .subscriber_max_buffer_size(shape.step_buffer)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .enable_safe_overflow(false)
        .open_or_create()
        .map_err(|e| service_error(&s, type_name::<Step>(), e))
}

/// The episodes service: actors publish, the supervisor (and others) subscribe.
pub fn episodes_service(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
) -> Result<publish_subscribe::PortFactory<Ipc, EpisodeStats, ()>, IpcError> {
    let (s, name) = name_of(run_id, Topic::Episodes)?;
    node.service_builder(&name)
        .publish_subscribe::<EpisodeStats>()
        .max_publishers(shape.n_actors + RunShape::OBSERVERS)
        .max_subscribers(RunShape::OBSERVERS)
        .max_nodes(shape.nodes())
        .subscriber_max_buffer_size(256)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| service_error(&s, type_name::<EpisodeStats>(), e))
}

/// The learner-stats service: the learner publishes; history 1.
pub fn learner_stats_service(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
) -> Result<publish_subscribe::PortFactory<Ipc, LearnerStats, ()>, IpcError> {
    let (s, name) = name_of(run_id, Topic::LearnerStats)?;
    node.service_builder(&name)
        .publish_subscribe::<LearnerStats>()
        .max_publishers(1 + RunShape::OBSERVERS)
        .max_subscribers(RunShape::OBSERVERS)
        .max_nodes(shape.nodes())
        .subscriber_max_buffer_size(16)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| service_error(&s, type_name::<LearnerStats>(), e))
}

/// The replay-status service: replay publishes, actors and the supervisor read the newest.
pub fn replay_status_service(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
) -> Result<publish_subscribe::PortFactory<Ipc, ReplayStatus, ()>, IpcError> {
    let (s, name) = name_of(run_id, Topic::ReplayStatus)?;
    node.service_builder(&name)
        .publish_subscribe::<ReplayStatus>()
        .max_publishers(1 + RunShape::OBSERVERS)
        .max_subscribers(shape.n_actors + RunShape::OBSERVERS)
        .max_nodes(shape.nodes())
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| service_error(&s, type_name::<ReplayStatus>(), e))
}

/// The weights service: the learner publishes the policy's flat parameters; history 1 and
/// safe overflow, so a late or slow actor simply sees the newest.
pub fn weights_service(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
) -> Result<publish_subscribe::PortFactory<Ipc, [f32], WeightsHeader>, IpcError> {
    let (s, name) = name_of(run_id, Topic::Weights)?;
    node.service_builder(&name)
        .publish_subscribe::<[f32]>()
        .user_header::<WeightsHeader>()
        .max_publishers(1 + RunShape::OBSERVERS)
        .max_subscribers(shape.n_actors + RunShape::OBSERVERS)
        .max_nodes(shape.nodes())
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| service_error(&s, type_name::<WeightsHeader>(), e))
}

/// Frames a recorder may buffer per recording actor: a few episodes' worth, so that its
/// receiving thread may wait some 50 ms for a core on a machine kept busy by training
/// (pusher actors record some 15k instants per second each). The actors never wait for the
/// recorder (recording must not slow training); what does not fit is discarded and counted
/// by the actor. Shared memory is only backed where it is used: the slots of a recorder
/// that keeps up are few.
pub const FRAME_BUFFER: usize = 1024;

/// The frames service: recording actors publish the episodes they record in full, the
/// recorder subscribes.
pub fn frames_service(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
) -> Result<publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>, IpcError> {
    let (s, name) = name_of(run_id, Topic::Frames)?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(shape.n_actors + RunShape::OBSERVERS)
        .max_subscribers(1 + RunShape::OBSERVERS)
        .max_nodes(shape.nodes())
        .subscriber_max_buffer_size(FRAME_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .enable_safe_overflow(false)
        .open_or_create()
        .map_err(|e| service_error(&s, type_name::<FrameHeader>(), e))
}

/// The heartbeats service: every role publishes, the supervisor subscribes.
pub fn heartbeats_service(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
) -> Result<publish_subscribe::PortFactory<Ipc, Heartbeat, ()>, IpcError> {
    let (s, name) = name_of(run_id, Topic::Heartbeats)?;
    node.service_builder(&name)
        .publish_subscribe::<Heartbeat>()
        .max_publishers(shape.n_actors + 3 + RunShape::OBSERVERS)
        .max_subscribers(RunShape::OBSERVERS)
        .max_nodes(shape.nodes())
        .subscriber_max_buffer_size(4 * (shape.n_actors + 3))
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| service_error(&s, type_name::<Heartbeat>(), e))
}

/// Sends a role's heartbeats, at most every [`Heart::PERIOD`] however often it is called.
pub struct Heart {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, Heartbeat, ()>,
    beat: Heartbeat,
    last: std::time::Instant,
}

impl Heart {
    /// Time between two beats.
    pub const PERIOD: std::time::Duration = std::time::Duration::from_millis(250);

    /// A heart for role `kind` (id `id`) of the run, beating once at once.
    pub fn new(
        node: &Node<Ipc>,
        run_id: &str,
        shape: &RunShape,
        kind: u32,
        id: u32,
    ) -> Result<Self, IpcError> {
        let publisher = heartbeats_service(node, run_id, shape)?
            .publisher_builder()
            .create()
            .map_err(|e| IpcError::port("publisher", "heartbeats", e))?;
        let mut heart = Self {
            publisher,
            beat: Heartbeat {
                kind,
                id,
                pid: std::process::id(),
                ..Default::default()
            },
            last: std::time::Instant::now(),
        };
        heart.send();
        Ok(heart)
    }

    /// A beat, if the last was [`Self::PERIOD`] ago. A beat that cannot be sent is skipped:
    /// the supervisor notices missing beats, which is the point.
    pub fn beat(&mut self) {
        if self.last.elapsed() >= Self::PERIOD {
            self.send();
        }
    }

    /// Counts a file this process could not write, and tells the supervisor with a beat at
    /// once.
    pub fn write_failed(&mut self) {
        self.beat.write_failures = self.beat.write_failures.saturating_add(1);
        self.send();
    }

    fn send(&mut self) {
        self.beat.seq += 1;
        let _ = self.publisher.send_copy(self.beat);
        self.last = std::time::Instant::now();
    }
}

/// Sample requests in flight per learner.
pub const MAX_SAMPLE_REQUESTS_IN_FLIGHT: usize = 4;

/// The table replay keeps for `algorithm`: SAC samples a uniform table, PPO takes whole
/// fragments from a queue.
pub const fn table_of(algorithm: Algorithm) -> &'static str {
    match algorithm {
        Algorithm::Sac => "uniform",
        Algorithm::Ppo => "queue",
    }
}

/// The sample service: the learner asks, replay answers with a [`BatchHeader`] and a flat
/// `[f32]` batch. The service carries the attribute `table` (`uniform` for SAC, `queue` for
/// PPO): a process of the other algorithm is refused when it opens it.
pub fn sample_service(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
    algorithm: Algorithm,
) -> Result<request_response::PortFactory<Ipc, SampleRequest, (), [f32], BatchHeader>, IpcError> {
    let (s, name) = name_of(run_id, Topic::Sample)?;
    let table = table_of(algorithm);
    let attribute_error = |e: &dyn std::fmt::Debug| IpcError::Service {
        service: s.clone(),
        reason: format!("attribute table={table}: {e:?}"),
    };
    let key = "table".try_into().map_err(|e| attribute_error(&e))?;
    let value = table.try_into().map_err(|e| attribute_error(&e))?;
    let verifier = AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| attribute_error(&e))?;
    node.service_builder(&name)
        .request_response::<SampleRequest, [f32]>()
        .response_user_header::<BatchHeader>()
        .max_servers(1)
        .max_clients(1 + RunShape::OBSERVERS)
        .max_nodes(shape.nodes())
        .max_active_requests_per_client(MAX_SAMPLE_REQUESTS_IN_FLIGHT)
        .max_loaned_requests(2)
        .max_response_buffer_size(1)
        .max_borrowed_responses_per_pending_response(1)
        .enable_fire_and_forget_requests(false)
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .open_or_create_with_attributes(&verifier)
        .map_err(|e| {
            let reason = format!("{e:?}");
            if reason.contains("IncompatibleAttributes") {
                let other = match algorithm {
                    Algorithm::Sac => Algorithm::Ppo,
                    Algorithm::Ppo => Algorithm::Sac,
                };
                IpcError::OtherAlgorithm {
                    service: s.clone(),
                    ours_algo: algorithm.as_str(),
                    ours: table,
                    theirs_algo: other.as_str(),
                    theirs: table_of(other),
                    reason,
                }
            } else {
                service_error(&s, type_name::<SampleRequest>(), e)
            }
        })
}

fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: `type_name` of a derived type only returns the literal given to the derive.
    unsafe { <T as ZeroCopySend>::type_name() }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same layout under the previous protocol's name, as an old binary would send it.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, ZeroCopySend)]
    #[type_name("armrl.v2.Step")]
    struct OldStep {
        payload: [u8; 272],
    }

    #[test]
    fn a_service_without_room_says_what_it_lacks_and_what_to_do() {
        let e = service_error(
            "armrl/r1/episodes",
            "armrl.v7.EpisodeStats",
            "PublishSubscribeOpenError(DoesNotSupportRequestedAmountOfPublishers)",
        );
        assert!(
            matches!(&e, IpcError::Full { what, .. } if what == "publisher"),
            "{e:?}"
        );
        let text = e.to_string();
        assert!(text.contains("no room for another publisher"), "{text}");
        assert!(text.contains("pgrep -af armrl"), "{text}");
        assert_eq!(
            full_of("DoesNotSupportRequestedAmountOfNodes").as_deref(),
            Some("node")
        );
        assert_eq!(full_of("ServiceInCorruptedState"), None);
    }

    #[test]
    fn a_peer_of_another_protocol_version_is_refused_with_both_versions_named() {
        let node = node("armrl-proto-test").unwrap();
        let run_id = format!("proto-test-{}", std::process::id());
        let shape = RunShape {
            n_actors: 1,
            step_buffer: 4,
        };
        let _ours = steps_service(&node, &run_id, &shape).unwrap();
        let (s, name) = name_of(&run_id, Topic::Steps).unwrap();
        let err = node
            .service_builder(&name)
            .publish_subscribe::<OldStep>()
            .open_or_create()
            .map_err(|e| service_error(&s, type_name::<OldStep>(), e))
            .map(|_| ())
            .expect_err("an old peer must not connect");
        assert!(
            matches!(err, IpcError::IncompatibleProtocol { .. }),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains(&format!("protocol v{PROTOCOL_VERSION}")) && msg.contains("armrl.v2.Step"),
            "{msg}"
        );
    }

    #[test]
    fn a_ppo_learner_facing_a_sac_runs_replay_is_refused_with_both_named() {
        let node = node("armrl-proto-test-algo").unwrap();
        let run_id = format!("proto-test-algo-{}", std::process::id());
        let shape = RunShape {
            n_actors: 1,
            step_buffer: 4,
        };
        let _sac = sample_service(&node, &run_id, &shape, Algorithm::Sac).unwrap();
        // The same algorithm opens it; the other is refused, both named.
        assert!(sample_service(&node, &run_id, &shape, Algorithm::Sac).is_ok());
        let err = sample_service(&node, &run_id, &shape, Algorithm::Ppo)
            .map(|_| ())
            .expect_err("a PPO learner must not use a SAC replay");
        assert!(matches!(err, IpcError::OtherAlgorithm { .. }), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains("uniform table of a sac run") && msg.contains("runs ppo"),
            "{msg}"
        );
    }
}

/// An actor's state steps gathered into one sample of the steps service: iceoryx2's cost
/// is per sample, so a 264-byte step costs about as much alone as in a batch of
/// [`crate::MAX_STEPS_PER_SAMPLE`]. A batch goes out when it is full, when its oldest step
/// has waited [`StepBatch::MAX_DELAY`] (checked at each push; the actor sends what it has
/// before it waits for anything), or when the actor says so.
#[derive(Debug, Default)]
pub struct StepBatch {
    steps: Vec<Step>,
    oldest: Option<std::time::Instant>,
}

impl StepBatch {
    /// The longest a step waits in a batch while the actor keeps stepping.
    pub const MAX_DELAY: std::time::Duration = std::time::Duration::from_millis(1);

    /// The payload room a publisher of batches needs, bytes.
    pub const PAYLOAD_BYTES: usize = (crate::MAX_STEPS_PER_SAMPLE - 1) * size_of::<Step>();

    /// Adds `step`; true if the batch is due to be sent (full, or its oldest step waited
    /// [`Self::MAX_DELAY`]).
    pub fn push(&mut self, step: Step) -> bool {
        let now = std::time::Instant::now();
        let oldest = *self.oldest.get_or_insert(now);
        self.steps.push(step);
        self.steps.len() >= crate::MAX_STEPS_PER_SAMPLE || now - oldest >= Self::MAX_DELAY
    }

    /// Steps waiting.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Nothing waiting?
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Sends the steps waiting as one sample (the first as its header, flagged
    /// [`crate::step_flags::MORE`] if others follow in the payload); gives how many were
    /// sent and to how many subscribers (0: the publisher gave them up).
    pub fn send(
        &mut self,
        publisher: &iceoryx2::port::publisher::Publisher<Ipc, [u8], Step>,
    ) -> Result<(usize, usize), String> {
        let n = self.steps.len();
        if n == 0 {
            return Ok((0, 0));
        }
        let mut head = self.steps[0];
        if n > 1 {
            head.flags |= crate::step_flags::MORE;
        }
        let rest: &[u8] = bytemuck::cast_slice(&self.steps[1..]);
        let mut sample = publisher
            .loan_slice_uninit(rest.len())
            .map_err(|e| format!("loan steps: {e:?}"))?;
        *sample.user_header_mut() = head;
        let delivered = sample
            .write_from_slice(rest)
            .send()
            .map_err(|e| format!("publish steps: {e:?}"))?;
        self.steps.clear();
        self.oldest = None;
        Ok((n, delivered))
    }
}

/// How long a steps publisher waits for a replay that takes nothing before it gives the
/// step up (replay died and is being restarted: it counts the step lost), rather than
/// block its sender for good.
pub const STEPS_GIVE_UP: std::time::Duration = std::time::Duration::from_secs(5);

/// A publisher of the steps service as actors and gateways send: `strategy` with the
/// [`STEPS_GIVE_UP`] handler of [`give_up_after`], and room for a step's `frame_bytes` or
/// a [`StepBatch`].
pub fn steps_publisher(
    node: &Node<Ipc>,
    run_id: &str,
    shape: &RunShape,
    frame_bytes: usize,
    strategy: BackpressureStrategy,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [u8], Step>, IpcError> {
    steps_service(node, run_id, shape)?
        .publisher_builder()
        .backpressure_strategy(strategy)
        .set_backpressure_handler(give_up_after(strategy, STEPS_GIVE_UP))
        .initial_max_slice_len(frame_bytes.max(StepBatch::PAYLOAD_BYTES))
        .create()
        .map_err(|e| IpcError::port("publisher", "steps", e))
}

/// The backpressure handler of a steps publisher: with
/// [`BackpressureStrategy::RetryUntilDelivered`], it waits for room for up to `give_up`,
/// then discards the data for that subscriber (the sender sees it undelivered, and replay
/// counts the step lost); with [`BackpressureStrategy::DiscardData`], it discards at once.
///
/// iceoryx2 consults the handler at each retry only while it answers `Retry`: an answer of
/// `FollowBackpressureyStrategy` under `RetryUntilDelivered` makes it wait for good without
/// asking again, so a handler that answers so until `give_up` never gives up.
pub fn give_up_after(
    strategy: BackpressureStrategy,
    give_up: std::time::Duration,
) -> impl Fn(&iceoryx2::port::BackpressureInfo) -> iceoryx2::port::BackpressureAction + Send + 'static
{
    use iceoryx2::port::BackpressureAction;
    move |info| match strategy {
        BackpressureStrategy::RetryUntilDelivered if info.elapsed_time < give_up => {
            BackpressureAction::Retry
        }
        BackpressureStrategy::RetryUntilDelivered => BackpressureAction::DiscardData,
        BackpressureStrategy::DiscardData => BackpressureAction::DiscardData,
    }
}
