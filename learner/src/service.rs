//! The learner process loop: sample requests in flight, one SAC update per batch, weights
//! and statistics out, checkpoints on disk.

use crate::Config;
use crate::network::{PolicyShape, ShapeError};
use crate::normalise::{self, ObsNorm, Running};
use crate::params::{self, ParamsError};
use crate::sac::{Batch, Sac, UpdateInfo};
use armrl_policy::checkpoint::{POLICY_AVERAGE, acting_on_raw, checkpoint_path_of, checkpoints};
use armrl_proto::ipc::{self, IpcError, MAX_SAMPLE_REQUESTS_IN_FLIGHT};
use armrl_proto::{
    BatchLayout, LearnerStats, PROTOCOL_VERSION, RunContext, SampleRequest, WeightsHeader,
    role_kind,
};
use iceoryx2::port::update_connections::UpdateConnections;
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why the learner stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// Shared-memory setup failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A port operation failed while running.
    #[error("learner: {what} failed: {reason}")]
    Port {
        /// The operation.
        what: &'static str,
        /// iceoryx2's error.
        reason: String,
    },
    /// Replay sent a batch of another shape.
    #[error("learner: replay sent a batch of {got:?}, expected {expected:?}")]
    BatchShape {
        /// What arrived.
        got: BatchLayout,
        /// What the run's shapes say.
        expected: BatchLayout,
    },
    /// A loss became NaN or infinite.
    #[error(
        "learner: update {update} produced a non-finite loss ({info:?}); lower the learning rates or check the rewards"
    )]
    Diverged {
        /// Update index.
        update: u64,
        /// The update's scalars.
        info: UpdateInfo,
    },
    /// A PPO loss became NaN or infinite.
    #[error(
        "learner: PPO step {update} produced a non-finite loss ({info:?}); lower learner.ppo.lr or check the rewards"
    )]
    PpoDiverged {
        /// Minibatch step index.
        update: u64,
        /// The step's loss terms.
        info: crate::ppo::PpoInfo,
    },
    /// The acting network to publish holds a NaN or an infinity: the learner diverged.
    #[error(
        "learner: weights v{version} hold a non-finite value (parameter {index} is {value}); not published — lower the learning rate"
    )]
    NonFiniteWeights {
        /// The version that would have been published.
        version: u64,
        /// The first non-finite parameter, in the weights message's order.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// The run's networks cannot be built.
    #[error("learner: {0}")]
    Shape(#[from] ShapeError),
    /// A checkpoint could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] ParamsError),
    /// The checkpoint directory could not be created.
    #[error("cannot create checkpoint directory {path}: {reason}")]
    Io {
        /// Directory.
        path: String,
        /// OS error.
        reason: String,
    },
}

pub(crate) fn port_err(what: &'static str, e: impl std::fmt::Debug) -> LearnerError {
    LearnerError::Port {
        what,
        reason: format!("{e:?}"),
    }
}

/// What the learner did, written to the run directory at the end.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LearnerSummary {
    /// Updates (SAC's updates, PPO's minibatch steps).
    pub updates: u64,
    /// Transitions sampled.
    pub samples_total: u64,
    /// Newest published weights version.
    pub weights_version: u64,
    /// Mean updates per second from the first update to the last.
    pub updates_per_s: f64,
    /// The newest checkpoint written (the one resumed from if none could be written).
    pub checkpoint: Option<PathBuf>,
    /// Checkpoints that could not be written (a full disk): each left the previous ones
    /// intact and training went on.
    pub checkpoint_failures: u64,
    /// Why the last of them failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint_error: Option<String>,
    /// Scalars of the last update.
    pub critic_loss: f32,
    /// See `critic_loss`.
    pub actor_loss: f32,
    /// α at the end.
    pub alpha: f32,
    /// Seconds spent waiting for a batch from replay.
    pub waiting_s: f64,
    /// PPO with a `target_kl`: the batches whose epochs stopped early on the KL.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub early_stops: Option<u64>,
}

