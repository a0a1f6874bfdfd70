//! The actor loop: step the environment, publish every step to replay, publish episode
//! statistics, and pick up the newest policy weights without ever blocking the control loop.
//!
//! In `simulation` mode the actor runs as fast as it can but waits while replay's rate
//! limiter has no insert credit (so the learner keeps its samples-per-insert ratio) and
//! while replay's buffer for it is full (nothing is dropped). In `realtime` mode it keeps the
//! control period, never waits for replay, and counts the steps replay could not take.

use crate::env::pusher::{Pusher, PusherConfig, PusherError, mix_seed};
use crate::env::reacher::{Reacher, ReacherConfig, ReacherError};
use crate::env::scene::{Record, step_stats};
use crate::env::{Env, StepType};
use armrl_learner::network::PolicyInference;
use armrl_learner::ppo::GaussianPolicy;
use armrl_proto::ipc::{self, IpcError};
use armrl_proto::{
    Algorithm, EpisodeStats, FrameHeader, MAX_ACTION_DIM, MAX_OBS_DIM, ReplayStatus, RunContext,
    Step, role_kind, step_flags,
};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::{AllocationStrategy, BackpressureStrategy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The policy an actor acts with: SAC's tanh-squashed Gaussian (an MLP to μ and log σ,
/// behind the image encoder of visual tasks), or PPO's Gaussian with free log σ.
enum Acting {
    Sac(PolicyInference),
    Ppo(GaussianPolicy),
}

impl Acting {
    fn layout_hash(&self) -> u64 {
        match self {
            Acting::Sac(p) => p.layout_hash(),
            Acting::Ppo(p) => p.layout_hash(),
        }
    }

    fn param_count(&self) -> usize {
        match self {
            Acting::Sac(p) => p.param_count(),
            Acting::Ppo(p) => p.param_count(),
        }
    }

    fn load_flat(&mut self, flat: &[f32]) -> Result<(), armrl_learner::params::ParamsError> {
        match self {
            Acting::Sac(p) => p.load_flat(flat),
            Acting::Ppo(p) => p.load_flat(flat),
        }
    }
}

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
}

impl Default for Config {
    fn default() -> Self {
        Self {
            count: 2,
            mode: Mode::Simulation,
            learning_starts: 5000,
            replay_timeout_s: 30.0,
        }
    }
}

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
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            every_episodes: 10,
            actors: 1,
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
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            task: Task::Pusher,
            pusher: PusherConfig::default(),
            reacher: ReacherConfig::default(),
        }
    }
}

