//! The armrl wire protocol: every message that crosses a process boundary, and the names of
//! the iceoryx2 services that carry them.
//!
//! Every type here is `#[repr(C)]`, `ZeroCopySend`, `Pod` (so the compiler checks it has no
//! padding and any byte pattern is valid) and has a `type_name` that carries
//! [`PROTOCOL_VERSION`], so a process built from another protocol version fails to open a
//! service with iceoryx2's `IncompatibleTypes` instead of misreading shared memory. The size of
//! each type is pinned by a compile-time assertion: changing a layout without bumping the
//! version does not compile.
//!
//! This crate is data only: constructors and accessors, no logic.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

pub mod ipc;
pub mod resend;

/// `eprintln!` that never panics: a line to stderr, dropped if stderr cannot be written (a
/// role's stderr is its log file in the run directory, which may be on a full disk; the
/// standard macro panics then). Roles and the supervisor report through it.
#[macro_export]
macro_rules! log_line {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

/// [`log_line!`] without the newline (a progress line rewritten in place).
#[macro_export]
macro_rules! log_part {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stderr(), $($arg)*);
    }};
}

/// Version of the message layouts below. Bump it with any layout change (and any change of
/// a payload's encoding: v5, recorded instants sent as their values after an episode's first;
/// v6, the uniform table's batches carry the statistics of every observation inserted; v7,
/// replay acknowledges durable steps apart from received ones, and a step declares the
/// steps its sender dropped before it).
pub const PROTOCOL_VERSION: u32 = 7;

/// Largest observation vector a [`Step`] can carry.
pub const MAX_OBS_DIM: usize = 48;
/// Largest action vector a [`Step`] can carry.
pub const MAX_ACTION_DIM: usize = 8;
/// Largest number of actors of one run (the size of the per-actor tables in [`ReplayStatus`]).
pub const MAX_ACTORS: usize = 64;

/// The topics of one run. Each maps to the service `armrl/<run-id>/<topic>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// Publish-subscribe, actors → replay: one [`Step`] per env step.
    Steps,
    /// Request-response, learner → replay: [`SampleRequest`] answered by a [`BatchHeader`]
    /// and a flat `[f32]` batch.
    Sample,
    /// Publish-subscribe, learner → actors: a [`WeightsHeader`] and the policy's flat `[f32]`
    /// parameters; history 1, newest wins.
    Weights,
    /// Publish-subscribe, actors → supervisor: one [`EpisodeStats`] per finished episode.
    Episodes,
    /// Publish-subscribe, learner → supervisor: [`LearnerStats`].
    LearnerStats,
    /// Publish-subscribe, replay → actors and supervisor: [`ReplayStatus`] (insert permits of
    /// the rate limiter, per-actor insert counts); history 1.
    ReplayStatus,
    /// Recorded episodes, step by step, for the recorder ([`FrameHeader`] + bytes).
    Frames,
    /// Every role's [`Heartbeat`], for the supervisor.
    Heartbeats,
}

impl Topic {
    /// The topic's part of the service name.
    pub const fn as_str(self) -> &'static str {
        match self {
            Topic::Steps => "steps",
            Topic::Sample => "sample",
            Topic::Weights => "weights",
            Topic::Episodes => "episodes",
            Topic::LearnerStats => "learner-stats",
            Topic::ReplayStatus => "replay-status",
            Topic::Frames => "frames",
            Topic::Heartbeats => "heartbeats",
        }
    }
}

/// The iceoryx2 service name of `topic` in run `run_id`: `armrl/<run-id>/<topic>`, so two
/// runs on one host never meet.
pub fn service_name(run_id: &str, topic: Topic) -> String {
    format!("armrl/{run_id}/{}", topic.as_str())
}

/// The shape of a camera frame: `height × width × channels` bytes, row-major, channels
/// last (RGB). All zero for tasks without a camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameShape {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Bytes per pixel (3 for RGB).
    pub channels: usize,
}

impl FrameShape {
    /// No camera.
    pub const NONE: Self = Self {
        width: 0,
        height: 0,
        channels: 0,
    };

    /// Bytes of one frame.
    pub const fn bytes(&self) -> usize {
        self.width * self.height * self.channels
    }
}

/// The learner's algorithm, which decides replay's table and the actors' policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    /// Soft Actor-Critic: a tanh-squashed Gaussian policy, replay's uniform table.
    #[default]
    Sac,
    /// PPO with a fixed KL penalty: a Gaussian policy with free log σ whose samples the
    /// environment clips, replay's queue table of trajectory fragments.
    Ppo,
}

impl Algorithm {
    /// The name experiment files use.
    pub const fn as_str(self) -> &'static str {
        match self {
            Algorithm::Sac => "sac",
            Algorithm::Ppo => "ppo",
        }
    }
}

/// The shapes an environment produces and consumes; fixed for a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvSpec {
    /// Length of the state observation vector.
    pub obs_dim: usize,
    /// Length of the action vector; every component lies in [-1, 1].
    pub action_dim: usize,
    /// The camera frame each step carries beside the state vector ([`FrameShape::NONE`]
    /// for state-only tasks).
    pub frame: FrameShape,
}

