//! The actor loop: step the environment, publish every step to replay, publish episode
//! statistics, and pick up the newest policy weights without ever blocking the control loop.
//!
//! In `simulation` mode the actor runs as fast as it can but waits while replay's rate
//! limiter has no insert credit (so the learner keeps its samples-per-insert ratio) and
//! while replay's buffer for it is full (nothing is dropped). In `realtime` mode it keeps the
//! control period, never waits for replay, and counts the steps replay could not take.

use crate::env::pusher::{Pusher, PusherConfig, PusherError};
use crate::env::reacher::{Reacher, ReacherConfig, ReacherError};
use crate::env::scene::RecordEncoder;
use crate::env::{Env, StepType};
use crate::env::{InvalidValue, mix_seed};
use armrl_policy::network::PolicyShape;
use armrl_policy::{Acting, FrameStack};
use armrl_proto::ipc::{self, IpcError};
use armrl_proto::resend::Unacked;
use armrl_proto::{
    Algorithm, EnvSpec, EpisodeStats, FrameHeader, MAX_ACTION_DIM, MAX_OBS_DIM, ReplayStatus,
    RunContext, Step, WeightsHeader, role_kind, step_flags,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{AllocationStrategy, BackpressureStrategy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How actors pace themselves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// As fast as possible, held back by replay's rate limiter; nothing is dropped.
    Simulation,
    /// One step per control period of wall-clock time, never held back (a real robot
    /// cannot wait); steps replay cannot take are dropped and counted.
    Realtime,
}

/// The actors section of an experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Actor processes (default: `2`).
    pub count: usize,
    /// Pacing (default: `simulation`).
    pub mode: Mode,
    /// Env steps, summed over all actors, taken with uniformly random actions before the
    /// policy is used (default: `5000`).
    pub learning_starts: u64,
    /// How long an actor waits for replay to appear at start and to acknowledge its last
    /// step at the end, seconds (default: `30.0`).
    pub replay_timeout_s: f64,
    /// MiB of steps (their frames included) each actor keeps sent and not yet acknowledged
    /// — not yet on replay's disk — for a restarted replay (default: `64.0`). At the bound
    /// a simulation actor waits (`unacked_wait_s` in its summary), a real-time one lets its
    /// oldest kept step go (`kept_dropped`). At least one step is kept.
    pub max_unacked_mib: f64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            count: 2,
            mode: Mode::Simulation,
            learning_starts: 5000,
            replay_timeout_s: 30.0,
            max_unacked_mib: 64.0,
        }
    }
}

impl Config {
    /// Checks the section's values: the number of actors within what replay's per-actor
    /// tables hold (0 only for a learner host whose actors all join from other hosts, which
    /// the supervisor checks), a positive replay timeout.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.count > armrl_proto::MAX_ACTORS {
            return Err(InvalidValue {
                key: "count",
                value: self.count.to_string(),
                expected: format!("is out of range 0..={}", armrl_proto::MAX_ACTORS),
            });
        }
        if !(self.replay_timeout_s.is_finite() && self.replay_timeout_s > 0.0) {
            return Err(InvalidValue {
                key: "replay_timeout_s",
                value: self.replay_timeout_s.to_string(),
                expected: "must be > 0".into(),
            });
        }
        if !(self.max_unacked_mib.is_finite()
            && self.max_unacked_mib > 0.0
            && self.max_unacked_mib <= MAX_UNACKED_MIB)
        {
            return Err(InvalidValue {
                key: "max_unacked_mib",
                value: self.max_unacked_mib.to_string(),
                expected: format!("is out of range (0, {MAX_UNACKED_MIB}]"),
            });
        }
        Ok(())
    }

    /// Bytes of steps kept unacknowledged ([`Self::max_unacked_mib`]).
    pub fn max_unacked_bytes(&self) -> usize {
        (self.max_unacked_mib * (1 << 20) as f64) as usize
    }
}

/// The largest `actors.max_unacked_mib`: 64 GiB.
const MAX_UNACKED_MIB: f64 = 65536.0;

/// Which episodes actors record in full for `run.mcap` (the `record` section of an
/// experiment). Episode and learner statistics are recorded whenever `enabled`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Write `run.mcap` (default: `true`).
    pub enabled: bool,
    /// Every k-th episode of each recording actor is recorded in full, starting with its
    /// first: every body's pose, the shapes, joint states, the camera and the reward terms
    /// of every step (default: `10`; `0`: none).
    pub every_episodes: u64,
    /// How many actors record episodes: actors `0..actors` (default: `1`).
    pub actors: usize,
    /// The CPU priority of the recorder's writing (decoding, encoding for Foxglove,
    /// compressing) (default: `idle`).
    pub priority: RecordPriority,
    /// MB of recorded instants kept in memory for the recorder's writer when it is behind
    /// (default: `64`).
    pub memory_mb: u64,
    /// MB more kept on disk, in a spool file beside the recording (`run.mcap.spool`, removed
    /// at the end), when the memory is full (default: `4096`; `0`: none). Only with both
    /// half full are whole episodes skipped.
    pub spool_mb: u64,
    /// Write TensorBoard event files beside the CSVs, in the run's `tb/` (default: `true`).
    pub tensorboard: bool,
}

/// The CPU priority of the recorder's writing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordPriority {
    /// Only CPU time training leaves over (Linux `SCHED_IDLE`; elsewhere the writer keeps
    /// training's priority): recording never slows training; when training leaves too
    /// little, what waits for the writer goes to memory, then to the spool file, and is
    /// written later (at the latest when the run stops); only past both are whole episodes
    /// skipped and counted (`episodes_skipped` in `roles/recorder.json`).
    #[default]
    Idle,
    /// The same priority as training: every recorded episode the recorder receives is
    /// written, at training's expense.
    Normal,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            every_episodes: 10,
            actors: 1,
            priority: RecordPriority::Idle,
            memory_mb: 64,
            spool_mb: 4096,
            tensorboard: true,
        }
    }
}

impl RecordConfig {
    /// Whether `actor_id` records any episode.
    pub fn records(&self, actor_id: u32) -> bool {
        self.enabled && self.every_episodes > 0 && (actor_id as usize) < self.actors
    }

    /// Whether `actor_id` records its episode `episode_id` in full.
    pub fn records_episode(&self, actor_id: u32, episode_id: u64) -> bool {
        self.records(actor_id) && episode_id.is_multiple_of(self.every_episodes)
    }
}

/// Which start of an actor process this is: its first, or a restart after it died.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Incarnation {
    /// Starts before this one (0: the first).
    pub number: u32,
    /// Env steps its predecessors took in episodes they finished (they count toward the
    /// actor's budget; the steps of the episode a predecessor died in are not counted).
    pub env_steps_done: u64,
    /// Its first episode id: ids below it were its predecessors'.
    pub first_episode: u64,
}

/// Which task to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Seed 001's pusher.
    Pusher,
    /// Seed 000's visual reacher.
    Reacher,
    /// Any Gymnasium environment with Box spaces, stepped by Python actor processes (the
    /// `armrl` Python package); see [`GymnasiumConfig`].
    Gymnasium,
}