/// Builds the configured environment.
pub fn make_env(cfg: &EnvConfig) -> Result<Box<dyn Env>, EnvError> {
    match cfg.task {
        Task::Pusher => Ok(Box::new(Pusher::new(&cfg.pusher)?)),
        Task::Reacher => Ok(Box::new(Reacher::new(&cfg.reacher)?)),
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
    Network(#[from] armrl_learner::network::ShapeError),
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
    /// Time spent waiting for the rate limiter, seconds.
    pub rate_limited_s: f64,
    /// Mean return of finished episodes.
    pub mean_return: f64,
    /// Episodes recorded in full (sent to the recorder).
    pub episodes_recorded: u64,
    /// Recorded instants sent to the recorder.
    pub frames_sent: u64,
    /// Recorded instants the recorder could not take (not running, or its buffer full).
    pub frames_dropped: u64,
}

/// The last K frames of an episode, oldest first, as the policy reads them — the same
/// stack replay gathers for the step (an episode's first frame repeated until K exist).
#[derive(Debug)]
pub struct FrameStack {
    bytes: Vec<u8>,
    frame: usize,
}

impl FrameStack {
    /// Room for `k` frames of `frame_bytes` (0: a task without frames).
    pub fn new(frame_bytes: usize, k: usize) -> Self {
        Self {
            bytes: vec![0; frame_bytes * k],
            frame: frame_bytes,
        }
    }

    /// The stack `shape`'s policy reads: empty unless it has an image encoder (a state
    /// policy of a task that renders anyway ignores the frames).
    pub fn for_policy(shape: &armrl_learner::network::PolicyShape) -> Self {
        let frame = if shape.conv.is_some() {
            shape.frame.bytes()
        } else {
            0
        };
        Self::new(frame, shape.frame_stack)
    }

    /// Starts an episode: every slot holds its first frame.
    pub fn reset(&mut self, first: &[u8]) {
        if self.frame > 0 {
            for slot in self.bytes.chunks_exact_mut(self.frame) {
                slot.copy_from_slice(first);
            }
        }
    }

    /// The newest frame in, the oldest out.
    pub fn push(&mut self, frame: &[u8]) {
        let n = self.bytes.len();
        if self.frame > 0 {
            self.bytes.copy_within(self.frame.., 0);
            self.bytes[n - self.frame..].copy_from_slice(frame);
        }
    }

    /// The stack, oldest frame first.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes
    }
}

/// Which of an actor's steps replay has accounted for, across replay restarts.
///
/// Replay's status says, per actor id, the step counter it expects next. A restarted replay
/// (a new epoch) starts from its snapshot and never sees the steps sent to the process that
/// died: they are lost, and will never be acknowledged. So, once an actor sees a new epoch,
/// every step it sent before counts as settled (lost, or on its way to the new process).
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

    /// Steps of `actor_id` settled by `status`, with `steps_sent` sent so far.
    fn settled(&mut self, status: &ReplayStatus, actor_id: u32, steps_sent: u64) -> u64 {
        if status.epoch != self.epoch {
            self.epoch = status.epoch;
            self.base = steps_sent;
        }
        status.next_seq_per_actor[actor_id as usize].max(self.base)
    }
}

fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    // Box–Muller; u1 in (0, 1] keeps the log finite.
    let u1: f32 = 1.0 - rng.random::<f32>();
    let u2: f32 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Sends the instant of `env` to the recorder: the header, then the scene and statistics as