/// What every role of a run is told at start, beside its own config section.
#[derive(Debug, Clone)]
pub struct RunContext {
    /// Run id; scopes the service names.
    pub run_id: String,
    /// Sizes all processes agree on.
    pub shape: ipc::RunShape,
    /// The environment's shapes.
    pub spec: EnvSpec,
    /// Transitions per sampled batch.
    pub batch_size: usize,
    /// Frames stacked per observation in a batch (1: the newest only).
    pub frame_stack: usize,
    /// Hidden layer widths of the policy network (actors build the same network).
    pub policy_hidden: Vec<usize>,
    /// The image encoder in front of the policy, for tasks with frames (`None` otherwise).
    pub policy_encoder: Option<ConvSpec>,
    /// The policy's log σ range.
    pub policy_log_std_bounds: [f32; 2],
    /// The learner's algorithm: which policy the actors run and which table replay keeps.
    pub algorithm: Algorithm,
    /// Transitions per trajectory fragment of replay's queue table (PPO; 0 for SAC).
    pub fragment_steps: usize,
}

/// Layers of a convolutional image encoder: `channels` filters of `kernel × kernel` per
/// layer, one layer per stride, "valid" padding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConvSpec {
    /// Filters per layer.
    pub channels: usize,
    /// Kernel side, pixels.
    pub kernel: usize,
    /// Stride of each layer.
    pub strides: Vec<usize>,
}

/// Bits of [`Step::flags`].
pub mod step_flags {
    /// The step is the first of an episode: it carries the initial observation only
    /// (its action, reward and discount are meaningless).
    pub const FIRST: u32 = 1;
    /// The step is the last of an episode (terminal if its discount is 0, truncated if 1).
    pub const LAST: u32 = 2;
    /// The action that led here was drawn uniformly at random, not from the policy.
    pub const RANDOM_ACTION: u32 = 4;
    /// Set on a sample's header only: its payload holds the actor's next steps, whole
    /// [`crate::Step`]s in order (state-only steps are batched, up to
    /// [`crate::MAX_STEPS_PER_SAMPLE`] per sample; see [`crate::steps_of`]); on a frames
    /// sample's, its next recorded instants (see [`crate::frames_of`]).
    pub const MORE: u32 = 8;
    /// The sender keeps every step until replay acknowledges it and sends the kept ones
    /// again to a restarted replay: until the sender's stream is in order again (a step at
    /// the counter replay expects, or one marked [`RESENT`]), a restarted replay discards
    /// its steps that leave a gap (they come again) instead of counting the gap lost.
    pub const KEEPS: u32 = 16;
    /// The step is sent again (to a restarted replay, or after a link's resend): a repeat
    /// of it is expected and harmless, counted apart from duplicates; its
    /// [`crate::Step::lead`] declares the steps before it that will never come.
    pub const RESENT: u32 = 32;
}

/// The most steps one sample of the steps service carries (its header and the payload's).
pub const MAX_STEPS_PER_SAMPLE: usize = 32;

/// A sample of the steps service whose payload is not what its header says: a batch that
/// is not a whole number of steps, or more of them than [`MAX_STEPS_PER_SAMPLE`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "a batch from actor {actor_id} of {bytes} bytes is not 1 to {} whole steps of {} bytes",
    MAX_STEPS_PER_SAMPLE - 1,
    size_of::<Step>()
)]
pub struct BadBatch {
    /// The sender.
    pub actor_id: u32,
    /// Bytes of its payload.
    pub bytes: usize,
}