/// The `env.gymnasium` section: a Gymnasium environment stepped by Python actors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GymnasiumConfig {
    /// The environment's id, as `gymnasium.make` takes it (e.g. `Pusher-v5`, or
    /// `module:Id` to import a module that registers it first) (default: `""`).
    pub id: String,
    /// Keyword arguments of `gymnasium.make` (default: none).
    pub kwargs: serde_json::Map<String, serde_json::Value>,
    /// The Python interpreter that has `gymnasium` and the `armrl` package; relative paths
    /// are resolved against the experiment file, a bare name through `PATH` (default:
    /// `python3`).
    pub python: PathBuf,
}

impl Default for GymnasiumConfig {
    fn default() -> Self {
        Self {
            id: String::new(),
            kwargs: serde_json::Map::new(),
            python: PathBuf::from("python3"),
        }
    }
}

/// The env section of an experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// The task (default: `pusher`).
    pub task: Task,
    /// Settings of the pusher task.
    pub pusher: PusherConfig,
    /// Settings of the reacher task.
    pub reacher: ReacherConfig,
    /// The Gymnasium environment of the `gymnasium` task.
    pub gymnasium: GymnasiumConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            task: Task::Pusher,
            pusher: PusherConfig::default(),
            reacher: ReacherConfig::default(),
            gymnasium: GymnasiumConfig::default(),
        }
    }
}

/// Builds the configured environment.
pub fn make_env(cfg: &EnvConfig) -> Result<Box<dyn Env>, EnvError> {
    match cfg.task {
        Task::Pusher => Ok(Box::new(Pusher::new(&cfg.pusher)?)),
        Task::Reacher => Ok(Box::new(Reacher::new(&cfg.reacher)?)),
        Task::Gymnasium => Err(EnvError::Python(cfg.gymnasium.id.clone())),
    }
}

/// Refuses an environment whose frames do not match its spec (a bug in the task, caught
/// before replay sees a single step).
fn check_frame(frame: Option<&[u8]>, frame_bytes: usize) -> Result<(), ActorError> {
    let got = frame.map_or(0, <[u8]>::len);
    if got != frame_bytes {
        return Err(ActorError::Frame {
            got,
            expected: frame_bytes,
        });
    }
    Ok(())
}

/// Why an environment could not be built.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The pusher's.
    #[error(transparent)]
    Pusher(#[from] PusherError),
    /// The reacher's.
    #[error(transparent)]
    Reacher(#[from] ReacherError),
    /// A Gymnasium environment, which only a Python actor builds.
    #[error(
        "the gymnasium task's environment ({0}) is built by a Python actor (the armrl Python package), not here"
    )]
    Python(String),
}

/// Why an actor stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The environment could not be built.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Shared-memory setup failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A port operation failed.
    #[error("actor {actor_id}: {what} failed: {reason}")]
    Port {
        /// Actor.
        actor_id: u32,
        /// Operation.
        what: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
    /// Replay did not appear, or did not acknowledge the actor's steps in time.
    #[error("actor {actor_id}: {what} within {timeout_s} s")]
    ReplayTimeout {
        /// Actor.
        actor_id: u32,
        /// What did not happen.
        what: String,
        /// The timeout.
        timeout_s: f64,
    },
    /// The environment's frames are not the size its spec says.
    #[error("actor: the environment renders frames of {got} bytes but its spec says {expected}")]
    Frame {
        /// Bytes rendered.
        got: usize,
        /// Bytes of the spec's frame shape.
        expected: usize,
    },
    /// The policy network cannot be built for the run's shapes.
    #[error("actor: {0}")]
    Network(#[from] armrl_policy::network::ShapeError),
    /// The policy gave a NaN or infinite action (finite weights whose activations
    /// overflowed): the environment is not stepped with it.
    #[error(
        "actor {actor_id}: weights v{version} gave a non-finite action {action:?} (mean {mean:?}); the learner has diverged"
    )]
    NonFiniteAction {
        /// Actor.
        actor_id: u32,
        /// The weights that acted.
        version: u64,
        /// The action.
        action: Vec<f32>,
        /// The policy's mean.
        mean: Vec<f32>,
    },
    /// The environment's shapes exceed what a step message carries.
    #[error(
        "actor: observation {obs_dim} / action {action_dim} exceed the protocol's {MAX_OBS_DIM} / {MAX_ACTION_DIM}"
    )]
    Shape {
        /// Observation length.
        obs_dim: usize,
        /// Action length.
        action_dim: usize,
    },
}

/// What an actor did, written to the run directory at the end.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ActorSummary {
    /// Actor id.
    pub actor_id: u32,
    /// Steps published (first steps of episodes included), counting those of predecessors
    /// (earlier processes of this actor id) that replay accounted for: the actor id's step
    /// counter.
    pub steps_sent: u64,
    /// Env steps taken (actions applied).
    pub env_steps: u64,
    /// Steps replay accounted for at the end (stored, refused or lost; its counter).
    pub steps_acknowledged: u64,
    /// Kept steps let go before replay acknowledged them (realtime mode only, past the
    /// bound of kept steps): lost if replay then restarts before it has them.
    pub kept_dropped: u64,
    /// Steps replay could not take (realtime mode only).
    pub steps_dropped: u64,
    /// Finished episodes.
    pub episodes: u64,
    /// Weights versions loaded.
    pub weights_loaded: u64,
    /// Weights messages refused (layout of another network).
    pub weights_refused: u64,
    /// Newest weights version an action was chosen with.
    pub max_weights_version_used: u64,
    /// Env steps whose action came from the policy.
    pub policy_steps: u64,
    /// Time spent waiting for the rate limiter, seconds (that at the bound of kept steps
    /// included).
    pub rate_limited_s: f64,
    /// Of `rate_limited_s`, the time spent at the bound of steps kept unacknowledged
    /// (`actors.max_unacked_mib`): replay's log fell behind, or replay was restarting.
    pub unacked_wait_s: f64,
    /// Mean return of finished episodes.
    pub mean_return: f64,
    /// Episodes recorded in full (sent to the recorder).
    pub episodes_recorded: u64,
    /// Recorded instants sent to the recorder.
    pub frames_sent: u64,
    /// Recorded instants the recorder could not take (not running, or its buffer full).
    pub frames_dropped: u64,
    /// Seconds this process spent building and sending recorded instants (part of its
    /// control cycles).
    pub record_time_s: f64,
    /// Median control cycle (policy, env step, publish) of this process, µs.
    pub cycle_time_p50_us: f64,
    /// 99th percentile of the control cycle, µs.
    pub cycle_time_p99_us: f64,
    /// Real-time mode: cycles that ended past their control period's deadline (the next
    /// step then started late).
    pub deadline_misses: u64,
}

/// Which of an actor's steps replay has accounted for, across replay restarts.
///
/// Replay's status says, per actor id, the step counter it has acknowledged (every step
/// before it durable) and the one it has received. The actor keeps every step it sent until
/// acknowledged, and sends the kept ones again to a restarted replay (a new epoch), which
/// comes back with every step it acknowledged. Steps sent before the oldest one kept then
/// (a real-time actor's dropped ones, or any a replay without its log lost) will never
/// come: they count as settled.
#[derive(Debug, Clone, Copy)]
struct Acks {
    epoch: u64,
    base: u64,
}