/// JSON, then the camera image.
fn send_frame(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Ipc, [u8], FrameHeader>,
    env: &dyn Env,
    mut header: FrameHeader,
    reward: f32,
    buffer: &mut Vec<u8>,
    summary: &mut ActorSummary,
) -> Result<(), String> {
    let record = Record {
        scene: env.scene(),
        stats: step_stats(env, header.episode_id, header.t, reward),
    };
    buffer.clear();
    serde_json::to_writer(&mut *buffer, &record).map_err(|e| e.to_string())?;
    header.scene_bytes = buffer.len() as u32;
    if let Some((rgb, w, h)) = env.camera() {
        header.image_width = w;
        header.image_height = h;
        buffer.extend_from_slice(rgb);
    }
    let mut sample = publisher
        .loan_slice_uninit(buffer.len())
        .map_err(|e| format!("{e:?}"))?;
    *sample.user_header_mut() = header;
    let delivered = sample
        .write_from_slice(buffer)
        .send()
        .map_err(|e| format!("{e:?}"))?;
    summary.frames_sent += 1;
    if delivered == 0 {
        summary.frames_dropped += 1;
    }
    Ok(())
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
    let port = |what: &'static str| {
        move |e: &dyn std::fmt::Debug| ActorError::Port {
            actor_id,
            what,
            reason: format!("{e:?}"),
        }
    };
    let mut env = make_env(env_config)?;
    let spec = env.spec();
    if spec.obs_dim > MAX_OBS_DIM || spec.action_dim > MAX_ACTION_DIM {
        return Err(ActorError::Shape {
            obs_dim: spec.obs_dim,
            action_dim: spec.action_dim,
        });
    }
    let shape = armrl_learner::network::PolicyShape::of_run(ctx)?;
    let mut policy = match ctx.algorithm {
        Algorithm::Sac => Acting::Sac(PolicyInference::new(&shape)?),
        Algorithm::Ppo => Acting::Ppo(GaussianPolicy::new(
            spec.obs_dim,
            &ctx.policy_hidden,
            spec.action_dim,
        )),
    };
    let mut frames = FrameStack::for_policy(&shape);

    let node = ipc::node(&format!("armrl-actor-{actor_id}-{}", ctx.run_id))?;
    let steps_svc = ipc::steps_service(&node, &ctx.run_id, &ctx.shape)?;
    let episodes_svc = ipc::episodes_service(&node, &ctx.run_id, &ctx.shape)?;
    let status_svc = ipc::replay_status_service(&node, &ctx.run_id, &ctx.shape)?;
    let weights_svc = ipc::weights_service(&node, &ctx.run_id, &ctx.shape)?;
    let backpressure = match config.mode {
        Mode::Simulation => BackpressureStrategy::RetryUntilDelivered,
        Mode::Realtime => BackpressureStrategy::DiscardData,
    };
    let frame_bytes = spec.frame.bytes();
    // A replay that takes nothing for this long is gone (it died and is being restarted):
    // the step is discarded (replay counts it lost) rather than the actor blocked for good.
    let give_up = Duration::from_secs(5);
    let steps_pub = steps_svc
        .publisher_builder()
        .backpressure_strategy(backpressure)
        .set_backpressure_handler(move |info: &BackpressureInfo| {
            if info.elapsed_time > give_up {
                BackpressureAction::DiscardData
            } else {
                BackpressureAction::FollowBackpressureyStrategy
            }
        })
        .initial_max_slice_len(frame_bytes.max(1))
        .create()
        .map_err(|e| IpcError::port("publisher", "steps", e))?;
    let episodes_pub = episodes_svc
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| IpcError::port("publisher", "episodes", e))?;
    let status_sub = status_svc
        .subscriber_builder()
        .create()
        .map_err(|e| IpcError::port("subscriber", "replay-status", e))?;
    let weights_sub = weights_svc
        .subscriber_builder()
        .create()
        .map_err(|e| IpcError::port("subscriber", "weights", e))?;
    // Only actors that record have a frames publisher (and its shared memory). It never
    // waits: a recorder that falls behind loses frames, counted, never training time.
    let frames_pub = if record.records(actor_id) {
        let image = env.camera().map_or(0, |(rgb, _, _)| rgb.len());
        Some(
            ipc::frames_service(&node, &ctx.run_id, &ctx.shape)?
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .initial_max_slice_len(image + (64 << 10))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
                .map_err(|e| IpcError::port("publisher", "frames", e))?,
        )
    } else {
        None
    };
    let mut frame_buffer = Vec::new();
    let dt_ns = (f64::from(env.control_dt_s()) * 1e9) as u64;

    // Replay must be listening before the first step: iceoryx2 delivers nothing to a
    // subscriber that connects later. Replay creates its step subscriber before it
    // publishes any status, so a status proves the subscriber exists.
    let mut heart = ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::ACTOR, actor_id)?;
    let timeout = Duration::from_secs_f64(config.replay_timeout_s);
    let t0 = Instant::now();
    let mut status = loop {
        heart.beat();
        if let Some(s) = status_sub
            .receive()
            .map_err(|e| port("receive status")(&e))?
        {
            break *s;
        }
        if shutdown.load(Ordering::Relaxed) {
            return Ok(ActorSummary {
                actor_id,
                ..Default::default()
            });
        }
        if t0.elapsed() > timeout {
            return Err(ActorError::ReplayTimeout {
                actor_id,
                what: "replay did not start".into(),
                timeout_s: config.replay_timeout_s,
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    steps_pub
        .update_connections()
        .map_err(|e| port("connect steps")(&e))?;

    // A restarted actor draws other actions; its episodes (new ids) get other seeds.
    let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(
        seed ^ 0xac70_0000 ^ (u64::from(incarnation.number) << 48),
    ));
    let random_budget = config
        .learning_starts
        .div_ceil(ctx.shape.n_actors.max(1) as u64);
    // Counts go on from the predecessors': the budget, the random steps, and the steps
    // replay has taken from this actor id (so the insert credit and the final
    // acknowledgement stay right after a restart).
    let mut summary = ActorSummary {
        actor_id,
        env_steps: incarnation.env_steps_done,
        steps_sent: status.next_seq_per_actor[actor_id as usize],
        ..Default::default()
    };
    let mut acks = Acks::new(&status);
    let mut weights_version = 0u64;
    let (mut mean, mut log_std) = (vec![0.0; spec.action_dim], vec![0.0; spec.action_dim]);
    let mut action = vec![0.0f32; spec.action_dim];
    let mut clipped = vec![0.0f32; spec.action_dim];
    // Inserts this actor may still make on the newest status's credit.
    let mut credit = status.insert_credit;
    let mut episode_id = incarnation.first_episode;
    let mut returns_sum = 0.0f64;
    let period = Duration::from_secs_f64(f64::from(env.control_dt_s()));
    let mut next_tick = Instant::now();

    // One message per step: the step as header, its frame (if any) as payload, written
    // straight into shared memory.
    let publish =
        |step: &Step, frame: &[u8], summary: &mut ActorSummary| -> Result<(), ActorError> {
            let mut sample = steps_pub
                .loan_slice_uninit(frame.len())
                .map_err(|e| port("loan step")(&e))?;
            *sample.user_header_mut() = Step {
                seq: summary.steps_sent as u32,
                ..*step
            };
            let n = sample
                .write_from_slice(frame)
                .send()
                .map_err(|e| port("publish step")(&e))?;
            summary.steps_sent += 1;
            if n == 0 {
                summary.steps_dropped += 1;
            }
            Ok(())
        };

    'episodes: while summary.env_steps < env_steps_budget && !shutdown.load(Ordering::Relaxed) {
        let episode_seed = mix_seed(seed.wrapping_add(episode_id.wrapping_mul(0x9e37_79b9)));
        let ts = env.reset(episode_seed);
        let mut step = Step::zeroed();
        step.actor_id = actor_id;
        step.episode_id = episode_id;
        step.obs_dim = spec.obs_dim as u16;
        step.action_dim = spec.action_dim as u16;
        step.flags = step_flags::FIRST;
        step.discount = ts.discount;
        step.observation[..spec.obs_dim].copy_from_slice(ts.observation);
        let mut obs = ts.observation.to_vec();
        check_frame(env.image(), frame_bytes)?;
        publish(&step, env.image().unwrap_or(&[]), &mut summary)?;
        frames.reset(env.image().unwrap_or(&[]));
        credit -= 1;
        let recorder = frames_pub
            .as_ref()
            .filter(|_| record.records_episode(actor_id, episode_id));
        let frame_header = move |t: u32, flags: u32| FrameHeader {
            episode_id,
            sim_time_ns: u64::from(t) * dt_ns,
            actor_id,
            t,
            flags,
            ..Default::default()
        };
        if let Some(p) = recorder {
            send_frame(
                p,
                env.as_ref(),
                frame_header(0, step_flags::FIRST),
                0.0,
                &mut frame_buffer,
                &mut summary,
            )
            .map_err(|e| port("publish frame")(&e))?;
            summary.episodes_recorded += 1;
        }
        let (mut ep_return, mut ep_len, mut random_steps) = (0.0f64, 0u32, 0u32);
        let (mut cycle_sum, mut cycle_max) = (0.0f64, 0.0f64);
        let mut ep_version = 0u64;

        loop {
            heart.beat();
            if shutdown.load(Ordering::Relaxed) || summary.env_steps >= env_steps_budget {
                break 'episodes;
            }
            // Newest weights and status; never blocks.
            while let Some(w) = weights_sub
                .receive()
                .map_err(|e| port("receive weights")(&e))?
            {
                let h = *w.user_header();
                if h.layout_hash != policy.layout_hash()
                    || w.payload().len() != policy.param_count()
                {
                    summary.weights_refused += 1;
                    continue;
                }
                if h.version > weights_version && policy.load_flat(w.payload()).is_ok() {
                    weights_version = h.version;
                    summary.weights_loaded += 1;
                }
            }
            // The newest status, with the credit left after this actor's steps that replay
            // had not yet counted when it published.
            let refresh = |status: &mut ReplayStatus,
                           credit: &mut i64,
                           acks: &mut Acks,
                           steps_sent: u64|
             -> Result<(), ActorError> {
                while let Some(s) = status_sub
                    .receive()
                    .map_err(|e| port("receive status")(&e))?
                {
                    *status = *s;
                    let unacked =
                        steps_sent.saturating_sub(acks.settled(status, actor_id, steps_sent));
                    *credit = status.insert_credit - unacked as i64;
                }
                Ok(())
            };
            refresh(&mut status, &mut credit, &mut acks, summary.steps_sent)?;
            if config.mode == Mode::Simulation && credit <= 0 {
                let wait = Instant::now();
                while credit <= 0 && !shutdown.load(Ordering::Relaxed) {
                    heart.beat();
                    std::thread::sleep(Duration::from_micros(200));
                    refresh(&mut status, &mut credit, &mut acks, summary.steps_sent)?;
                }
                summary.rate_limited_s += wait.elapsed().as_secs_f64();
                continue;
            }

            // PPO acts with its policy only (each step carries the policy's log-probability):
            // it waits for the learner's first weights rather than act at random.
            if weights_version == 0 && matches!(policy, Acting::Ppo(_)) {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
            let cycle = Instant::now();
            let use_policy = weights_version > 0 && summary.env_steps >= random_budget;
            // What the environment gets: SAC's squashed sample, PPO's sample clipped.
            let mut clip = false;
            step.log_prob = 0.0;
            if use_policy {
                match &mut policy {
                    Acting::Sac(p) => {
                        p.distribution(&obs, frames.as_slice(), &mut mean, &mut log_std);
                        for ((a, m), s) in action.iter_mut().zip(&mean).zip(&log_std) {
                            *a = (m + s.exp() * gaussian(&mut rng)).tanh();
                        }
                    }
                    Acting::Ppo(p) => {
                        p.distribution(&obs, &mut mean, &mut log_std);
                        for ((a, m), s) in action.iter_mut().zip(&mean).zip(&log_std) {
                            *a = m + s.exp() * gaussian(&mut rng);
                        }
                        step.log_prob = armrl_learner::ppo::log_prob(&action, &mean, &log_std);
                        clip = true;
                    }
                }
                summary.policy_steps += 1;
                summary.max_weights_version_used =
                    summary.max_weights_version_used.max(weights_version);
                ep_version = ep_version.max(weights_version);
            } else {
                for a in action.iter_mut() {
                    *a = rng.random_range(-1.0..=1.0);
                }
                random_steps += 1;
            }
            let env_action = if clip {
                for (c, a) in clipped.iter_mut().zip(&action) {
                    *c = a.clamp(-1.0, 1.0);
                }
                &clipped
            } else {
                &action
            };
            let ts = env.step(env_action);
            summary.env_steps += 1;
            ep_len += 1;
            ep_return += f64::from(ts.reward);
            let last = ts.step_type == StepType::Last;

            step.t = ep_len;
            step.flags = if last { step_flags::LAST } else { 0 }
                | if use_policy {
                    0
                } else {
                    step_flags::RANDOM_ACTION
                };
            step.weights_version = if use_policy {
                weights_version as u32
            } else {
                0
            };
            step.reward = ts.reward;
            step.discount = ts.discount;
            step.action[..spec.action_dim].copy_from_slice(&action);
            step.observation[..spec.obs_dim].copy_from_slice(ts.observation);
            obs.copy_from_slice(ts.observation);
            publish(&step, env.image().unwrap_or(&[]), &mut summary)?;
            frames.push(env.image().unwrap_or(&[]));
            credit -= 1;
            if let Some(p) = recorder {
                send_frame(
                    p,
                    env.as_ref(),
                    frame_header(ep_len, step.flags),
                    step.reward,
                    &mut frame_buffer,
                    &mut summary,
                )
                .map_err(|e| port("publish frame")(&e))?;
            }

            let dt = cycle.elapsed().as_secs_f64() * 1e6;
            cycle_sum += dt;
            cycle_max = cycle_max.max(dt);
            if config.mode == Mode::Realtime {
                next_tick += period;
                let now = Instant::now();
                if next_tick > now {
                    std::thread::sleep(next_tick - now);
                } else {
                    next_tick = now;
                }
            }

            if last {
                let stats = EpisodeStats {
                    episode_id,
                    actor_steps_total: summary.env_steps,
                    actor_id,
                    length: ep_len,
                    episode_return: ep_return as f32,
                    final_distance_m: env.metrics().object_goal_distance_m,
                    weights_version: ep_version as u32,
                    random_steps,
                    cycle_time_mean_us: (cycle_sum / f64::from(ep_len.max(1))) as f32,
                    cycle_time_max_us: cycle_max as f32,
                    box_exits: env.metrics().box_exits,
                    joint_limit_steps: env.metrics().joint_limit_steps,
                };
                episodes_pub
                    .send_copy(stats)
                    .map_err(|e| port("publish episode")(&e))?;
                summary.episodes += 1;
                returns_sum += ep_return;
                episode_id += 1;
                break;
            }
        }
    }
    if summary.episodes > 0 {
        summary.mean_return = returns_sum / summary.episodes as f64;
    }

    // Nothing lost: wait until replay has accounted for every step sent (or the actor
    // knows it dropped them).
    let t0 = Instant::now();
    let expected = summary.steps_sent - summary.steps_dropped;
    loop {
        heart.beat();
        while let Some(s) = status_sub
            .receive()
            .map_err(|e| port("receive status")(&e))?
        {
            status = *s;
        }
        summary.steps_acknowledged = status.next_seq_per_actor[actor_id as usize];
        if acks.settled(&status, actor_id, summary.steps_sent) >= expected {
            break;
        }
        if t0.elapsed() > timeout {
            return Err(ActorError::ReplayTimeout {
                actor_id,
                what: format!(
                    "replay acknowledged {} of {} steps",
                    summary.steps_acknowledged, expected
                ),
                timeout_s: config.replay_timeout_s,
            });
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn after_a_replay_restart_steps_sent_before_it_count_as_settled() {
        let mut status = ReplayStatus::zeroed();
        status.epoch = 7;
        let mut acks = Acks::new(&status);
        status.next_seq_per_actor[2] = 40;
        assert_eq!(acks.settled(&status, 2, 50), 40);
        // A new replay process, restored from a snapshot that had 30 of this actor's steps:
        // the 20 sent since are lost or on their way, never waited for.
        status.epoch = 8;
        status.next_seq_per_actor[2] = 30;
        assert_eq!(acks.settled(&status, 2, 50), 50);
        // Later steps are acknowledged by the new process as usual.
        status.next_seq_per_actor[2] = 58;
        assert_eq!(acks.settled(&status, 2, 60), 58);
    }

    #[test]
    fn the_frame_stack_repeats_the_first_frame_then_slides_oldest_first() {
        let mut s = FrameStack::new(2, 3);
        s.reset(&[1, 1]);
        assert_eq!(s.as_slice(), [1, 1, 1, 1, 1, 1]);
        s.push(&[2, 2]);
        assert_eq!(s.as_slice(), [1, 1, 1, 1, 2, 2]);
        s.push(&[3, 3]);
        s.push(&[4, 4]);
        assert_eq!(s.as_slice(), [2, 2, 3, 3, 4, 4]);
        // Without frames it holds nothing.
        let mut none = FrameStack::new(0, 3);
        none.reset(&[]);
        none.push(&[]);
        assert!(none.as_slice().is_empty());
    }
}