/// The steps one sample of the steps service carries, each with its frame: the header and
/// its payload as the frame; or, when the header has [`step_flags::MORE`], the header and
/// then each step of the payload, none with a frame. No step keeps the `MORE` flag.
pub fn steps_of<'a>(
    header: &Step,
    payload: &'a [u8],
) -> Result<impl Iterator<Item = (Step, &'a [u8])> + 'a, BadBatch> {
    let mut first = *header;
    first.flags &= !step_flags::MORE;
    let size = size_of::<Step>();
    let (frame, rest): (&[u8], &[u8]) = if header.flags & step_flags::MORE != 0 {
        let n = payload.len() / size;
        if !payload.len().is_multiple_of(size) || n == 0 || n >= MAX_STEPS_PER_SAMPLE {
            return Err(BadBatch {
                actor_id: header.actor_id,
                bytes: payload.len(),
            });
        }
        (&[], payload)
    } else {
        (payload, &[])
    };
    // The payload need not be aligned for a `Step`: each is read unaligned.
    let more = rest.chunks_exact(size).map(|c| {
        let mut s: Step = bytemuck::pod_read_unaligned(c);
        s.flags &= !step_flags::MORE;
        (s, &[][..])
    });
    Ok(std::iter::once((first, frame)).chain(more))
}

/// One environment step as an actor publishes it (dm_env `TimeStep` shape).
///
/// A transition (s, a, r, discount, s') is not sent as such: replay rebuilds it from two
/// consecutive steps of one episode (s from the earlier, the rest from the later), so each
/// observation travels and is stored once.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.Step")]
pub struct Step {
    /// Episode counter of this actor, from 0.
    pub episode_id: u64,
    /// The actor that produced the step.
    pub actor_id: u32,
    /// Index of the step in its episode (0 for the first).
    pub t: u32,
    /// Version of the policy weights that chose the action (0: no weights received yet).
    pub weights_version: u32,
    /// [`step_flags`] bits.
    pub flags: u32,
    /// Reward received for the action that led here.
    pub reward: f32,
    /// Discount of this step: 0 at a terminal state, 1 otherwise (also at truncation).
    pub discount: f32,
    /// Valid length of [`Self::observation`].
    pub obs_dim: u16,
    /// Valid length of [`Self::action`].
    pub action_dim: u16,
    /// The actor id's step counter (0, 1, 2, … over all its processes, mod 2³²): replay
    /// counts a gap as steps lost and a repeat as a duplicate, refused.
    pub seq: u32,
    /// log π_b(a|s) of the action that led here under the policy that chose it (PPO's
    /// Gaussian, before the environment clipped the sample); 0 for SAC and random actions.
    pub log_prob: f32,
    /// With [`step_flags::RESENT`]: the steps just before this one (by [`Self::seq`]) that
    /// its sender no longer has and will never send (a real-time actor past its bound of
    /// kept steps, or steps a replay without its log lost): replay takes this step across
    /// the gap and counts it lost. 0 otherwise.
    pub lead: u32,
    /// The action that led to this step: in [-1, 1] for SAC; for PPO the Gaussian's sample,
    /// which the environment clips to [-1, 1].
    pub action: [f32; MAX_ACTION_DIM],
    /// The observation after the action.
    pub observation: [f32; MAX_OBS_DIM],
}
const _: () = assert!(size_of::<Step>() == 272);

impl Step {
    /// A zeroed step with the given shape.
    pub const fn zeroed() -> Self {
        Self {
            episode_id: 0,
            actor_id: 0,
            t: 0,
            weights_version: 0,
            flags: 0,
            reward: 0.0,
            discount: 0.0,
            obs_dim: 0,
            action_dim: 0,
            seq: 0,
            log_prob: 0.0,
            lead: 0,
            action: [0.0; MAX_ACTION_DIM],
            observation: [0.0; MAX_OBS_DIM],
        }
    }

    /// Is this the first step of an episode?
    pub const fn is_first(&self) -> bool {
        self.flags & step_flags::FIRST != 0
    }

    /// Is this the last step of an episode?
    pub const fn is_last(&self) -> bool {
        self.flags & step_flags::LAST != 0
    }

    /// The valid part of the observation.
    pub fn observation(&self) -> &[f32] {
        &self.observation[..(self.obs_dim as usize).min(MAX_OBS_DIM)]
    }

    /// The valid part of the action.
    pub fn action(&self) -> &[f32] {
        &self.action[..(self.action_dim as usize).min(MAX_ACTION_DIM)]
    }
}

impl Default for Step {
    fn default() -> Self {
        Self::zeroed()
    }
}

/// The learner's request for one batch of transitions.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.SampleRequest")]
pub struct SampleRequest {
    /// Sequence number chosen by the learner; echoed in the [`BatchHeader`].
    pub seq: u64,
    /// Number of transitions wanted.
    pub batch_size: u32,
    /// Queue table (PPO): fragments acted by weights older than this version are dropped
    /// and counted, not handed out. 0 for the uniform table.
    pub min_weights_version: u32,
}
const _: () = assert!(size_of::<SampleRequest>() == 16);

/// Header of a sampled batch; the payload is a flat `[f32]` in the layout of
/// [`BatchLayout`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.BatchHeader")]
pub struct BatchHeader {
    /// The request's [`SampleRequest::seq`].
    pub seq: u64,
    /// Transitions in the batch.
    pub batch_size: u32,
    /// Observation length.
    pub obs_dim: u32,
    /// Action length.
    pub action_dim: u32,
    /// Frames stacked per observation (1 without frames).
    pub frame_stack: u32,
    /// Steps in replay when the batch was drawn.
    pub replay_size: u64,
    /// Steps inserted into replay so far.
    pub inserts_total: u64,
    /// Bytes of one frame (0 without frames).
    pub frame_bytes: u32,
    /// 1 if the batch carries the behaviour's columns (log π_b and the episode-end flag:
    /// batches of the queue table), 0 otherwise.
    pub behaviour: u32,
    /// 1 if the batch carries the statistics of the observations inserted so far (the
    /// uniform table's batches: [`BatchLayout::obs_stats_ranges`]), 0 otherwise.
    pub obs_stats: u32,
    /// Always 0.
    pub reserved: u32,
}
const _: () = assert!(size_of::<BatchHeader>() == 56);

/// The layout of a batch's flat `[f32]` payload: `obs[B×O] | action[B×A] | reward[B] |
/// discount[B] | next_obs[B×O]`, row-major; for the queue table's batches (PPO) then
/// `log_prob[B] | end[B]` (log π_b(a|s), and 1 at an episode's last transition), B being
/// whole fragments of T consecutive transitions of one actor each, in time order; for the
/// uniform table's batches `obs_mean[O] | obs_std[O]` (the mean and standard deviation of
/// every observation inserted into the table so far, evicted ones included, over
/// [`BatchHeader::inserts_total`] steps: what an observation normaliser counts once per env
/// step, as Stable-Baselines3's `VecNormalize` does, where a batch's own rows over-count old
/// steps by how often they are drawn); then,
/// for visual tasks, the frames as bytes (the f32s viewed with `bytemuck::cast_slice`):
/// `obs_frames[B×K×F] | next_frames[B×K×F]`, K stacked frames of F bytes per transition,
/// oldest first, padded to whole f32s.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchLayout {
    /// Transitions B.
    pub batch_size: usize,
    /// Observation length O.
    pub obs_dim: usize,
    /// Action length A.
    pub action_dim: usize,
    /// Bytes F of one frame (0: no frames).
    pub frame_bytes: usize,
    /// Frames K stacked per observation (1: the newest only).
    pub frame_stack: usize,
    /// The behaviour's columns follow the state blocks (queue-table batches).
    pub behaviour: bool,
    /// The inserted observations' mean and σ follow (uniform-table batches).
    pub obs_stats: bool,
}