impl Acks {
    fn new(status: &ReplayStatus) -> Self {
        Self {
            epoch: status.epoch,
            base: 0,
        }
    }

    /// Steps of `actor_id` settled by `status` (acknowledged).
    fn settled(&self, status: &ReplayStatus, actor_id: u32) -> u64 {
        status.next_seq_per_actor[actor_id as usize].max(self.base)
    }

    /// Steps of `actor_id` replay has received (what its rate limiter has counted).
    fn received(&self, status: &ReplayStatus, actor_id: u32) -> u64 {
        status.received_seq_per_actor[actor_id as usize].max(self.base)
    }

    /// Follows `status`: whether it is of a new replay process (its epoch changed), which
    /// then gets the kept steps again, from `oldest_kept` (or, with none kept, from
    /// `steps_sent`: everything before is settled).
    fn follow(&mut self, status: &ReplayStatus, steps_sent: u64, oldest_kept: Option<u64>) -> bool {
        if status.epoch == self.epoch {
            return false;
        }
        self.epoch = status.epoch;
        self.base = self.base.max(oldest_kept.unwrap_or(steps_sent));
        true
    }
}

/// What a recording actor keeps from one recorded instant to the next.
#[derive(Debug, Default)]
struct FrameState {
    encoder: RecordEncoder,
    buffer: Vec<u8>,
    /// Instants without an image not yet sent (see [`armrl_proto::frames_of`]): the first's
    /// header, and the payload.
    pending: Option<FrameHeader>,
    pending_payload: Vec<u8>,
    pending_count: usize,
    /// Whether an instant of them is sent in full.
    pending_full: bool,
    /// The last instant sent in full did not reach the recorder: send the next in full too.
    resend_full: bool,
}

/// Pending instants are sent once they are this many bytes (or
/// [`armrl_proto::MAX_FRAMES_PER_SAMPLE`] instants, or the episode's last).
const FRAMES_SAMPLE_BYTES: usize = 8 << 10;

/// Sends the instant of `env` to the recorder: the header, then the scene and statistics
/// (an episode's first instant in full, the others as their values, see
/// [`RecordEncoder`]), then the camera image. Instants without an image go several to a
/// sample, until the episode's last.
fn send_frame(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Ipc, [u8], FrameHeader>,
    env: &dyn Env,
    header: FrameHeader,
    reward: f32,
    state: &mut FrameState,
    summary: &mut ActorSummary,
) -> Result<(), String> {
    let t0 = Instant::now();
    let r = build_and_send_frame(publisher, env, header, reward, state, summary);
    summary.record_time_s += t0.elapsed().as_secs_f64();
    r
}

fn build_and_send_frame(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Ipc, [u8], FrameHeader>,
    env: &dyn Env,
    mut header: FrameHeader,
    reward: f32,
    state: &mut FrameState,
    summary: &mut ActorSummary,
) -> Result<(), String> {
    // The shapes do not change within an episode: they go with its first frame only, and
    // the recorder writes the scene's primitives then (see `recorder/src/mcap.rs`).
    let first = header.flags & step_flags::FIRST != 0;
    let full = first || state.resend_full;
    state.buffer.clear();
    state.encoder.encode(
        env,
        full,
        header.episode_id,
        header.t,
        reward,
        &mut state.buffer,
    )?;
    header.scene_bytes = state.buffer.len() as u32;
    let Some((rgb, w, h)) = env.camera() else {
        match state.pending {
            None => state.pending = Some(header),
            Some(_) => state
                .pending_payload
                .extend_from_slice(bytemuck::bytes_of(&header)),
        }
        state.pending_payload.extend_from_slice(&state.buffer);
        state.pending_count += 1;
        state.pending_full |= full;
        if header.flags & step_flags::LAST != 0
            || state.pending_count >= armrl_proto::MAX_FRAMES_PER_SAMPLE
            || state.pending_payload.len() >= FRAMES_SAMPLE_BYTES
        {
            send_pending(publisher, state, summary)?;
        }
        return Ok(());
    };
    send_pending(publisher, state, summary)?;
    header.image_width = w;
    header.image_height = h;
    state.buffer.extend_from_slice(rgb);
    let delivered = send_sample(publisher, header, &state.buffer)?;
    count_sent(state, summary, 1, full, delivered);
    Ok(())
}

/// Sends the pending instants without an image, if any.
fn send_pending(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Ipc, [u8], FrameHeader>,
    state: &mut FrameState,
    summary: &mut ActorSummary,
) -> Result<(), String> {
    let Some(mut header) = state.pending.take() else {
        return Ok(());
    };
    if state.pending_count > 1 {
        header.flags |= step_flags::MORE;
    }
    let delivered = send_sample(publisher, header, &state.pending_payload)?;
    let (n, full) = (state.pending_count, state.pending_full);
    count_sent(state, summary, n as u64, full, delivered);
    state.pending_payload.clear();
    state.pending_count = 0;
    state.pending_full = false;
    Ok(())
}

fn send_sample(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Ipc, [u8], FrameHeader>,
    header: FrameHeader,
    payload: &[u8],
) -> Result<usize, String> {
    let mut sample = publisher
        .loan_slice_uninit(payload.len())
        .map_err(|e| format!("{e:?}"))?;
    *sample.user_header_mut() = header;
    sample
        .write_from_slice(payload)
        .send()
        .map_err(|e| format!("{e:?}"))
}

/// Counts `n` instants sent; a sample no recorder took is `n` dropped (and an instant in
/// full among them is sent again with the next).
fn count_sent(
    state: &mut FrameState,
    summary: &mut ActorSummary,
    n: u64,
    full: bool,
    delivered: usize,
) {
    summary.frames_sent += n;
    if delivered == 0 {
        summary.frames_dropped += n;
    }
    if full {
        state.resend_full = delivered == 0;
    }
}

/// The actor's ports on the run's services.
struct Ports {
    actor_id: u32,
    steps: Publisher<ipc::Ipc, [u8], Step>,
    /// State steps not yet sent (see [`ipc::StepBatch`]); a real-time actor sends each at
    /// once.
    batch: std::cell::RefCell<ipc::StepBatch>,
    /// Every step sent and not yet acknowledged (its bytes and its frame's), for a
    /// restarted replay: a simulation actor waits at [`Credit`]'s bound before this store
    /// fills; a real-time actor drops its oldest kept step then (counted).
    kept: std::cell::RefCell<Unacked>,
    /// After a replay restart with none of the steps it lacks kept: the counter it has, which
    /// the next step declares (its `lead`) so that replay takes it across the gap.
    resync_from: std::cell::Cell<Option<u64>>,
    realtime: bool,
    episodes: Publisher<ipc::Ipc, EpisodeStats, ()>,
    status: Subscriber<ipc::Ipc, ReplayStatus, ()>,
    weights: Subscriber<ipc::Ipc, [f32], WeightsHeader>,
    /// Only actors that record have a frames publisher (and its shared memory).
    frames: Option<Publisher<ipc::Ipc, [u8], FrameHeader>>,
}