/// The path of the SAC checkpoint written after `updates` updates.
pub fn checkpoint_path(run_dir: &Path, updates: u64) -> PathBuf {
    checkpoint_path_of(run_dir, "sac", updates)
}

/// The learner's checkpoints as they are written: a checkpoint that cannot be written (a
/// full disk) is reported in the log and to the supervisor (the heartbeat's count), leaves
/// the previous ones intact, and training goes on.
#[derive(Debug, Default)]
pub(crate) struct Checkpoints {
    /// The newest checkpoint written.
    pub newest: Option<PathBuf>,
    /// Writes that failed.
    pub failures: u64,
    /// Why the last failed.
    pub error: Option<String>,
}

impl Checkpoints {
    /// Starting from `resumed` (the checkpoint a restarted or resumed learner loaded).
    pub fn new(resumed: Option<&Path>) -> Self {
        Self {
            newest: resumed.map(Path::to_path_buf),
            ..Self::default()
        }
    }

    /// Accounts for one write.
    pub fn record(&mut self, written: Result<PathBuf, LearnerError>, heart: &mut ipc::Heart) {
        match written {
            Ok(path) => self.newest = Some(path),
            Err(e) => {
                self.failures += 1;
                heart.write_failed();
                armrl_proto::log_line!(
                    "armrl learner: {e}; training goes on (newest checkpoint: {}; {} failed so far)",
                    self.newest
                        .as_ref()
                        .map_or("none".into(), |p| p.display().to_string()),
                    self.failures
                );
                self.error = Some(e.to_string());
            }
        }
    }
}

fn write_checkpoint(
    run_dir: &Path,
    tensors: &crate::sac::Tensors,
    config: &Config,
    ctx: &RunContext,
    updates: u64,
    weights_version: u64,
    samples_total: u64,
) -> Result<PathBuf, LearnerError> {
    let hidden = config
        .hidden
        .iter()
        .map(|h| h.to_string())
        .collect::<Vec<_>>()
        .join(",");
    write_checkpoint_as(
        run_dir,
        "armrl-sac",
        tensors,
        config,
        ctx,
        (updates, weights_version, samples_total),
        [("hidden".to_string(), hidden)].into(),
    )
}