impl BatchLayout {
    /// The layout a [`BatchHeader`] describes.
    pub const fn of(h: &BatchHeader) -> Self {
        Self {
            batch_size: h.batch_size as usize,
            obs_dim: h.obs_dim as usize,
            action_dim: h.action_dim as usize,
            frame_bytes: h.frame_bytes as usize,
            frame_stack: h.frame_stack as usize,
            behaviour: h.behaviour != 0,
            obs_stats: h.obs_stats != 0,
        }
    }

    /// A layout without frames.
    pub const fn state(batch_size: usize, obs_dim: usize, action_dim: usize) -> Self {
        Self {
            batch_size,
            obs_dim,
            action_dim,
            frame_bytes: 0,
            frame_stack: 1,
            behaviour: false,
            obs_stats: false,
        }
    }

    /// A layout of the uniform table's batches: state blocks and the inserted observations'
    /// statistics.
    pub const fn uniform(batch_size: usize, obs_dim: usize, action_dim: usize) -> Self {
        Self {
            obs_stats: true,
            ..Self::state(batch_size, obs_dim, action_dim)
        }
    }

    /// A layout of the queue table's batches: state blocks and the behaviour's columns.
    pub const fn on_policy(batch_size: usize, obs_dim: usize, action_dim: usize) -> Self {
        Self {
            behaviour: true,
            ..Self::state(batch_size, obs_dim, action_dim)
        }
    }

    /// f32 count of the state part (the five blocks of [`Self::ranges`], and the two of
    /// [`Self::behaviour_ranges`] and of [`Self::obs_stats_ranges`] if the layout has them).
    pub const fn state_len(&self) -> usize {
        let extra = if self.behaviour { 2 } else { 0 };
        let stats = if self.obs_stats { 2 * self.obs_dim } else { 0 };
        self.batch_size * (2 * self.obs_dim + self.action_dim + 2 + extra) + stats
    }

    /// Bytes of one block of stacked frames (`obs_frames` or `next_frames`).
    pub const fn frames_block_bytes(&self) -> usize {
        self.batch_size * self.frame_stack * self.frame_bytes
    }

    /// Total f32 count of the payload.
    pub const fn len(&self) -> usize {
        self.state_len() + (2 * self.frames_block_bytes()).div_ceil(4)
    }

    /// Is the payload empty?
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Ranges of the five blocks, in order: obs, action, reward, discount, next_obs.
    pub const fn ranges(&self) -> [std::ops::Range<usize>; 5] {
        let b = self.batch_size;
        let obs_end = b * self.obs_dim;
        let act_end = obs_end + b * self.action_dim;
        let rew_end = act_end + b;
        let disc_end = rew_end + b;
        let next_end = disc_end + b * self.obs_dim;
        [
            0..obs_end,
            obs_end..act_end,
            act_end..rew_end,
            rew_end..disc_end,
            disc_end..next_end,
        ]
    }

    /// Ranges of the behaviour's columns, log π_b then end (empty without them).
    pub const fn behaviour_ranges(&self) -> [std::ops::Range<usize>; 2] {
        let next_end = self.batch_size * (2 * self.obs_dim + self.action_dim + 2);
        let b = if self.behaviour { self.batch_size } else { 0 };
        [next_end..next_end + b, next_end + b..next_end + 2 * b]
    }