impl Ports {
    /// Opens the ports of actor `actor_id`: steps of `frame_bytes` frames, published as
    /// `mode` wants; a frames publisher with room for images of `recording` bytes if the
    /// actor records.
    fn open(
        node: &iceoryx2::node::Node<ipc::Ipc>,
        ctx: &RunContext,
        actor_id: u32,
        mode: Mode,
        (frame_bytes, max_unacked_bytes): (usize, usize),
        recording: Option<usize>,
    ) -> Result<Self, ActorError> {
        let backpressure = match mode {
            Mode::Simulation => BackpressureStrategy::RetryUntilDelivered,
            Mode::Realtime => BackpressureStrategy::DiscardData,
        };
        // A replay that takes nothing for 5 s is gone (it died and is being restarted): the
        // step is discarded (replay counts it lost) rather than the actor blocked for good.
        let steps = ipc::steps_publisher(node, &ctx.run_id, &ctx.shape, frame_bytes, backpressure)?;
        let episodes = ipc::episodes_service(node, &ctx.run_id, &ctx.shape)?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| IpcError::port("publisher", "episodes", e))?;
        let status = ipc::replay_status_service(node, &ctx.run_id, &ctx.shape)?
            .subscriber_builder()
            .create()
            .map_err(|e| IpcError::port("subscriber", "replay-status", e))?;
        let weights = ipc::weights_service(node, &ctx.run_id, &ctx.shape)?
            .subscriber_builder()
            .create()
            .map_err(|e| IpcError::port("subscriber", "weights", e))?;
        // The frames publisher never waits: a recorder that falls behind loses frames,
        // counted, never training time.
        let frames = match recording {
            Some(image) => Some(
                ipc::frames_service(node, &ctx.run_id, &ctx.shape)?
                    .publisher_builder()
                    .backpressure_strategy(BackpressureStrategy::DiscardData)
                    // The image and the scene (a few KB; a larger one grows the slots).
                    .initial_max_slice_len(image + (16 << 10))
                    .allocation_strategy(AllocationStrategy::PowerOfTwo)
                    .create()
                    .map_err(|e| IpcError::port("publisher", "frames", e))?,
            ),
            None => None,
        };
        Ok(Self {
            actor_id,
            steps,
            batch: Default::default(),
            // A simulation actor waits at the bound before the store is full (the store
            // has a step's room more).
            kept: std::cell::RefCell::new(Unacked::new(match mode {
                Mode::Simulation => max_unacked_bytes + step_bytes(frame_bytes),
                Mode::Realtime => max_unacked_bytes,
            })),
            resync_from: Default::default(),
            realtime: mode == Mode::Realtime,
            episodes,
            status,
            weights,
            frames,
        })
    }

    fn error(&self, what: &'static str, e: &dyn std::fmt::Debug) -> ActorError {
        ActorError::Port {
            actor_id: self.actor_id,
            what,
            reason: format!("{e:?}"),
        }
    }

    /// Waits for replay's first status (None if `shutdown` comes first).
    ///
    /// Replay must be listening before the first step: iceoryx2 delivers nothing to a
    /// subscriber that connects later. Replay creates its step subscriber before it
    /// publishes any status, so a status proves the subscriber exists.
    fn wait_for_replay(
        &self,
        heart: &mut ipc::Heart,
        timeout_s: f64,
        shutdown: &AtomicBool,
    ) -> Result<Option<ReplayStatus>, ActorError> {
        let t0 = Instant::now();
        let status = loop {
            heart.beat();
            if let Some(s) = self
                .status
                .receive()
                .map_err(|e| self.error("receive status", &e))?
            {
                break *s;
            }
            if shutdown.load(Ordering::Relaxed) {
                return Ok(None);
            }
            if t0.elapsed().as_secs_f64() > timeout_s {
                return Err(ActorError::ReplayTimeout {
                    actor_id: self.actor_id,
                    what: "replay did not start".into(),
                    timeout_s,
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        self.steps
            .update_connections()
            .map_err(|e| self.error("connect steps", &e))?;
        Ok(Some(status))
    }

    /// Publishes `step` (numbered with the actor id's step counter) with its `frame` as
    /// payload, written straight into shared memory. A state step (no frame) of a
    /// simulation actor joins the batch, which goes out when due (see [`ipc::StepBatch`]);
    /// [`Self::flush`] sends it before the actor waits for anything.
    fn publish(
        &self,
        step: &Step,
        frame: &[u8],
        summary: &mut ActorSummary,
    ) -> Result<(), ActorError> {
        let mut step = Step {
            seq: summary.steps_sent as u32,
            flags: step.flags | step_flags::KEEPS,
            ..*step
        };
        if let Some(from) = self.resync_from.take() {
            step.flags |= step_flags::RESENT;
            step.lead = (summary.steps_sent - from).min(u64::from(u32::MAX)) as u32;
        }
        self.keep(summary.steps_sent, &step, frame, summary);
        summary.steps_sent += 1;
        if frame.is_empty() {
            let due = self.batch.borrow_mut().push(step);
            // An episode's last step goes at once: a reset may take a while.
            if due || self.realtime || step.flags & step_flags::LAST != 0 {
                self.flush(summary)?;
            }
            return Ok(());
        }
        self.flush(summary)?;
        let mut sample = self
            .steps
            .loan_slice_uninit(frame.len())
            .map_err(|e| self.error("loan step", &e))?;
        *sample.user_header_mut() = step;
        let n = sample
            .write_from_slice(frame)
            .send()
            .map_err(|e| self.error("publish step", &e))?;
        if n == 0 {
            summary.steps_dropped += 1;
        }
        Ok(())
    }

    /// Keeps step number `seq` with its `frame` until replay acknowledges it: past the
    /// store's bound (a real-time actor only: one in simulation waits before) its oldest
    /// kept step is let go, counted.
    fn keep(&self, seq: u64, step: &Step, frame: &[u8], summary: &mut ActorSummary) {
        let mut kept = self.kept.borrow_mut();
        let parts = [bytemuck::bytes_of(step), frame];
        while kept.keep_parts(seq, &parts).is_err() {
            if kept.drop_oldest().is_none() {
                break;
            }
            summary.kept_dropped += 1;
        }
    }

    /// Sends the kept steps from `from` on again (a restarted replay has the ones before),
    /// each as a sample of its own, marked [`step_flags::RESENT`], the first declaring the
    /// steps before it that are not kept (its `lead`); with none kept, the next step sent
    /// declares them. The steps publisher first connects to the new replay's subscriber,
    /// and the batch goes out first (its steps are kept: replay takes them once, in order).
    fn send_again(&self, from: u64, steps_sent: u64) -> Result<(), ActorError> {
        self.steps
            .update_connections()
            .map_err(|e| self.error("connect steps", &e))?;
        self.batch
            .borrow_mut()
            .send(&self.steps)
            .map_err(|e| self.error("publish steps", &e))?;
        let kept = self.kept.borrow();
        let (_, steps) = kept.pending_from(from);
        let mut first = true;
        for (seq, bytes) in steps {
            let n = size_of::<Step>();
            let mut step: Step = bytemuck::pod_read_unaligned(&bytes[..n]);
            step.flags |= step_flags::RESENT;
            if std::mem::take(&mut first) {
                step.lead = (seq - from).min(u64::from(u32::MAX)) as u32;
            }
            let frame = &bytes[n..];
            let sample = self
                .steps
                .loan_slice_uninit(frame.len())
                .map_err(|e| self.error("loan step", &e))?;
            let mut sample = sample;
            *sample.user_header_mut() = step;
            sample
                .write_from_slice(frame)
                .send()
                .map_err(|e| self.error("publish step", &e))?;
        }
        if first && from < steps_sent {
            self.resync_from.set(Some(from));
        }
        Ok(())
    }

    /// Sends the batched steps now.
    fn flush(&self, summary: &mut ActorSummary) -> Result<(), ActorError> {
        let (n, delivered) = self
            .batch
            .borrow_mut()
            .send(&self.steps)
            .map_err(|e| self.error("publish steps", &e))?;
        if delivered == 0 {
            summary.steps_dropped += n as u64;
        }
        Ok(())
    }

    /// Loads the newest weights that arrived into `policy` (never blocks); refuses, and
    /// counts, weights of another network.
    fn take_weights(
        &self,
        policy: &mut Acting,
        version: &mut u64,
        summary: &mut ActorSummary,
    ) -> Result<(), ActorError> {
        while let Some(w) = self
            .weights
            .receive()
            .map_err(|e| self.error("receive weights", &e))?
        {
            let h = *w.user_header();
            if h.layout_hash != policy.layout_hash()
                || w.payload().len() != policy.param_count()
                || w.payload().iter().any(|v| !v.is_finite())
            {
                summary.weights_refused += 1;
                continue;
            }
            if h.version > *version && policy.load_flat(w.payload()).is_ok() {
                *version = h.version;
                summary.weights_loaded += 1;
            }
        }
        Ok(())
    }

    /// Waits until replay has accounted for every step sent (or the actor knows it
    /// dropped them): nothing lost. Fills in the summary's acknowledged steps.
    fn wait_for_acks(
        &self,
        credit: &mut Credit,
        heart: &mut ipc::Heart,
        summary: &mut ActorSummary,
        timeout_s: f64,
    ) -> Result<(), ActorError> {
        self.flush(summary)?;
        let t0 = Instant::now();
        // Every step is kept until acknowledged, so every one is waited for; a real-time
        // actor's undelivered steps may have left the store (past its bound) and are not.
        let expected = match self.realtime {
            true => summary.steps_sent - summary.steps_dropped,
            false => summary.steps_sent,
        };
        let mut resent_at = Instant::now();
        let mut last_ack = 0;
        loop {
            heart.beat();
            credit.refresh(self, summary.steps_sent)?;
            summary.steps_acknowledged = credit.status.next_seq_per_actor[self.actor_id as usize];
            let settled = credit.settled(self.actor_id);
            if settled >= expected {
                return Ok(());
            }
            if settled != last_ack {
                last_ack = settled;
                resent_at = Instant::now();
            } else if resent_at.elapsed() > Duration::from_secs(1) {
                // No acknowledgement for a second: the steps replay lacks (a send given up
                // on a replay that stalled) go again; a repeat of one it has is harmless.
                let received = credit.status.received_seq_per_actor[self.actor_id as usize];
                self.send_again(received, summary.steps_sent)?;
                resent_at = Instant::now();
            }
            if t0.elapsed().as_secs_f64() > timeout_s {
                return Err(ActorError::ReplayTimeout {
                    actor_id: self.actor_id,
                    what: format!(
                        "replay acknowledged {} of {} steps",
                        summary.steps_acknowledged, expected
                    ),
                    timeout_s,
                });
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

/// The inserts an actor may still make: the newest status's credit (replay's rate
/// limiter) less this actor's steps that replay had not counted when it published it.
struct Credit {
    status: ReplayStatus,
    left: i64,
    acks: Acks,
    /// Steps sent and not yet acknowledged (durable) past which a simulation actor waits.
    max_unacked: u64,
    /// The newest status left less credit below the bound of unacknowledged steps than
    /// replay's limiter left: a wait now is a wait at the bound.
    at_bound: bool,
}

/// The bytes a kept step of `frame_bytes` frames takes.
fn step_bytes(frame_bytes: usize) -> usize {
    size_of::<armrl_proto::Step>() + frame_bytes
}

impl Credit {
    /// The credit of a replay status, for steps of `frame_bytes` frames, at most
    /// `max_unacked_bytes` of them sent and not yet acknowledged (at least one step).
    fn new(status: ReplayStatus, frame_bytes: usize, max_unacked_bytes: usize) -> Self {
        Self {
            left: status.insert_credit,
            acks: Acks::new(&status),
            status,
            max_unacked: (max_unacked_bytes / step_bytes(frame_bytes)).max(1) as u64,
            at_bound: false,
        }
    }

    /// Takes the newest status, with `steps_sent` sent so far.
    fn refresh(&mut self, ports: &Ports, steps_sent: u64) -> Result<(), ActorError> {
        while let Some(s) = ports
            .status
            .receive()
            .map_err(|e| ports.error("receive status", &e))?
        {
            self.status = *s;
            let id = ports.actor_id as usize;
            ports
                .kept
                .borrow_mut()
                .acknowledge(self.status.next_seq_per_actor[id]);
            let oldest = ports.kept.borrow().pending().next().map(|(seq, _)| seq);
            if self.acks.follow(&self.status, steps_sent, oldest) {
                // A new replay process: it gets what it lacks of the kept steps.
                ports.send_again(self.status.received_seq_per_actor[id], steps_sent)?;
            }
            // The credit counts what replay's limiter has counted: received, durable or not;
            // and no more than `max_unacked` steps go ahead of replay's acknowledgement.
            let received = self.acks.received(&self.status, ports.actor_id);
            let acked = self.acks.settled(&self.status, ports.actor_id);
            let unacked_left = self.max_unacked as i64 - steps_sent.saturating_sub(acked) as i64;
            let limiter_left =
                self.status.insert_credit - steps_sent.saturating_sub(received) as i64;
            self.left = limiter_left.min(unacked_left);
            self.at_bound = unacked_left < limiter_left;
        }
        Ok(())
    }

    /// Steps of `actor_id` replay has settled.
    fn settled(&self, actor_id: u32) -> u64 {
        self.acks.settled(&self.status, actor_id)
    }

    /// One step sent.
    fn spend(&mut self) {
        self.left -= 1;
    }

    fn exhausted(&self) -> bool {
        self.left <= 0
    }
}

/// Durations on a log scale, 16 buckets per octave of microseconds (4.4 % apart): the
/// quantiles of an actor's control cycles without keeping each.
#[derive(Debug, Clone)]
pub struct CycleHistogram {
    counts: Vec<u64>,
    total: u64,
}

impl Default for CycleHistogram {
    fn default() -> Self {
        Self {
            counts: vec![0; Self::BUCKETS],
            total: 0,
        }
    }
}

impl CycleHistogram {
    const PER_OCTAVE: f64 = 16.0;
    /// Up to 2²⁴ µs (17 s); longer cycles go into the last bucket.
    const BUCKETS: usize = 24 * 16;

    /// Counts a cycle of `us` microseconds.
    pub fn add(&mut self, us: f64) {
        let i = (us.max(1.0).log2() * Self::PER_OCTAVE) as usize;
        self.counts[i.min(Self::BUCKETS - 1)] += 1;
        self.total += 1;
    }

    /// The `q` quantile (0..=1), µs: the middle of its bucket (0 if nothing was counted).
    pub fn quantile(&self, q: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return ((i as f64 + 0.5) / Self::PER_OCTAVE).exp2();
            }
        }
        ((Self::BUCKETS as f64 - 0.5) / Self::PER_OCTAVE).exp2()
    }
}

/// One episode's statistics while it runs.
#[derive(Debug, Default)]
struct EpisodeTally {
    ret: f64,
    len: u32,
    random_steps: u32,
    cycle_sum_us: f64,
    cycle_max_us: f64,
    /// Newest weights version an action of it was chosen with.
    version: u64,
}

impl EpisodeTally {
    fn step(&mut self, reward: f32, cycle_us: f64) {
        self.len += 1;
        self.ret += f64::from(reward);
        self.cycle_sum_us += cycle_us;
        self.cycle_max_us = self.cycle_max_us.max(cycle_us);
    }

    /// The message of the finished episode.
    fn stats(
        &self,
        episode_id: u64,
        actor_id: u32,
        actor_steps: u64,
        env: &dyn Env,
    ) -> EpisodeStats {
        let metrics = env.metrics();
        EpisodeStats {
            episode_id,
            actor_steps_total: actor_steps,
            actor_id,
            length: self.len,
            episode_return: self.ret as f32,
            final_distance_m: metrics.task_distance_m,
            weights_version: self.version as u32,
            random_steps: self.random_steps,
            cycle_time_mean_us: (self.cycle_sum_us / f64::from(self.len.max(1))) as f32,
            cycle_time_max_us: self.cycle_max_us as f32,
            box_exits: metrics.box_exits,
            joint_limit_steps: metrics.joint_limit_steps,
        }
    }
}

/// Runs actor `actor_id` for `env_steps_budget` env steps, or until `shutdown` is set.
/// Episodes `record` names are also sent, instant by instant, to the recorder.
#[allow(clippy::too_many_arguments)]
pub fn run(
    config: &Config,
    env_config: &EnvConfig,
    record: &RecordConfig,
    ctx: &RunContext,
    actor_id: u32,
    incarnation: Incarnation,
    env_steps_budget: u64,
    seed: u64,
    shutdown: &AtomicBool,
) -> Result<ActorSummary, ActorError> {
    run_env(
        make_env(env_config)?,
        config,
        record,
        ctx,
        actor_id,
        incarnation,
        env_steps_budget,
        seed,
        shutdown,
    )
}

/// [`run`] with an environment built elsewhere (a Python actor's Gymnasium env, through
/// the `armrl` Python package).
#[allow(clippy::too_many_arguments)]
pub fn run_env(
    env: Box<dyn Env + '_>,
    config: &Config,
    record: &RecordConfig,
    ctx: &RunContext,
    actor_id: u32,
    incarnation: Incarnation,
    env_steps_budget: u64,
    seed: u64,
    shutdown: &AtomicBool,
) -> Result<ActorSummary, ActorError> {
    let Some(mut actor) = ActorLoop::open(
        env,
        config,
        record,
        ctx,
        actor_id,
        incarnation,
        env_steps_budget,
        seed,
        shutdown,
    )?
    else {
        return Ok(ActorSummary {
            actor_id,
            ..Default::default()
        });
    };
    while actor.summary.env_steps < env_steps_budget && !shutdown.load(Ordering::Relaxed) {
        if !actor.run_episode()? {
            break;
        }
    }
    actor.finish()
}

/// An actor's loop between [`ActorLoop::open`] and [`ActorLoop::finish`]: its environment,
/// policy and ports, and what it has counted so far.
///
/// The fields drop in this order, as `run_env`'s locals did: the heart and the ports before
/// the node, the environment last.
struct ActorLoop<'a> {
    cycles: CycleHistogram,
    next_tick: Instant,
    period: Duration,
    returns_sum: f64,
    episode_id: u64,
    clipped: Vec<f32>,
    action: Vec<f32>,
    weights_version: u64,
    credit: Credit,
    summary: ActorSummary,
    rng: ChaCha8Rng,
    random_budget: u64,
    heart: ipc::Heart,
    /// The control period, ns (the recorded instants' simulated time).
    dt_ns: u64,
    frame_state: FrameState,
    ports: Ports,
    frame_bytes: usize,
    /// The actor's iceoryx2 node, kept until its ports and heart are gone.
    _node: iceoryx2::node::Node<ipc::Ipc>,
    frames: FrameStack,
    policy: Acting,
    spec: EnvSpec,
    env: Box<dyn Env + 'a>,
    config: &'a Config,
    record: &'a RecordConfig,
    shutdown: &'a AtomicBool,
    actor_id: u32,
    env_steps_budget: u64,
    seed: u64,
}

/// The episode an actor is in: the message of its next step, its newest observation,
/// whether it is recorded in full, and its statistics so far.
struct Episode {
    step: Step,
    obs: Vec<f32>,
    recorded: bool,
    tally: EpisodeTally,
}

impl<'a> ActorLoop<'a> {
    /// Checks `env`'s shapes, builds the policy, opens the ports of actor `actor_id` and
    /// waits for replay (None if `shutdown` comes first). Counts go on from the
    /// predecessors' (see [`Incarnation`]).
    #[allow(clippy::too_many_arguments)]
    fn open(
        env: Box<dyn Env + 'a>,
        config: &'a Config,
        record: &'a RecordConfig,
        ctx: &RunContext,
        actor_id: u32,
        incarnation: Incarnation,
        env_steps_budget: u64,
        seed: u64,
        shutdown: &'a AtomicBool,
    ) -> Result<Option<Self>, ActorError> {
        let spec = env.spec();
        if spec.obs_dim > MAX_OBS_DIM || spec.action_dim > MAX_ACTION_DIM {
            return Err(ActorError::Shape {
                obs_dim: spec.obs_dim,
                action_dim: spec.action_dim,
            });
        }
        let shape = PolicyShape::of_run(ctx)?;
        let policy = Acting::new(ctx.algorithm, &shape)?;
        let frames = FrameStack::for_policy(&shape);
        let node = ipc::node(&format!("armrl-actor-{actor_id}-{}", ctx.run_id))?;
        let frame_bytes = spec.frame.bytes();
        let recording = record
            .records(actor_id)
            .then(|| env.camera().map_or(0, |(rgb, _, _)| rgb.len()));
        let max_unacked = config.max_unacked_bytes();
        let sizes = (frame_bytes, max_unacked);
        let ports = Ports::open(&node, ctx, actor_id, config.mode, sizes, recording)?;
        let frame_state = FrameState::default();
        let dt_ns = (f64::from(env.control_dt_s()) * 1e9) as u64;
        let mut heart =
            ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::ACTOR, actor_id)?;
        let Some(status) = ports.wait_for_replay(&mut heart, config.replay_timeout_s, shutdown)?
        else {
            return Ok(None);
        };

        // A restarted actor draws other actions; its episodes (new ids) get other seeds.
        let rng = ChaCha8Rng::seed_from_u64(mix_seed(
            seed ^ 0xac70_0000 ^ (u64::from(incarnation.number) << 48),
        ));
        let random_budget = config
            .learning_starts
            .div_ceil(ctx.shape.n_actors.max(1) as u64);
        // Counts go on from the predecessors': the budget, the random steps, and the steps
        // replay has taken from this actor id (so the insert credit and the final
        // acknowledgement stay right after a restart).
        let summary = ActorSummary {
            actor_id,
            env_steps: incarnation.env_steps_done,
            steps_sent: status.received_seq_per_actor[actor_id as usize],
            ..Default::default()
        };
        let credit = Credit::new(status, frame_bytes, max_unacked);
        let weights_version = 0u64;
        let action = vec![0.0f32; spec.action_dim];
        let clipped = vec![0.0f32; spec.action_dim];
        let episode_id = incarnation.first_episode;
        let returns_sum = 0.0f64;
        let period = Duration::from_secs_f64(f64::from(env.control_dt_s()));
        let next_tick = Instant::now();
        let cycles = CycleHistogram::default();
        Ok(Some(Self {
            cycles,
            next_tick,
            period,
            returns_sum,
            episode_id,
            clipped,
            action,
            weights_version,
            credit,
            summary,
            rng,
            random_budget,
            heart,
            dt_ns,
            frame_state,
            ports,
            frame_bytes,
            _node: node,
            frames,
            policy,
            spec,
            env,
            config,
            record,
            shutdown,
            actor_id,
            env_steps_budget,
            seed,
        }))
    }

    /// Runs the next episode, from its reset to its last step: false if the stop or the
    /// budget cut it short.
    fn run_episode(&mut self) -> Result<bool, ActorError> {
        let mut episode = self.start_episode()?;
        loop {
            self.heart.beat();
            if self.shutdown.load(Ordering::Relaxed)
                || self.summary.env_steps >= self.env_steps_budget
            {
                return Ok(false);
            }
            self.ports.take_weights(
                &mut self.policy,
                &mut self.weights_version,
                &mut self.summary,
            )?;
            self.credit.refresh(&self.ports, self.summary.steps_sent)?;
            if self.config.mode == Mode::Simulation && self.credit.exhausted() {
                self.wait_for_credit()?;
                continue;
            }

            // PPO acts with its policy only (each step carries the policy's log-probability):
            // it waits for the learner's first weights rather than act at random.
            if self.weights_version == 0 && self.policy.algorithm() == Algorithm::Ppo {
                self.idle_without_weights()?;
                continue;
            }
            if self.take_step(&mut episode)? {
                self.end_episode(&episode.tally)?;
                return Ok(true);
            }
        }
    }

    /// Resets the environment with the episode's seed, publishes the episode's first step
    /// and, if the episode is recorded, sends its first instant to the recorder.
    fn start_episode(&mut self) -> Result<Episode, ActorError> {
        let spec = self.spec;
        let episode_seed = mix_seed(
            self.seed
                .wrapping_add(self.episode_id.wrapping_mul(0x9e37_79b9)),
        );
        let ts = self.env.reset(episode_seed);
        let mut step = Step::zeroed();
        step.actor_id = self.actor_id;
        step.episode_id = self.episode_id;
        step.obs_dim = spec.obs_dim as u16;
        step.action_dim = spec.action_dim as u16;
        step.flags = step_flags::FIRST;
        step.discount = ts.discount;
        step.observation[..spec.obs_dim].copy_from_slice(ts.observation);
        let obs = ts.observation.to_vec();
        check_frame(self.env.image(), self.frame_bytes)?;
        self.ports
            .publish(&step, self.env.image().unwrap_or(&[]), &mut self.summary)?;
        self.frames.reset(self.env.image().unwrap_or(&[]));
        self.credit.spend();
        let recorded = self.record.records_episode(self.actor_id, self.episode_id);
        if self.record_frame(recorded, 0, step_flags::FIRST, 0.0)? {
            self.summary.episodes_recorded += 1;
        }
        Ok(Episode {
            step,
            obs,
            recorded,
            tally: EpisodeTally::default(),
        })
    }

    /// Simulation mode without insert credit: sends the batched steps (replay's credit
    /// grows with the steps it has), then waits until replay gives credit or the stop comes,
    /// counting the time waited.
    fn wait_for_credit(&mut self) -> Result<(), ActorError> {
        self.ports.flush(&mut self.summary)?;
        let wait = Instant::now();
        let mut slice = wait;
        while self.credit.exhausted() && !self.shutdown.load(Ordering::Relaxed) {
            self.heart.beat();
            std::thread::sleep(Duration::from_micros(200));
            let at_bound = self.credit.at_bound;
            self.credit.refresh(&self.ports, self.summary.steps_sent)?;
            let now = Instant::now();
            if at_bound {
                self.summary.unacked_wait_s += (now - slice).as_secs_f64();
            }
            slice = now;
        }
        self.summary.rate_limited_s += wait.elapsed().as_secs_f64();
        Ok(())
    }

    /// A PPO actor without weights yet: sends the batched steps and sleeps a millisecond.
    fn idle_without_weights(&mut self) -> Result<(), ActorError> {
        self.ports.flush(&mut self.summary)?;
        std::thread::sleep(Duration::from_millis(1));
        // The control period starts with the first action.
        self.next_tick = Instant::now();
        Ok(())
    }

    /// One control cycle of `episode`: chooses the action (the policy's once it has weights
    /// and the random steps are done, else uniformly random), steps the environment,
    /// publishes and records the step, and in realtime mode keeps the control period.
    /// Whether the step was the episode's last.
    fn take_step(&mut self, episode: &mut Episode) -> Result<bool, ActorError> {
        let Episode {
            step,
            obs,
            recorded,
            tally,
        } = episode;
        let cycle = Instant::now();
        let use_policy = self.weights_version > 0 && self.summary.env_steps >= self.random_budget;
        step.log_prob = 0.0;
        if use_policy {
            step.log_prob = self.policy_action(obs.as_slice(), tally)?;
        } else {
            for a in self.action.iter_mut() {
                *a = self.rng.random_range(-1.0..=1.0);
            }
            tally.random_steps += 1;
        }
        // What the environment gets: SAC's squashed sample, PPO's sample clipped (a
        // random action is in the box already).
        let env_action = if use_policy {
            self.policy.env_action(&self.action, &mut self.clipped)
        } else {
            &self.action
        };
        let ts = self.env.step(env_action);
        self.summary.env_steps += 1;
        let last = ts.step_type == StepType::Last;

        step.t = tally.len + 1;
        step.flags = if last { step_flags::LAST } else { 0 }
            | if use_policy {
                0
            } else {
                step_flags::RANDOM_ACTION
            };
        step.weights_version = if use_policy {
            self.weights_version as u32
        } else {
            0
        };
        step.reward = ts.reward;
        step.discount = ts.discount;
        step.action[..self.spec.action_dim].copy_from_slice(&self.action);
        step.observation[..self.spec.obs_dim].copy_from_slice(ts.observation);
        obs.copy_from_slice(ts.observation);
        self.ports
            .publish(step, self.env.image().unwrap_or(&[]), &mut self.summary)?;
        self.frames.push(self.env.image().unwrap_or(&[]));
        self.credit.spend();
        self.record_frame(*recorded, step.t, step.flags, step.reward)?;
        let cycle_us = cycle.elapsed().as_secs_f64() * 1e6;
        tally.step(step.reward, cycle_us);
        self.cycles.add(cycle_us);
        if self.config.mode == Mode::Realtime {
            self.keep_period();
        }
        Ok(last)
    }

    /// Draws the policy's action for `obs` into `self.action`, refusing a non-finite one,
    /// and counts it in the summary and the episode's `tally`: its log-probability.
    fn policy_action(&mut self, obs: &[f32], tally: &mut EpisodeTally) -> Result<f32, ActorError> {
        let rng = &mut self.rng;
        let mut noise = || rng.sample::<f32, _>(StandardNormal);
        let log_prob = self.policy.draw(
            obs,
            self.frames.as_slice(),
            Some(&mut noise),
            &mut self.action,
        );
        if self.action.iter().any(|a| !a.is_finite()) {
            return Err(ActorError::NonFiniteAction {
                actor_id: self.actor_id,
                version: self.weights_version,
                action: self.action.clone(),
                mean: self.policy.last_distribution().0.to_vec(),
            });
        }
        self.summary.policy_steps += 1;
        self.summary.max_weights_version_used = self
            .summary
            .max_weights_version_used
            .max(self.weights_version);
        tally.version = tally.version.max(self.weights_version);
        Ok(log_prob)
    }

    /// Sends the environment's instant `t` (with `flags` and `reward`) to the recorder if
    /// the episode is `recorded` and the actor records: whether it was sent.
    fn record_frame(
        &mut self,
        recorded: bool,
        t: u32,
        flags: u32,
        reward: f32,
    ) -> Result<bool, ActorError> {
        let Some(p) = self.ports.frames.as_ref().filter(|_| recorded) else {
            return Ok(false);
        };
        let header = self.frame_header(t, flags);
        send_frame(
            p,
            self.env.as_ref(),
            header,
            reward,
            &mut self.frame_state,
            &mut self.summary,
        )
        .map_err(|e| self.ports.error("publish frame", &e))?;
        Ok(true)
    }

    /// The header of the current episode's recorded instant `t`, with `flags`.
    fn frame_header(&self, t: u32, flags: u32) -> FrameHeader {
        FrameHeader {
            episode_id: self.episode_id,
            sim_time_ns: u64::from(t) * self.dt_ns,
            actor_id: self.actor_id,
            t,
            flags,
            ..Default::default()
        }
    }

    /// Realtime mode: sleeps until the next control period starts, or counts a missed
    /// deadline and starts it now.
    fn keep_period(&mut self) {
        self.next_tick += self.period;
        let now = Instant::now();
        if self.next_tick > now {
            std::thread::sleep(self.next_tick - now);
        } else {
            self.summary.deadline_misses += 1;
            self.next_tick = now;
        }
    }

    /// Publishes the statistics of the episode that just ended (counted in `tally`), adds
    /// its return, and moves on to the next episode id.
    fn end_episode(&mut self, tally: &EpisodeTally) -> Result<(), ActorError> {
        let stats = tally.stats(
            self.episode_id,
            self.actor_id,
            self.summary.env_steps,
            self.env.as_ref(),
        );
        self.ports
            .episodes
            .send_copy(stats)
            .map_err(|e| self.ports.error("publish episode", &e))?;
        self.summary.episodes += 1;
        self.returns_sum += tally.ret;
        self.episode_id += 1;
        Ok(())
    }

    /// Sends the recorder what is pending, fills in the summary's mean return and cycle
    /// quantiles, and waits for replay to acknowledge every step: the actor's summary.
    fn finish(mut self) -> Result<ActorSummary, ActorError> {
        // The instants of an episode the stop cut short.
        if let Some(p) = self.ports.frames.as_ref() {
            send_pending(p, &mut self.frame_state, &mut self.summary)
                .map_err(|e| self.ports.error("publish frame", &e))?;
        }
        if self.summary.episodes > 0 {
            self.summary.mean_return = self.returns_sum / self.summary.episodes as f64;
        }
        self.summary.cycle_time_p50_us = self.cycles.quantile(0.5);
        self.summary.cycle_time_p99_us = self.cycles.quantile(0.99);
        self.ports.wait_for_acks(
            &mut self.credit,
            &mut self.heart,
            &mut self.summary,
            self.config.replay_timeout_s,
        )?;
        Ok(self.summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cycle_quantiles_are_within_a_bucket_of_the_true_ones() {
        let mut h = CycleHistogram::default();
        assert_eq!(h.quantile(0.5), 0.0);
        // 1..=1000 µs, one each: the median is 500, the 99th percentile 990.
        for us in 1..=1000 {
            h.add(f64::from(us));
        }
        for (q, truth) in [(0.5, 500.0), (0.99, 990.0)] {
            let got = h.quantile(q);
            assert!((got / truth - 1.0).abs() < 0.05, "q{q}: {got} vs {truth}");
        }
        // A cycle past the last bucket still counts, in the last.
        h.add(1e9);
        assert!(h.quantile(1.0) > 1e6);
    }

    #[test]
    fn after_a_replay_restart_steps_sent_before_it_count_as_settled() {
        let mut status = ReplayStatus::zeroed();
        status.epoch = 7;
        let mut acks = Acks::new(&status);
        status.next_seq_per_actor[2] = 40;
        assert!(!acks.follow(&status, 50, Some(40)));
        assert_eq!(acks.settled(&status, 2), 40);
        // A new replay process, restored with 30 of this actor's steps, when the actor kept
        // none (a replay without its log): the 20 sent since are lost, never waited for.
        status.epoch = 8;
        status.next_seq_per_actor[2] = 30;
        assert!(acks.follow(&status, 50, None));
        assert_eq!(acks.settled(&status, 2), 50);
        // Later steps are acknowledged by the new process as usual.
        status.next_seq_per_actor[2] = 58;
        assert_eq!(acks.settled(&status, 2), 58);
        // What was received counts apart from what is acknowledged (durable).
        status.received_seq_per_actor[2] = 59;
        assert_eq!(acks.received(&status, 2), 59);
        assert_eq!(acks.settled(&status, 2), 58);
        // Another restart, with steps 55.. kept: those are sent again and waited for, the
        // ones before them the actor no longer has are settled.
        status.epoch = 9;
        status.next_seq_per_actor[2] = 52;
        assert!(acks.follow(&status, 60, Some(55)));
        assert_eq!(acks.settled(&status, 2), 55);
        status.next_seq_per_actor[2] = 60;
        assert_eq!(acks.settled(&status, 2), 60);
    }
}