/// Writes a checkpoint of format `format` (`armrl-sac`, `armrl-ppo`) with the counts
/// (updates, weights version, samples) and the run's shapes in its metadata, beside
/// `extra`; keeps the newest `keep_checkpoints`.
pub(crate) fn write_checkpoint_as(
    run_dir: &Path,
    format: &str,
    tensors: &crate::sac::Tensors,
    config: &Config,
    ctx: &RunContext,
    (updates, weights_version, samples_total): (u64, u64, u64),
    extra: HashMap<String, String>,
) -> Result<PathBuf, LearnerError> {
    let keep = config.keep_checkpoints;
    let dir = run_dir.join("checkpoints");
    std::fs::create_dir_all(&dir).map_err(|e| LearnerError::Io {
        path: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    // Groups: the policy MLP as `actor` (the layout of state-only runs since protocol v1),
    // the encoders beside it, and everything else training needs to go on.
    let meta: HashMap<String, String> = [
        ("format", format.to_string()),
        ("protocol_version", PROTOCOL_VERSION.to_string()),
        ("updates", updates.to_string()),
        ("weights_version", weights_version.to_string()),
        ("samples_total", samples_total.to_string()),
        ("obs_dim", ctx.spec.obs_dim.to_string()),
        ("action_dim", ctx.spec.action_dim.to_string()),
        (
            "encoder",
            match PolicyShape::of_run(ctx).ok().and_then(|s| s.conv) {
                Some(c) => format!(
                    "channels={},kernel={},strides={},shared={},frame={}x{}x{},frame_stack={}",
                    c.channels,
                    c.kernel,
                    c.strides
                        .iter()
                        .map(|s| s.to_string())
                        .collect::<Vec<_>>()
                        .join(":"),
                    config.encoder.shared,
                    ctx.spec.frame.width,
                    ctx.spec.frame.height,
                    ctx.spec.frame.channels,
                    ctx.frame_stack
                ),
                None => "none".into(),
            },
        ),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .chain(extra)
    .collect();
    let algorithm = format.trim_start_matches("armrl-");
    let path = checkpoint_path_of(run_dir, algorithm, updates);
    params::write_safetensors(&path, tensors, meta)?;

    // Keep the newest `keep`.
    let files = checkpoints(run_dir);
    let n = files.len();
    for old in files.into_iter().take(n.saturating_sub(keep.max(1))) {
        let _ = std::fs::remove_file(old);
    }
    Ok(path)
}

/// Everything a checkpoint holds: SAC's state, the observation normaliser over `norm_rows`
/// rows, and the averaged acting network (flat, on raw observations), if any.
fn checkpoint_tensors(
    sac: &Sac,
    norm: Option<&ObsNorm>,
    norm_rows: u64,
    average: Option<&[f32]>,
) -> crate::sac::Tensors {
    let mut tensors = sac.checkpoint_tensors();
    if let Some(n) = norm {
        n.to_tensors(norm_rows, &mut tensors);
    }
    if let Some(a) = average {
        tensors.insert(POLICY_AVERAGE.into(), (vec![a.len()], a.to_vec()));
    }
    tensors
}

/// An exponential moving average of the published acting network's parameters (Polyak
/// averaging of the iterates): evaluation reads it, since a SAC policy's quality swings
/// from one checkpoint to the next (the main job's, 10k updates apart: 1.4, 0.7 and
/// 1.5 cm median final distance).
pub struct PolicyAverage {
    values: Vec<f32>,
    rate: f32,
}

impl PolicyAverage {
    /// Starts at `first`; each [`Self::add`] moves `rate` of the way to its argument.
    pub fn new(first: Vec<f32>, rate: f32) -> Self {
        Self {
            values: first,
            rate: rate.clamp(0.0, 1.0),
        }
    }

    /// θ̄ ← (1 − rate) θ̄ + rate θ.
    pub fn add(&mut self, theta: &[f32]) {
        for (a, t) in self.values.iter_mut().zip(theta) {
            *a += self.rate * (t - *a);
        }
    }

    /// The averaged parameters.
    pub fn values(&self) -> &[f32] {
        &self.values
    }
}

/// `Ok` if every value of the acting network `flat` (weights `version`) is finite, else the
/// error naming the first that is not.
fn all_finite(flat: &[f32], version: u64) -> Result<(), LearnerError> {
    match flat.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((index, &value)) => Err(LearnerError::NonFiniteWeights {
            version,
            index,
            value,
        }),
        None => Ok(()),
    }
}

/// Publishes the acting network `flat` as weights `version` (after `updates` updates),
/// refusing one that holds a non-finite value.
pub(crate) fn send_weights(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Ipc, [f32], WeightsHeader>,
    flat: &[f32],
    version: u64,
    layout_hash: u64,
    updates: u64,
) -> Result<(), LearnerError> {
    // Actors never get weights they cannot act with.
    all_finite(flat, version)?;
    let mut sample = publisher
        .loan_slice_uninit(flat.len())
        .map_err(|e| port_err("loan weights", e))?;
    *sample.user_header_mut() = WeightsHeader {
        version,
        layout_hash,
        updates,
        param_count: flat.len() as u32,
        reserved: 0,
    };
    sample
        .write_from_slice(flat)
        .send()
        .map_err(|e| port_err("publish weights", e))?;
    Ok(())
}

/// Where a learner starts from: afresh, or (restarted) from a checkpoint.
#[derive(Debug, Clone, Default)]
pub struct Resume {
    /// The checkpoint: networks, log α, Adam's state and the counts (`None`: fresh
    /// networks).
    pub checkpoint: Option<PathBuf>,
    /// Weights versions up to this one were published already (by the learner that
    /// died): the next one is newer, so no actor ever sees the version go backwards.
    pub weights_version_floor: u64,
}

/// The counts a checkpoint was taken at, which a resumed learner goes on from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct CheckpointCounts {
    /// Updates (SAC's updates, PPO's minibatch steps).
    pub updates: u64,
    /// The newest weights version published.
    pub weights_version: u64,
    /// Transitions sampled.
    pub samples_total: u64,
}

/// The counts a checkpoint of `format` was taken at.
pub(crate) fn checkpoint_counts(
    meta: &HashMap<String, String>,
    path: &Path,
    format: &str,
) -> Result<CheckpointCounts, LearnerError> {
    let get = |key: &str| -> Result<u64, LearnerError> {
        meta.get(key).and_then(|v| v.parse().ok()).ok_or_else(|| {
            LearnerError::Checkpoint(ParamsError::Checkpoint {
                path: path.display().to_string(),
                reason: format!("metadata {key} is missing or not a number"),
            })
        })
    };
    let found = meta.get("format").map_or("none", String::as_str);
    if found != format {
        return Err(LearnerError::Checkpoint(ParamsError::Checkpoint {
            path: path.display().to_string(),
            reason: format!(
                "its metadata format is {found}; this learner (learner.algorithm) needs {format}"
            ),
        }));
    }
    Ok(CheckpointCounts {
        updates: get("updates")?,
        weights_version: get("weights_version")?,
        samples_total: get("samples_total").unwrap_or(0),
    })
}

/// Runs the learner until `shutdown` is set; writes a final checkpoint. With a checkpoint
/// in `resume`, it first loads it and goes on from its counts. `planned_updates` is the
/// run's number of updates, which the learning-rate schedule spans.
pub fn run(
    config: &Config,
    ctx: &RunContext,
    seed: u64,
    run_dir: &Path,
    resume: &Resume,
    planned_updates: u64,
    shutdown: &AtomicBool,
) -> Result<LearnerSummary, LearnerError> {
    if config.algorithm == armrl_proto::Algorithm::Ppo {
        return crate::ppo_service::run(
            config,
            ctx,
            seed,
            run_dir,
            resume,
            planned_updates,
            shutdown,
        );
    }
    let (obs_dim, action_dim) = (ctx.spec.obs_dim, ctx.spec.action_dim);
    let shape = PolicyShape::of_run(ctx)?;
    let mut sac = Sac::new(config.sac_params(action_dim), &shape, seed)?;
    let mut resumed_at = CheckpointCounts::default();
    // The observation normaliser: the running statistics of every sampled (or inserted)
    // observation, from the checkpoint on, or from the first batches (which are then not
    // trained on until the statistics cover `WARMUP_ROWS`).
    let mut norm: Option<ObsNorm> = None;
    let mut norm_rows = 0u64;
    let mut resumed_average: Option<Vec<f32>> = None;
    if let Some(path) = &resume.checkpoint {
        let (tensors, meta) = params::read_safetensors(path)?;
        resumed_at = checkpoint_counts(&meta, path, "armrl-sac")?;
        sac.load_checkpoint(&tensors, path)?;
        norm =
            ObsNorm::from_tensors(&tensors, obs_dim).map_err(|reason| ParamsError::Checkpoint {
                path: path.display().to_string(),
                reason,
            })?;
        norm_rows = ObsNorm::count_in(&tensors);
        resumed_average = tensors
            .get(POLICY_AVERAGE)
            .map(|(_, values)| values.clone());
        armrl_proto::log_line!(
            "armrl learner: resuming from {} ({} updates, weights v{})",
            path.display(),
            resumed_at.updates,
            resumed_at.weights_version
        );
    }
    resumed_at.weights_version = resumed_at.weights_version.max(resume.weights_version_floor);
    if config.lr_schedule != crate::LrSchedule::Constant {
        armrl_proto::log_line!(
            "armrl learner: learning rates {:?} over {planned_updates} planned updates",
            config.lr_schedule
        );
    }
    // Sampled statistics are the learner's own; inserted ones come with each batch.
    let inserted_stats = config.normalise_observations
        && config.observation_statistics == crate::ObservationStatistics::Inserted;
    let mut running = (config.normalise_observations && !inserted_stats).then(|| match &norm {
        Some(n) => Running::resume(n, norm_rows),
        None => Running::new(obs_dim),
    });
    let device = sac.device().clone();
    let layout = params::layout(&sac.acting());
    let layout_hash = params::layout_hash(&layout);
    let param_count: usize = layout.iter().map(|p| p.numel()).sum();

    let node = ipc::node(&format!("armrl-learner-{}", ctx.run_id))?;
    let sample_svc = ipc::sample_service(&node, &ctx.run_id, &ctx.shape, ctx.algorithm)?;
    let weights_svc = ipc::weights_service(&node, &ctx.run_id, &ctx.shape)?;
    let stats_svc = ipc::learner_stats_service(&node, &ctx.run_id, &ctx.shape)?;
    let client = sample_svc
        .client_builder()
        .max_active_requests(MAX_SAMPLE_REQUESTS_IN_FLIGHT)
        .create()
        .map_err(|e| IpcError::port("client", "sample", e))?;
    let weights_pub = weights_svc
        .publisher_builder()
        .initial_max_slice_len(param_count)
        .max_loaned_samples(1)
        .create()
        .map_err(|e| IpcError::port("publisher", "weights", e))?;
    let stats_pub = stats_svc
        .publisher_builder()
        .create()
        .map_err(|e| IpcError::port("publisher", "learner-stats", e))?;

    let expected = BatchLayout {
        frame_bytes: ctx.spec.frame.bytes(),
        frame_stack: ctx.frame_stack,
        ..BatchLayout::uniform(config.batch_size, obs_dim, action_dim)
    };
    let CheckpointCounts {
        mut updates,
        mut weights_version,
        mut samples_total,
    } = resumed_at;
    let mut seq = 0u64;
    let mut last = UpdateInfo::default();
    let mut first_update: Option<Instant> = None;
    let mut stats_clock = (Instant::now(), 0u64);
    let mut waiting_s = 0.0f64;

    let publish_weights = |sac: &Sac,
                           norm: Option<&ObsNorm>,
                           version: u64,
                           updates: u64|
     -> Result<Vec<f32>, LearnerError> {
        let flat = params::flatten(&acting_on_raw(sac.acting(), norm));
        send_weights(&weights_pub, &flat, version, layout_hash, updates)?;
        Ok(flat)
    };
    // Version 1 is the initial policy, so actors past `learning_starts` act with the same
    // untrained policy SAC starts from rather than waiting for the first update.
    weights_version += 1;
    let initial = publish_weights(&sac, norm.as_ref(), weights_version, 0)?;
    // The averaged policy that checkpoints carry for evaluation (actors act with the newest).
    let mut average = (config.policy_average_updates > 0).then(|| {
        PolicyAverage::new(
            resumed_average
                .filter(|a| a.len() == initial.len())
                .unwrap_or(initial),
            config.publish_weights_every as f32 / config.policy_average_updates as f32,
        )
    });

    let request = |seq: &mut u64| {
        let pending = client
            .send_copy(SampleRequest {
                seq: *seq,
                batch_size: config.batch_size as u32,
                min_weights_version: 0,
            })
            .map_err(|e| port_err("send sample request", e));
        *seq += 1;
        pending
    };
    let mut in_flight = Vec::with_capacity(MAX_SAMPLE_REQUESTS_IN_FLIGHT);
    let mut last_weights_refresh = Instant::now();
    let mut heart = ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::LEARNER, 0)?;
    let mut checkpoints = Checkpoints::new(resume.checkpoint.as_deref());
    while !shutdown.load(Ordering::Relaxed) {
        heart.beat();
        // Keep the pipeline full so replay prepares the next batch during an update.
        while in_flight.len() < MAX_SAMPLE_REQUESTS_IN_FLIGHT {
            let pending = request(&mut seq)?;
            if pending.number_of_server_connections() == 0 {
                break; // replay not connected yet: the request went nowhere
            }
            in_flight.push(pending);
        }

        let mut batch = None;
        let mut i = 0;
        while i < in_flight.len() {
            match in_flight[i]
                .receive()
                .map_err(|e| port_err("receive batch", e))?
            {
                Some(response) => {
                    let h = *response.user_header();
                    let got = BatchLayout::of(&h);
                    if got != expected || response.payload().len() != expected.len() {
                        return Err(LearnerError::BatchShape { got, expected });
                    }
                    let payload = response.payload();
                    let [obs_r, act_r, rew_r, disc_r, next_r] = expected.ranges();
                    let fresh = if let Some(r) = running.as_mut() {
                        r.add(&payload[obs_r.clone()]);
                        norm_rows = r.count();
                        Some(r.current(normalise::WARMUP_ROWS))
                    } else if inserted_stats {
                        let [mean, std] = expected.obs_stats_ranges();
                        norm_rows = h.inserts_total;
                        Some(ObsNorm::of_inserted(
                            &payload[mean],
                            &payload[std],
                            norm_rows,
                            normalise::WARMUP_ROWS,
                        ))
                    } else {
                        None
                    };
                    if let Some(fresh) = fresh {
                        let warming = norm.is_none();
                        norm = fresh;
                        match &norm {
                            // Warm-up: the batch only feeds the statistics.
                            None => {
                                drop(response);
                                in_flight.swap_remove(i);
                                continue;
                            }
                            Some(n) if warming => armrl_proto::log_line!(
                                "armrl learner: observation normaliser from {} rows: mean {:?}, std {:?}",
                                norm_rows,
                                n.mean,
                                n.std
                            ),
                            Some(_) => {}
                        }
                    }
                    // Normalised copies of s and s'; the payload as it is otherwise.
                    let normalised = norm.as_ref().map(|n| {
                        let (mut obs, mut next) = (
                            payload[obs_r.clone()].to_vec(),
                            payload[next_r.clone()].to_vec(),
                        );
                        n.apply(&mut obs);
                        n.apply(&mut next);
                        (obs, next)
                    });
                    let (obs, next_obs) = match &normalised {
                        Some((obs, next)) => (&obs[..], &next[..]),
                        None => (&payload[obs_r], &payload[next_r]),
                    };
                    let mut b = Batch::from_slices(
                        [
                            obs,
                            &payload[act_r],
                            &payload[rew_r],
                            &payload[disc_r],
                            next_obs,
                        ],
                        config.batch_size,
                        obs_dim,
                        action_dim,
                        &device,
                    );
                    if shape.conv.is_some() {
                        let bytes =
                            bytemuck::cast_slice::<f32, u8>(&payload[expected.state_len()..]);
                        let n = expected.frames_block_bytes();
                        b = b.with_frames(
                            &bytes[..n],
                            &bytes[n..2 * n],
                            shape.frame_stack,
                            shape.frame,
                        );
                    }
                    batch = Some(b);
                    drop(response);
                    in_flight.swap_remove(i);
                    break;
                }
                None if !in_flight[i].is_connected() => {
                    in_flight.swap_remove(i);
                }
                None => i += 1,
            }
        }

        let Some(batch) = batch else {
            // Keep a rarely-updated weights service delivering its history to late actors.
            if last_weights_refresh.elapsed() > Duration::from_millis(100) {
                weights_pub
                    .update_connections()
                    .map_err(|e| port_err("update connections", e))?;
                last_weights_refresh = Instant::now();
            }
            let idle = Instant::now();
            std::thread::sleep(Duration::from_micros(200));
            waiting_s += idle.elapsed().as_secs_f64();
            continue;
        };

        // Ask for the next batch before computing on this one.
        if in_flight.len() < MAX_SAMPLE_REQUESTS_IN_FLIGHT {
            in_flight.push(request(&mut seq)?);
        }

        first_update.get_or_insert_with(Instant::now);
        sac.set_lr_factor(config.lr_schedule.factor(updates, planned_updates));
        last = sac.update(&batch);
        updates += 1;
        samples_total += config.batch_size as u64;
        if !(last.critic_loss.is_finite() && last.actor_loss.is_finite() && last.alpha.is_finite())
        {
            return Err(LearnerError::Diverged {
                update: updates,
                info: last,
            });
        }

        if updates.is_multiple_of(config.publish_weights_every) {
            weights_version += 1;
            let flat = publish_weights(&sac, norm.as_ref(), weights_version, updates)?;
            if let Some(avg) = average.as_mut() {
                avg.add(&flat);
            }
            last_weights_refresh = Instant::now();
        }
        if updates.is_multiple_of(config.stats_every) {
            let (t0, u0) = stats_clock;
            let dt = t0.elapsed().as_secs_f64().max(1e-9);
            stats_pub
                .send_copy(LearnerStats {
                    updates,
                    samples_total,
                    weights_version,
                    critic_loss: last.critic_loss,
                    actor_loss: last.actor_loss,
                    alpha_loss: last.alpha_loss,
                    alpha: last.alpha,
                    q_mean: last.q_mean,
                    log_pi_mean: last.log_pi_mean,
                    updates_per_s: ((updates - u0) as f64 / dt) as f32,
                    algorithm: armrl_proto::algorithm::SAC,
                })
                .map_err(|e| port_err("publish stats", e))?;
            stats_clock = (Instant::now(), updates);
        }
        if updates.is_multiple_of(config.checkpoint_every) {
            let written = write_checkpoint(
                run_dir,
                &checkpoint_tensors(
                    &sac,
                    norm.as_ref(),
                    norm_rows,
                    average.as_ref().map(PolicyAverage::values),
                ),
                config,
                ctx,
                updates,
                weights_version,
                samples_total,
            );
            checkpoints.record(written, &mut heart);
        }
    }

    let written = write_checkpoint(
        run_dir,
        &checkpoint_tensors(
            &sac,
            norm.as_ref(),
            norm_rows,
            average.as_ref().map(PolicyAverage::values),
        ),
        config,
        ctx,
        updates,
        weights_version,
        samples_total,
    );
    checkpoints.record(written, &mut heart);
    let updates_per_s = first_update.map_or(0.0, |t| {
        updates as f64 / t.elapsed().as_secs_f64().max(1e-9)
    });
    Ok(LearnerSummary {
        updates,
        samples_total,
        weights_version,
        updates_per_s,
        checkpoint: checkpoints.newest,
        checkpoint_failures: checkpoints.failures,
        checkpoint_error: checkpoints.error,
        critic_loss: last.critic_loss,
        actor_loss: last.actor_loss,
        alpha: last.alpha,
        waiting_s,
        early_stops: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_with_a_nan_or_an_infinity_are_not_published() {
        assert!(all_finite(&[0.0, -1.5, 3.0], 7).is_ok());
        let err = all_finite(&[0.0, f32::NAN, f32::INFINITY], 7)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("v7") && err.contains("parameter 1 is NaN"),
            "{err}"
        );
        let err = all_finite(&[f32::NEG_INFINITY], 2).unwrap_err().to_string();
        assert!(err.contains("parameter 0 is -inf"), "{err}");
    }

    #[test]
    fn the_policy_average_is_an_exponential_moving_average() {
        let mut a = PolicyAverage::new(vec![0.0, 10.0], 0.25);
        a.add(&[4.0, 10.0]);
        assert_eq!(a.values(), &[1.0, 10.0]);
        a.add(&[4.0, 2.0]);
        assert_eq!(a.values(), &[1.75, 8.0]);
        assert_eq!(
            PolicyAverage::new(vec![1.0], 7.0).rate,
            1.0,
            "rate capped at 1"
        );
    }

    #[test]
    fn checkpoint_names_sort_by_update() {
        let d = Path::new("/r");
        let a = checkpoint_path(d, 99);
        let b = checkpoint_path(d, 100);
        assert!(a < b);
    }

    #[test]
    fn checkpoint_groups_cover_every_network() {
        let device = burn::tensor::Device::flex();
        let q = crate::network::TwinQ::new(2, &[3], 1, &device);
        let names: Vec<_> = params::layout(&q).into_iter().map(|p| p.name).collect();
        assert!(
            names.iter().any(|n| n.starts_with("q1."))
                && names.iter().any(|n| n.starts_with("q2."))
        );
    }
}