    /// Ranges of the inserted observations' statistics, mean then σ (empty without them).
    pub const fn obs_stats_ranges(&self) -> [std::ops::Range<usize>; 2] {
        let start = self.behaviour_ranges()[1].end;
        let o = if self.obs_stats { self.obs_dim } else { 0 };
        [start..start + o, start + o..start + 2 * o]
    }
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.WeightsHeader")]
pub struct WeightsHeader {
    /// Monotonic version, from 1; an actor that has none acts with version 0.
    pub version: u64,
    /// Hash of the parameter layout (names and shapes); an actor refuses weights whose hash
    /// differs from its own network's.
    pub layout_hash: u64,
    /// Learner updates done when the weights were taken.
    pub updates: u64,
    /// Number of f32 values in the payload.
    pub param_count: u32,
    /// Always 0.
    pub reserved: u32,
}
const _: () = assert!(size_of::<WeightsHeader>() == 32);

/// Statistics of one finished episode.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.EpisodeStats")]
pub struct EpisodeStats {
    /// The actor's episode counter.
    pub episode_id: u64,
    /// Env steps this actor has sent so far, this episode included.
    pub actor_steps_total: u64,
    /// The actor.
    pub actor_id: u32,
    /// Steps in the episode.
    pub length: u32,
    /// Undiscounted return.
    pub episode_return: f32,
    /// Task metric, metres: final distance of the object to the goal (pusher), of the
    /// end-effector to the target (reacher).
    pub final_distance_m: f32,
    /// Newest weights version used in the episode.
    pub weights_version: u32,
    /// Steps of the episode whose action was drawn uniformly at random.
    pub random_steps: u32,
    /// Mean wall-clock time of one control cycle (policy + env step + publish), microseconds.
    pub cycle_time_mean_us: f32,
    /// Longest control cycle of the episode, microseconds.
    pub cycle_time_max_us: f32,
    /// Times the end-effector left its safety box (tasks with one).
    pub box_exits: u32,
    /// Steps that ended with a joint within its limit margin.
    pub joint_limit_steps: u32,
}
const _: () = assert!(size_of::<EpisodeStats>() == 56);

/// One instant of an episode an actor records in full, for the recorder. The payload is
/// `scene_bytes` of the scene record (every body's pose, the shapes, the joint states, and
/// the step's statistics, postcard-encoded: `armrl_actor::env::scene::Record::encode`)
/// followed by the camera image, `image_width * image_height * 3` bytes of
/// rgb8 (none when both are 0).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.FrameHeader")]
pub struct FrameHeader {
    /// Episode of the actor.
    pub episode_id: u64,
    /// Simulated time since the episode's reset, ns.
    pub sim_time_ns: u64,
    /// Actor.
    pub actor_id: u32,
    /// Step in the episode (0: the reset).
    pub t: u32,
    /// [`step_flags`].
    pub flags: u32,
    /// Length of the scene record at the start of the payload.
    pub scene_bytes: u32,
    /// Camera image width, pixels (0: no image).
    pub image_width: u32,
    /// Camera image height, pixels.
    pub image_height: u32,
}
const _: () = assert!(size_of::<FrameHeader>() == 40);

impl FrameHeader {
    /// Bytes of the image part of the payload.
    pub const fn image_bytes(&self) -> usize {
        self.image_width as usize * self.image_height as usize * 3
    }
}

/// A frames sample whose payload does not hold the instants its header says.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("a frames sample of actor {actor_id} of {bytes} bytes does not hold whole instants")]
pub struct BadFrames {
    /// The sender.
    pub actor_id: u32,
    /// Bytes of its payload.
    pub bytes: usize,
}

/// Recorded instants without an image a sample of the frames service carries at most (a
/// recording actor sends them several at a time, as it sends state steps).
pub const MAX_FRAMES_PER_SAMPLE: usize = 64;

/// The recorded instants one sample of the frames service carries, each with its payload
/// (its scene record and its image): the header and the payload; or, when the header has
/// [`step_flags::MORE`], the header's instant (its `scene_bytes` at the payload's start, no
/// image) and then each instant after it as its [`FrameHeader`] (unaligned) followed by its
/// scene record, none with an image. No instant keeps the `MORE` flag.
pub fn frames_of<'a>(
    header: &FrameHeader,
    payload: &'a [u8],
) -> Result<impl Iterator<Item = (FrameHeader, &'a [u8])> + 'a, BadFrames> {
    let bad = || BadFrames {
        actor_id: header.actor_id,
        bytes: payload.len(),
    };
    let mut first = *header;
    first.flags &= !step_flags::MORE;
    let batch = header.flags & step_flags::MORE != 0;
    let (own, rest) = if batch {
        let n = header.scene_bytes as usize;
        if header.image_bytes() != 0 || n > payload.len() {
            return Err(bad());
        }
        payload.split_at(n)
    } else {
        (payload, &[][..])
    };
    // Every instant after the first whole, before any is given.
    let size = size_of::<FrameHeader>();
    let (mut at, mut n) = (0, 1);
    while at < rest.len() {
        let h: FrameHeader = rest
            .get(at..at + size)
            .map(bytemuck::pod_read_unaligned)
            .ok_or_else(bad)?;
        at += size + h.scene_bytes as usize;
        n += 1;
        if h.image_bytes() != 0 || at > rest.len() || n > MAX_FRAMES_PER_SAMPLE {
            return Err(bad());
        }
    }
    let mut at = 0;
    let more = std::iter::from_fn(move || {
        let h = rest.get(at..at + size)?;
        let mut h: FrameHeader = bytemuck::pod_read_unaligned(h);
        h.flags &= !step_flags::MORE;
        let scene = &rest[at + size..at + size + h.scene_bytes as usize];
        at += size + h.scene_bytes as usize;
        Some((h, scene))
    });
    Ok(std::iter::once((first, own)).chain(more))
}

/// The kinds of role a [`Heartbeat`] comes from.
pub mod role_kind {
    /// The replay service.
    pub const REPLAY: u32 = 0;
    /// The learner.
    pub const LEARNER: u32 = 1;
    /// The recorder.
    pub const RECORDER: u32 = 2;
    /// An actor (its id in [`super::Heartbeat::id`]).
    pub const ACTOR: u32 = 3;
}

/// A role's sign of life, sent from its main loop a few times a second: a role whose
/// heartbeats stop is hung, and the supervisor treats it as dead.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.Heartbeat")]
pub struct Heartbeat {
    /// Beats sent by this process.
    pub seq: u64,
    /// [`role_kind`].
    pub kind: u32,
    /// Actor id (0 for the other roles).
    pub id: u32,
    /// The process.
    pub pid: u32,
    /// Files this process could not write so far (a checkpoint, a snapshot, its recording:
    /// a full disk), each reported in its log and summary, the run going on. Zero from a
    /// process of an older build (the word was reserved).
    pub write_failures: u32,
}
const _: () = assert!(size_of::<Heartbeat>() == 24);

/// Learner progress, published every few updates.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.LearnerStats")]
pub struct LearnerStats {
    /// Updates done (SAC's updates, PPO's minibatch steps).
    pub updates: u64,
    /// Transitions sampled so far.
    pub samples_total: u64,
    /// Newest published weights version.
    pub weights_version: u64,
    /// `losses/qf` (sum of both critics' losses) of the last update.
    pub critic_loss: f32,
    /// `losses/actor` of the last update.
    pub actor_loss: f32,
    /// `losses/alpha` of the last update.
    pub alpha_loss: f32,
    /// Entropy temperature α.
    pub alpha: f32,
    /// Mean Q1 over the last batch.
    pub q_mean: f32,
    /// Mean log π(a|s) over the last batch.
    pub log_pi_mean: f32,
    /// Updates per second since the previous stats message.
    pub updates_per_s: f32,
    /// [`algorithm`]: how to read the fields above. For PPO: `critic_loss` is the value
    /// loss, `actor_loss` L^CLIP, `alpha_loss` the KL term, `alpha` the policy's entropy,
    /// `q_mean` the mean V, `log_pi_mean` the mean |log π_old − log π_b| of the batch.
    pub algorithm: u32,
}
const _: () = assert!(size_of::<LearnerStats>() == 56);

/// Codes of [`LearnerStats::algorithm`].
pub mod algorithm {
    /// SAC.
    pub const SAC: u32 = 0;
    /// PPO.
    pub const PPO: u32 = 1;
}

impl LearnerStats {
    /// The algorithm's own name for each of the six shared fields, in their order
    /// (`critic_loss`, `actor_loss`, `alpha_loss`, `alpha`, `q_mean`, `log_pi_mean`): SAC's
    /// are the fields' own, PPO's the columns of its `learner.csv`.
    pub const fn names(&self) -> [&'static str; 6] {
        match self.algorithm {
            algorithm::PPO => [
                "value_loss",
                "l_clip",
                "kl",
                "entropy",
                "v_mean",
                "behaviour_gap",
            ],
            _ => [
                "critic_loss",
                "actor_loss",
                "alpha_loss",
                "alpha",
                "q_mean",
                "log_pi_mean",
            ],
        }
    }

    /// The statistics under the algorithm's own names ([`Self::names`]), then
    /// `updates_per_s`: what every sink (the recording, the live view, TensorBoard) shows.
    pub fn named(&self) -> [(&'static str, f32); 7] {
        let n = self.names();
        [
            (n[0], self.critic_loss),
            (n[1], self.actor_loss),
            (n[2], self.alpha_loss),
            (n[3], self.alpha),
            (n[4], self.q_mean),
            (n[5], self.log_pi_mean),
            ("updates_per_s", self.updates_per_s),
        ]
    }

    /// The name of the algorithm's statistics message: `armrl.SacLearnerStats` or
    /// `armrl.PpoLearnerStats`.
    pub const fn message_name(&self) -> &'static str {
        match self.algorithm {
            algorithm::PPO => "armrl.PpoLearnerStats",
            _ => "armrl.SacLearnerStats",
        }
    }
}

/// Replay's state as the actors and the supervisor need it; history 1, newest wins.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend, Pod, Zeroable)]
#[type_name("armrl.v7.ReplayStatus")]
pub struct ReplayStatus {
    /// Steps currently stored.
    pub size: u64,
    /// Steps inserted since start.
    pub inserts_total: u64,
    /// Transitions sampled since start.
    pub samples_total: u64,
    /// Steps refused (non-finite values, bad shape) since start.
    pub rejected_total: u64,
    /// How many more inserts the rate limiter allows right now (may be ≤ 0: actors in
    /// simulation mode wait while it is).
    pub insert_credit: i64,
    /// Steps received from each actor id, stored or refused (refusals are counted in
    /// `rejected_total`).
    pub inserts_per_actor: [u64; MAX_ACTORS],
    /// Each actor id's acknowledgement: every step before this [`Step::seq`] is accounted
    /// for (stored, refused, dropped or lost) and survives a restart of replay. Actors trim
    /// the steps they keep by it.
    pub next_seq_per_actor: [u64; MAX_ACTORS],
    /// The [`Step::seq`] replay expects next from each actor id: every step before it has
    /// been received and counted by its rate limiter (durable or not yet). At least
    /// [`Self::next_seq_per_actor`]; what an actor's insert credit is reckoned from.
    pub received_seq_per_actor: [u64; MAX_ACTORS],
    /// Steps lost: gaps in an actor's [`Step::seq`] (steps a real-time actor dropped past
    /// its bound of kept steps, or steps a replay without its log, `durability: none`, had
    /// acknowledged before it died).
    pub lost_total: u64,
    /// Changes whenever a replay process starts (a restart): actors then know that steps
    /// they sent before are either accounted for or lost.
    pub epoch: u64,
}
const _: () = assert!(size_of::<ReplayStatus>() == 56 + 24 * MAX_ACTORS);

impl ReplayStatus {
    /// A zeroed status.
    pub const fn zeroed() -> Self {
        Self {
            size: 0,
            inserts_total: 0,
            samples_total: 0,
            rejected_total: 0,
            insert_credit: 0,
            inserts_per_actor: [0; MAX_ACTORS],
            next_seq_per_actor: [0; MAX_ACTORS],
            received_seq_per_actor: [0; MAX_ACTORS],
            lost_total: 0,
            epoch: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numbered(seq: u32) -> Step {
        let mut s = Step::zeroed();
        s.seq = seq;
        s.actor_id = 3;
        s
    }

    #[test]
    fn a_sample_carries_one_step_with_its_frame_or_a_batch_of_state_steps() {
        // One step: the payload is its frame.
        let one: Vec<_> = steps_of(&numbered(7), &[1, 2, 3]).unwrap().collect();
        assert_eq!(one.len(), 1);
        assert_eq!((one[0].0.seq, one[0].1), (7, &[1u8, 2, 3][..]));
        // A batch: the header, then the payload's steps (read unaligned), none flagged MORE.
        let mut head = numbered(10);
        head.flags = step_flags::MORE | step_flags::FIRST;
        let rest = [numbered(11), numbered(12)];
        let mut bytes = vec![0u8];
        bytes.extend_from_slice(bytemuck::cast_slice(&rest));
        let steps: Vec<_> = steps_of(&head, &bytes[1..]).unwrap().collect();
        let seqs: Vec<u32> = steps.iter().map(|(s, _)| s.seq).collect();
        assert_eq!(seqs, [10, 11, 12]);
        assert!(
            steps
                .iter()
                .all(|(s, f)| s.flags & step_flags::MORE == 0 && f.is_empty())
        );
        assert_eq!(steps[0].0.flags, step_flags::FIRST);
        // A batch that is not whole steps, or too long, is refused with its size.
        let e = steps_of(&head, &bytes[1..bytes.len() - 1]).err().unwrap();
        assert_eq!((e.actor_id, e.bytes), (3, bytes.len() - 2));
        assert!(steps_of(&head, &[]).is_err());
        let long = vec![0u8; MAX_STEPS_PER_SAMPLE * size_of::<Step>()];
        assert!(steps_of(&head, &long).is_err());
    }

    #[test]
    fn a_waiting_steps_publisher_is_asked_again_until_it_gives_up() {
        use iceoryx2::port::{BackpressureAction, BackpressureInfo};
        use iceoryx2::prelude::BackpressureStrategy;
        use std::time::Duration;
        let info = |ms| BackpressureInfo {
            service_id: 0,
            sender_port_id: 0,
            receiver_port_id: 0,
            retries: 1,
            elapsed_time: Duration::from_millis(ms),
        };
        let wait = ipc::give_up_after(
            BackpressureStrategy::RetryUntilDelivered,
            Duration::from_secs(5),
        );
        // `Retry`, not `FollowBackpressureyStrategy`: iceoryx2 asks again only after `Retry`.
        assert_eq!(wait(&info(0)), BackpressureAction::Retry);
        assert_eq!(wait(&info(4999)), BackpressureAction::Retry);
        assert_eq!(wait(&info(5000)), BackpressureAction::DiscardData);
        let never = ipc::give_up_after(BackpressureStrategy::DiscardData, Duration::from_secs(5));
        assert_eq!(never(&info(0)), BackpressureAction::DiscardData);
    }

    #[test]
    fn a_batch_is_due_when_full_or_when_its_oldest_step_waited() {
        let mut b = ipc::StepBatch::default();
        for i in 0..MAX_STEPS_PER_SAMPLE as u32 - 1 {
            assert!(!b.push(numbered(i)), "step {i}");
        }
        assert!(b.push(numbered(99)), "full");
        let mut b = ipc::StepBatch::default();
        assert!(!b.push(numbered(0)));
        std::thread::sleep(ipc::StepBatch::MAX_DELAY);
        assert!(b.push(numbered(1)), "its oldest step waited");
        assert_eq!(b.len(), 2);
    }

    #[test]
    fn service_names_are_scoped_by_run() {
        assert_eq!(service_name("r1", Topic::Steps), "armrl/r1/steps");
        assert_ne!(
            service_name("r1", Topic::Weights),
            service_name("r2", Topic::Weights)
        );
    }

    #[test]
    fn type_names_carry_the_protocol_version() {
        use iceoryx2::prelude::ZeroCopySend;
        let v = format!(".v{PROTOCOL_VERSION}.");
        // SAFETY: `type_name` only returns the literal given to the derive.
        let names = unsafe {
            [
                <Step as ZeroCopySend>::type_name(),
                <SampleRequest as ZeroCopySend>::type_name(),
                <BatchHeader as ZeroCopySend>::type_name(),
                <WeightsHeader as ZeroCopySend>::type_name(),
                <EpisodeStats as ZeroCopySend>::type_name(),
                <LearnerStats as ZeroCopySend>::type_name(),
                <ReplayStatus as ZeroCopySend>::type_name(),
                <FrameHeader as ZeroCopySend>::type_name(),
                <Heartbeat as ZeroCopySend>::type_name(),
            ]
        };
        for name in names {
            assert!(name.contains(&v), "{name} lacks {v}");
        }
    }

    #[test]
    fn batch_layout_ranges_tile_the_payload() {
        let l = BatchLayout::state(4, 3, 2);
        let r = l.ranges();
        assert_eq!(r[0].start, 0);
        for w in r.windows(2) {
            assert_eq!(w[0].end, w[1].start);
        }
        assert_eq!(r[4].end, l.len());
        assert_eq!(l.len(), 4 * (3 + 2 + 1 + 1 + 3));
        // Frames follow the state part, as bytes rounded up to whole f32s.
        let f = BatchLayout {
            frame_bytes: 5,
            frame_stack: 3,
            ..l
        };
        assert_eq!(f.frames_block_bytes(), 4 * 3 * 5);
        assert_eq!(f.len(), l.len() + (2 * 60usize).div_ceil(4));
        let mut payload = vec![0.0f32; f.len()];
        assert!(
            bytemuck::cast_slice_mut::<f32, u8>(&mut payload[f.state_len()..]).len()
                >= 2 * f.frames_block_bytes()
        );
    }

    #[test]
    fn the_uniform_tables_statistics_follow_the_state_blocks() {
        let l = BatchLayout::uniform(4, 3, 2);
        let [mean, std] = l.obs_stats_ranges();
        assert_eq!(mean.start, l.ranges()[4].end);
        assert_eq!((mean.len(), mean.end, std.len()), (3, std.start, 3));
        assert_eq!(std.end, l.state_len());
        assert_eq!(l.len(), BatchLayout::state(4, 3, 2).len() + 6);
        // The header says so, and a layout without them has empty ranges.
        let h = BatchHeader {
            batch_size: 4,
            obs_dim: 3,
            action_dim: 2,
            frame_stack: 1,
            obs_stats: 1,
            ..Default::default()
        };
        assert_eq!(BatchLayout::of(&h), l);
        assert!(BatchLayout::state(4, 3, 2).obs_stats_ranges()[1].is_empty());
    }

    #[test]
    fn a_frames_sample_carries_one_instant_with_its_image_or_several_without() {
        let h = |t: u32, scene: u32| FrameHeader {
            episode_id: 2,
            actor_id: 1,
            t,
            scene_bytes: scene,
            ..Default::default()
        };
        // One instant: the header and the whole payload.
        let one = FrameHeader {
            image_width: 2,
            image_height: 1,
            ..h(0, 3)
        };
        let got: Vec<_> = frames_of(&one, b"abc123456").unwrap().collect();
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].0.t, got[0].1), (0, &b"abc123456"[..]));
        // Several: the header's scene, then header and scene of each after it.
        let mut head = h(5, 2);
        head.flags = step_flags::MORE | step_flags::LAST;
        let mut payload = b"ab".to_vec();
        payload.extend_from_slice(bytemuck::bytes_of(&h(6, 3)));
        payload.extend_from_slice(b"cde");
        payload.extend_from_slice(bytemuck::bytes_of(&h(7, 0)));
        let got: Vec<_> = frames_of(&head, &payload)
            .unwrap()
            .map(|(h, s)| (h.t, h.flags, s.to_vec()))
            .collect();
        assert_eq!(
            got,
            [
                (5, step_flags::LAST, b"ab".to_vec()),
                (6, 0, b"cde".to_vec()),
                (7, 0, Vec::new())
            ]
        );
        // A payload cut short, an image in a batch, a scene past its end: refused whole.
        for cut in [payload.len() - 1, payload.len() - 10, 1] {
            let err = frames_of(&head, &payload[..cut]).err();
            assert_eq!(
                err,
                Some(BadFrames {
                    actor_id: 1,
                    bytes: cut
                }),
                "cut at {cut}"
            );
        }
        let mut imaged = payload.clone();
        let mut with_image = h(6, 3);
        with_image.image_width = 1;
        with_image.image_height = 1;
        imaged[2..2 + size_of::<FrameHeader>()].copy_from_slice(bytemuck::bytes_of(&with_image));
        assert!(frames_of(&head, &imaged).is_err());
        assert!(
            frames_of(&h(0, 99), b"").is_ok(),
            "one instant is checked by its reader"
        );
        let mut too_far = head;
        too_far.scene_bytes = 1000;
        assert!(frames_of(&too_far, &payload).is_err());
    }
}
