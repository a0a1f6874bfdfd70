//! The PPO learner loop: whole batches of trajectory fragments from replay's queue table,
//! GAE over each fragment, epochs of minibatch steps over the batch, then the new policy
//! out to the actors.
//!
//! π_old, in the paper's synchronous PPO, is both the policy that acted and the one the
//! batch's epochs start from. Here actors may be a version or two behind the learner, so
//! the two are kept apart: the ratio r = π_new(a|s) / π_b(a|s) is taken against the
//! behaviour's log-probability the step carries (the importance weight of the data as it
//! was collected, as Acme's and Sample Factory's PPO do; recomputing it under the newer
//! policy made r overflow on actions that policy finds unlikely), and the KL penalty
//! against the policy the epochs start from, in closed form. With no lag they are the
//! paper's π_old. How far the two are apart is reported as `behaviour_gap` (mean
//! |log π_old − log π_b|); fragments beyond `max_policy_lag` versions are dropped by replay
//! and counted there.

use crate::algorithm::{FinalLosses, LearnerAlgorithm, Progress};
use crate::checkpoint::{CheckpointCounts, checkpoint_counts, write_checkpoint_as};
use crate::normalise::{ObsNorm, Running, ValueNorm};
use crate::params::{self, ParamsError};
use crate::ports::LearnerPorts;
use crate::ppo::{GaussianPolicy, Minibatch, Ppo, PpoInfo, PpoNets, gae, log_probs};
use crate::role::{LearnerError, LearnerSummary, Resume, port_err};
use crate::{Config, PpoConfig};
use armrl_policy::checkpoint::take_values;
use armrl_proto::{BatchHeader, BatchLayout, LearnerStats, RunContext, SampleRequest, algorithm};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::Path;

/// The checkpoint format of PPO runs (metadata `format`).
pub const FORMAT: &str = "armrl-ppo";

/// PPO's checkpoint tensors: every layer of both MLPs ([in, out] weights), log σ, and the
/// observation normaliser over `norm_rows` rows.
pub fn checkpoint_tensors(
    nets: &PpoNets,
    norm: Option<&ObsNorm>,
    norm_rows: u64,
    value_norm: Option<&ValueNorm>,
) -> crate::sac::Tensors {
    let mut t = crate::sac::Tensors::new();
    for (group, layers) in [("ppo.policy", &nets.policy), ("ppo.value", &nets.value)] {
        for (n, l) in layers.iter().enumerate() {
            t.insert(
                format!("{group}.{n}.weight"),
                (vec![l.inp(), l.out()], l.w.clone()),
            );
            t.insert(format!("{group}.{n}.bias"), (vec![l.out()], l.b.clone()));
        }
    }
    t.insert(
        "ppo.log_std".into(),
        (vec![nets.log_std.len()], nets.log_std.clone()),
    );
    if let Some(n) = norm {
        n.to_tensors(norm_rows, &mut t);
    }
    if let Some(v) = value_norm {
        v.to_tensors(&mut t);
    }
    t
}

/// The networks of a PPO checkpoint, checked against the shapes `fresh` has.
pub fn nets_from_tensors(
    tensors: &crate::sac::Tensors,
    fresh: PpoNets,
    path: &Path,
) -> Result<PpoNets, ParamsError> {
    let mut nets = fresh;
    for (group, layers) in [
        ("ppo.policy", &mut nets.policy),
        ("ppo.value", &mut nets.value),
    ] {
        for (n, l) in layers.iter_mut().enumerate() {
            take_values(tensors, &format!("{group}.{n}.weight"), &mut l.w, path)?;
            take_values(tensors, &format!("{group}.{n}.bias"), &mut l.b, path)?;
        }
    }
    take_values(tensors, "ppo.log_std", &mut nets.log_std, path)?;
    Ok(nets)
}

/// The updates (minibatch steps) of a run of `total_env_steps`.
pub fn planned_updates(ppo: &PpoConfig, total_env_steps: u64) -> u64 {
    let batch = ppo.batch() as u64;
    let per_batch = ppo.epochs as u64 * batch.div_ceil(ppo.minibatch_size as u64);
    total_env_steps / batch.max(1) * per_batch
}

/// A batch of fragments as the learner trains on it, observations normalised.
pub(crate) struct Rollout {
    obs: Vec<f32>,
    action: Vec<f32>,
    log_pi_old: Vec<f32>,
    mu_old: Vec<f32>,
    log_sigma_old: Vec<f32>,
    advantage: Vec<f32>,
    v_target: Vec<f32>,
    /// Mean V(s) over the batch, before the epochs.
    value_mean: f32,
}

/// A batch's epochs stop at the first minibatch whose KL from the epochs' starting policy
/// exceeds this times `target_kl` (Stable-Baselines3's rule).
pub const KL_STOP_FACTOR: f32 = 1.5;

/// The PPO learner between its batches: the networks and their optimiser, the observation
/// and value normalisers, the counts, and what it reports.
pub(crate) struct PpoLearner<'a> {
    config: &'a Config,
    p: PpoConfig,
    ctx: &'a RunContext,
    run_dir: &'a Path,
    planned: u64,
    ppo: Ppo,
    value_norm: Option<ValueNorm>,
    norm: Option<ObsNorm>,
    norm_rows: u64,
    running: Option<Running>,
    layout_hash: u64,
    param_count: usize,
    /// Transitions per batch, and the minibatch steps the plan has for each.
    batch: usize,
    per_batch: u64,
    expected: BatchLayout,
    resumed_samples: u64,
    early_stops: u64,
    /// Minibatch steps of the last batch.
    last_batch_steps: u64,
    last: PpoInfo,
    /// The minibatches' order.
    rng: ChaCha8Rng,
    progress: Progress,
}

/// What a batch's epochs report beside their counts.
pub(crate) struct BatchFigures {
    value_mean: f32,
    behaviour_gap: f32,
}

impl<'a> PpoLearner<'a> {
    /// Fresh networks (the tensor library's initialisation from `seed`), or the checkpoint
    /// `resume` names: its networks, Adam's moments, the normalisers and the minibatch
    /// order's generator exactly as they were ([`ResumeState`]), so that the learner goes on
    /// as an uninterrupted one would on the same batches.
    pub fn open(
        config: &'a Config,
        ctx: &'a RunContext,
        seed: u64,
        run_dir: &'a Path,
        resume: &Resume,
        planned: u64,
    ) -> Result<Self, LearnerError> {
        let p = config.ppo();
        let (obs_dim, action_dim) = (ctx.spec.obs_dim, ctx.spec.action_dim);
        let device = burn::tensor::Device::flex();
        device.seed(seed);
        let nets = PpoNets::new(obs_dim, &p.hidden, action_dim, p.init_log_std, &device);
        let acting = GaussianPolicy::new(obs_dim, &p.hidden, action_dim);
        let batch = p.batch();
        let mut learner = Self {
            config,
            ctx,
            run_dir,
            planned,
            ppo: Ppo::new(config.ppo_params(), nets, p.lr),
            value_norm: p.value_norm_decay.map(ValueNorm::new),
            norm: None,
            norm_rows: 0,
            running: config.normalise_observations.then(|| Running::new(obs_dim)),
            layout_hash: acting.layout_hash(),
            param_count: acting.param_count(),
            batch,
            per_batch: (p.epochs * batch.div_ceil(p.minibatch_size.min(batch))) as u64,
            expected: BatchLayout::on_policy(batch, obs_dim, action_dim),
            resumed_samples: 0,
            early_stops: 0,
            last_batch_steps: 0,
            last: PpoInfo::default(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15),
            progress: Progress::new(CheckpointCounts::default(), None),
            p,
        };
        let mut counts = CheckpointCounts::default();
        if let Some(path) = &resume.checkpoint {
            counts = learner.resume_from(path)?;
        }
        counts.weights_version = counts.weights_version.max(resume.weights_version_floor);
        learner.resumed_samples = counts.samples_total;
        learner.progress = Progress::new(counts, resume.checkpoint.as_deref());
        Ok(learner)
    }

    /// Loads the checkpoint at `path` into the fresh learner: its counts.
    fn resume_from(&mut self, path: &Path) -> Result<CheckpointCounts, LearnerError> {
        let obs_dim = self.ctx.spec.obs_dim;
        let bad = |reason: String| ParamsError::Checkpoint {
            path: path.display().to_string(),
            reason,
        };
        let (tensors, meta) = params::read_safetensors(path)?;
        let counts = checkpoint_counts(&meta, path, FORMAT)?;
        let nets = nets_from_tensors(&tensors, self.ppo.nets().clone(), path)?;
        self.ppo = Ppo::new(self.config.ppo_params(), nets, self.p.lr);
        let adam = self.ppo.load_optimiser(&tensors, path)?;
        self.norm = ObsNorm::from_tensors(&tensors, obs_dim).map_err(bad)?;
        self.norm_rows = ObsNorm::count_in(&tensors);
        let saved = ValueNorm::from_tensors(&tensors).map_err(bad)?;
        if let (Some(decay), Some(saved)) = (self.p.value_norm_decay, saved) {
            self.value_norm = Some(saved.with_decay(decay));
        }
        if let Some(n) = &self.norm {
            self.running = self
                .config
                .normalise_observations
                .then(|| Running::resume(n, self.norm_rows));
        }
        // The exact state, where the checkpoint has it (armrl from protocol v7 on).
        let exact = match meta.get(RESUME_KEY) {
            Some(text) => {
                let state: ResumeState = serde_json::from_str(text)
                    .map_err(|e| bad(format!("{RESUME_KEY} cannot be read: {e}")))?;
                state.apply(self).map_err(bad)?;
                true
            }
            None => false,
        };
        tracing::info!(
            "armrl learner: resuming PPO from {} ({} updates, weights v{}; {})",
            path.display(),
            counts.updates,
            counts.weights_version,
            match (adam, exact) {
                (true, true) => "Adam's moments and the normalisers as they were",
                (true, false) => "Adam's moments as they were, the normalisers from f32",
                (false, _) => "Adam starts afresh: the checkpoint has no optimiser state",
            }
        );
        Ok(counts)
    }

    /// Publishes the policy (on raw observations) as the next weights version.
    fn publish(&mut self, ports: &LearnerPorts) -> Result<(), LearnerError> {
        self.progress.counts.weights_version += 1;
        let nets = self.ppo.nets();
        let flat = GaussianPolicy::acting_flat(&nets.policy, &nets.log_std, self.norm.as_ref());
        ports.send_weights(
            &flat,
            self.progress.counts.weights_version,
            self.layout_hash,
            self.progress.counts.updates,
        )
    }

    /// Whether the minibatch steps of the last batch crossed a multiple of `every`.
    fn last_batch_crossed(&self, every: u64) -> bool {
        let before = self.progress.counts.updates - self.last_batch_steps;
        before / every != self.progress.counts.updates / every
    }

    /// One batch of fragments from replay as a rollout: the observations normalised (the
    /// statistics fed), GAE over each fragment, the behaviour's log-probabilities.
    fn rollout_of(
        &mut self,
        header: &BatchHeader,
        payload: &[f32],
    ) -> Result<(Rollout, BatchFigures), LearnerError> {
        let (p, expected, batch) = (&self.p, self.expected, self.batch);
        let got = BatchLayout::of(header);
        if got != expected || payload.len() != expected.len() {
            return Err(LearnerError::BatchShape { got, expected });
        }
        let [obs_r, act_r, rew_r, disc_r, next_r] = expected.ranges();
        let [logp_r, end_r] = expected.behaviour_ranges();
        let (mut obs, mut next) = (payload[obs_r].to_vec(), payload[next_r].to_vec());
        if let Some(r) = self.running.as_mut() {
            r.add(&obs);
            self.norm_rows = r.count();
            self.norm = r.current(1);
        }
        if let Some(n) = &self.norm {
            n.apply(&mut obs);
            n.apply(&mut next);
        }
        let mut rollout = rollout(
            &mut self.ppo,
            p,
            self.value_norm.as_mut(),
            self.config.gamma,
            obs,
            &next,
            &payload[act_r],
            &payload[rew_r],
            &payload[disc_r],
            &payload[end_r],
        );
        let log_pi_b = &payload[logp_r];
        let behaviour_gap = rollout
            .log_pi_old
            .iter()
            .zip(log_pi_b)
            .map(|(a, b)| (a - b).abs())
            .sum::<f32>()
            / batch as f32;
        // The ratio's denominator: the behaviour's probability of the action it took.
        rollout.log_pi_old.copy_from_slice(log_pi_b);
        let value_mean = rollout.value_mean;
        self.progress.counts.samples_total += batch as u64;
        Ok((
            rollout,
            BatchFigures {
                value_mean,
                behaviour_gap,
            },
        ))
    }

    /// The epochs of minibatch steps over `rollout`; the counts move on.
    fn epochs_over(&mut self, rollout: &Rollout) -> Result<(), LearnerError> {
        let (p, batch) = (&self.p, self.batch);
        // Epochs of shuffled minibatches over the batch. The schedule's position counts
        // every minibatch step the plan has for the batches taken so far, done or skipped by
        // an early stop, so that stopping early does not stretch the schedule.
        self.progress.updating();
        let schedule = Schedule {
            kind: self.config.lr_schedule,
            at: (self.progress.counts.samples_total / batch as u64).saturating_sub(1)
                * self.per_batch,
            planned: self.planned,
        };
        let done = epochs(
            &mut self.ppo,
            rollout,
            p,
            schedule,
            &mut self.rng,
            self.progress.counts.updates,
        )?;
        self.progress.counts.updates += done.steps;
        self.last_batch_steps = done.steps;
        self.early_stops += u64::from(done.stopped_early);
        if let Some(info) = done.last {
            self.last = info;
        }
        Ok(())
    }

    /// The last batch's scalars to the supervisor.
    fn send_stats(
        &mut self,
        ports: &LearnerPorts,
        figures: &BatchFigures,
    ) -> Result<(), LearnerError> {
        let updates_per_s = self.progress.stats_rate();
        let (c, last) = (self.progress.counts, self.last);
        ports
            .stats
            .send_copy(LearnerStats {
                updates: c.updates,
                samples_total: c.samples_total,
                weights_version: c.weights_version,
                critic_loss: last.value_loss,
                actor_loss: last.l_clip,
                alpha_loss: last.kl,
                alpha: last.entropy,
                q_mean: figures.value_mean,
                log_pi_mean: figures.behaviour_gap,
                updates_per_s,
                algorithm: algorithm::PPO,
            })
            .map_err(|e| port_err("publish stats", e))?;
        Ok(())
    }

    /// Writes a checkpoint (a failure is accounted for and training goes on).
    fn checkpoint(&mut self, ports: &mut LearnerPorts) {
        let written = self.write_checkpoint();
        self.progress.checkpoints.record(written, &mut ports.heart);
    }

    /// Writes a checkpoint: the networks, Adam's moments, the observation and value
    /// normalisers, and (metadata) the hidden widths and the [`ResumeState`].
    fn write_checkpoint(&self) -> Result<std::path::PathBuf, LearnerError> {
        let mut tensors = checkpoint_tensors(
            self.ppo.nets(),
            self.norm.as_ref(),
            self.norm_rows,
            self.value_norm.as_ref(),
        );
        self.ppo.optimiser_tensors(&mut tensors);
        let hidden = self
            .p
            .hidden
            .iter()
            .map(|h| h.to_string())
            .collect::<Vec<_>>();
        let state =
            serde_json::to_string(&ResumeState::of(self)).expect("the resume state serialises");
        let extra: HashMap<String, String> = [
            ("hidden".to_string(), hidden.join(",")),
            (RESUME_KEY.to_string(), state),
        ]
        .into();
        write_checkpoint_as(
            self.run_dir,
            FORMAT,
            &tensors,
            self.config,
            self.ctx,
            self.progress.counts,
            extra,
        )
    }
}

/// The metadata key of a PPO checkpoint's [`ResumeState`].
pub const RESUME_KEY: &str = "ppo_resume";

/// What a PPO checkpoint holds exactly beside its tensors (metadata [`RESUME_KEY`], JSON):
/// the minibatch order's generator and the normalisers' f64 state, bit for bit (the
/// tensors' f32 copies of the normalisers would not give back the same sums).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct ResumeState {
    /// ChaCha8's seed (hex), stream and word position (decimal: a u128).
    rng_seed: String,
    rng_stream: u64,
    rng_word_pos: String,
    /// The running observation statistics, if the run normalises observations.
    running: Option<crate::normalise::RunningBits>,
    /// The value normaliser's averages, if the run normalises values.
    value_norm: Option<[u64; 3]>,
}

impl ResumeState {
    fn of(l: &PpoLearner<'_>) -> Self {
        Self {
            rng_seed: l
                .rng
                .get_seed()
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect(),
            rng_stream: l.rng.get_stream(),
            rng_word_pos: l.rng.get_word_pos().to_string(),
            running: l.running.as_ref().map(Running::to_bits),
            value_norm: l.value_norm.as_ref().map(ValueNorm::to_bits),
        }
    }

    /// Sets `l`'s generator and normalisers; refuses a state of another shape than the
    /// run's (a checkpoint of another experiment).
    fn apply(&self, l: &mut PpoLearner<'_>) -> Result<(), String> {
        let seed = (0..32)
            .map(|i| {
                self.rng_seed
                    .get(2 * i..2 * i + 2)
                    .and_then(|h| u8::from_str_radix(h, 16).ok())
            })
            .collect::<Option<Vec<u8>>>()
            .and_then(|v| <[u8; 32]>::try_from(v).ok())
            .filter(|_| self.rng_seed.len() == 64)
            .ok_or_else(|| format!("{RESUME_KEY}: rng_seed is not 64 hex digits"))?;
        let word_pos: u128 = self
            .rng_word_pos
            .parse()
            .map_err(|_| format!("{RESUME_KEY}: rng_word_pos is not a whole number"))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.rng_stream);
        rng.set_word_pos(word_pos);
        l.rng = rng;
        match (&self.running, l.running.is_some()) {
            (Some(bits), true) => {
                l.running = Some(
                    Running::from_bits(bits, l.ctx.spec.obs_dim)
                        .map_err(|e| format!("{RESUME_KEY}: {e}"))?,
                );
            }
            (None, false) => {}
            (saved, _) => {
                return Err(format!(
                    "{RESUME_KEY}: the checkpoint {} observation statistics and the run {}",
                    if saved.is_some() { "has" } else { "has no" },
                    if l.running.is_some() {
                        "normalises observations"
                    } else {
                        "does not"
                    }
                ));
            }
        }
        if let (Some(bits), Some(decay)) = (self.value_norm, l.p.value_norm_decay) {
            l.value_norm = Some(ValueNorm::from_bits(bits, decay));
        }
        Ok(())
    }
}

impl LearnerAlgorithm for PpoLearner<'_> {
    type Batch = (Rollout, BatchFigures);
    const REQUESTS_IN_FLIGHT: usize = 1;
    const ASK_AHEAD: bool = false;
    const IDLE_WITHOUT_REPLAY: Option<std::time::Duration> =
        Some(std::time::Duration::from_millis(1));

    fn param_count(&self) -> usize {
        self.param_count
    }

    fn publish_initial(&mut self, ports: &LearnerPorts) -> Result<(), LearnerError> {
        self.publish(ports)
    }

    /// Fragments acted by weights older than `max_policy_lag` versions are dropped by
    /// replay.
    fn request(&self, seq: u64) -> SampleRequest {
        SampleRequest {
            seq,
            batch_size: self.batch as u32,
            min_weights_version: self
                .progress
                .counts
                .weights_version
                .saturating_sub(self.p.max_policy_lag) as u32,
        }
    }

    fn prepare(
        &mut self,
        header: &BatchHeader,
        payload: &[f32],
    ) -> Result<Option<Self::Batch>, LearnerError> {
        self.rollout_of(header, payload).map(Some)
    }

    /// The batch's epochs, the new policy out, a checkpoint when the batch's steps crossed
    /// a multiple of `checkpoint_every`, and the batch's statistics.
    fn train(
        &mut self,
        (rollout, figures): Self::Batch,
        ports: &mut LearnerPorts,
    ) -> Result<(), LearnerError> {
        self.epochs_over(&rollout)?;
        self.publish(ports)?;
        if self.last_batch_crossed(self.config.checkpoint_every) {
            self.checkpoint(ports);
        }
        self.send_stats(ports, &figures)
    }

    fn progress(&mut self) -> &mut Progress {
        &mut self.progress
    }

    fn finish(mut self, ports: &mut LearnerPorts) -> LearnerSummary {
        self.checkpoint(ports);
        let (p, c) = (&self.p, self.progress.counts);
        if p.target_kl.is_some() {
            let batches = c.samples_total.saturating_sub(self.resumed_samples) / self.batch as u64;
            tracing::info!(
                "armrl learner: {} of {batches} batches stopped their epochs early on the KL (target_kl {})",
                self.early_stops,
                p.target_kl.unwrap_or_default()
            );
        }
        let last = FinalLosses {
            critic_loss: self.last.value_loss,
            actor_loss: self.last.loss,
            alpha: 0.0,
        };
        let early_stops = p.target_kl.map(|_| self.early_stops);
        self.progress.summary(last, early_stops)
    }
}

/// Where a batch's minibatch steps sit on the learning-rate schedule.
#[derive(Debug, Clone, Copy)]
struct Schedule {
    kind: crate::LrSchedule,
    /// The plan's position at the batch's first minibatch step.
    at: u64,
    /// The plan's minibatch steps over the whole run.
    planned: u64,
}

/// What one batch's epochs did.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Epochs {
    /// Minibatch steps taken (the value network's: every one the epochs have).
    steps: u64,
    /// Of them, the steps that moved the policy too.
    policy_steps: u64,
    /// The policy's epochs stopped on the KL before their last step.
    stopped_early: bool,
    /// The loss's terms of the last step taken.
    last: Option<PpoInfo>,
}

/// `epochs` passes of shuffled minibatches over the rollout, one Adam step each. Once a
/// minibatch's KL from the epochs' starting policy passes [`KL_STOP_FACTOR`] × `target_kl`,
/// the policy stops (that minibatch's step moves only the critic) and the value network
/// goes on through every remaining minibatch: stopping the critic with the policy (a
/// shared optimiser's early stop) left it a few steps per batch once σ was small, its
/// loss grew a thousandfold within 0.3M steps and the policy collapsed on the advantages
/// it gave (seed-study run 1). `updates` (the run's steps so far) names the step that
/// diverged, if one does.
fn epochs(
    ppo: &mut Ppo,
    rollout: &Rollout,
    p: &PpoConfig,
    schedule: Schedule,
    rng: &mut ChaCha8Rng,
    updates: u64,
) -> Result<Epochs, LearnerError> {
    let (o, a) = (ppo.nets().obs_dim(), ppo.nets().action_dim());
    let batch = rollout.advantage.len();
    let m = p.minibatch_size.min(batch);
    let mut order: Vec<usize> = (0..batch).collect();
    let mut mb = MinibatchBuffers::default();
    let mut out = Epochs {
        steps: 0,
        policy_steps: 0,
        stopped_early: false,
        last: None,
    };
    let mut at = schedule.at;
    for _ in 0..p.epochs {
        order.shuffle(rng);
        for rows in order.chunks(m) {
            mb.gather(rollout, rows, o, a);
            ppo.set_lr(p.lr * schedule.kind.factor(at, schedule.planned));
            if let Some(end) = p.final_log_std {
                let ceiling = crate::ppo::LogStdCeiling {
                    start: p.init_log_std,
                    end,
                };
                ppo.set_log_std_ceiling(ceiling.at(at, schedule.planned));
            }
            at += 1;
            let (info, g) = ppo.gradients(&mb.view(&rollout.log_sigma_old));
            if !info.loss.is_finite() {
                return Err(LearnerError::PpoDiverged {
                    update: updates + out.steps + 1,
                    info,
                });
            }
            if !out.stopped_early && p.target_kl.is_some_and(|t| info.kl > KL_STOP_FACTOR * t) {
                out.stopped_early = true;
            }
            if out.stopped_early {
                ppo.apply_value(g);
            } else {
                ppo.apply(g);
                out.policy_steps += 1;
            }
            out.steps += 1;
            out.last = Some(info);
        }
    }
    Ok(out)
}

/// GAE over each fragment of the batch (T consecutive steps of one actor), with V of the
/// networks as they are (back on the returns' scale when the critic learns normalised
/// targets, whose statistics the batch's targets then update); π_old is the policy as it
/// is. Advantages are normalised over the batch when the config says so.
#[allow(clippy::too_many_arguments)]
fn rollout(
    ppo: &mut Ppo,
    p: &PpoConfig,
    value_norm: Option<&mut ValueNorm>,
    gamma: f32,
    obs: Vec<f32>,
    next: &[f32],
    action: &[f32],
    reward: &[f32],
    discount: &[f32],
    end: &[f32],
) -> Rollout {
    let n = reward.len();
    let mut value = ppo.values(&obs, n);
    let mut next_value = ppo.values(next, n);
    if let Some(vn) = value_norm.as_deref() {
        vn.denormalise(&mut value);
        vn.denormalise(&mut next_value);
    }
    let value_mean = value.iter().sum::<f32>() / n.max(1) as f32;
    let t = p.fragment_steps;
    let (mut advantage, mut v_target) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for f in 0..n / t {
        let r = f * t..(f + 1) * t;
        let ends: Vec<bool> = end[r.clone()].iter().map(|e| *e > 0.5).collect();
        let (adv, ret) = gae(
            &reward[r.clone()],
            &discount[r.clone()],
            &ends,
            &value[r.clone()],
            &next_value[r],
            gamma,
            p.gae_lambda,
        );
        advantage.extend(adv);
        v_target.extend(ret);
    }
    if p.normalise_advantages {
        normalise_in_place(&mut advantage);
    }
    // The critic's targets on its own scale, by statistics that include this batch's.
    if let Some(vn) = value_norm {
        vn.update(&v_target);
        vn.normalise(&mut v_target);
    }
    let mu_old = ppo.means(&obs, n);
    let log_sigma_old = ppo.nets().log_std.clone();
    let log_pi_old = log_probs(action, &mu_old, &log_sigma_old);
    Rollout {
        obs,
        action: action.to_vec(),
        log_pi_old,
        mu_old,
        log_sigma_old,
        advantage,
        v_target,
        value_mean,
    }
}

/// (x − mean) / (std + 1e-8), as baselines and CleanRL normalise advantages.
fn normalise_in_place(x: &mut [f32]) {
    let n = x.len().max(1) as f64;
    let mean = x.iter().map(|v| f64::from(*v)).sum::<f64>() / n;
    let var = x
        .iter()
        .map(|v| (f64::from(*v) - mean).powi(2))
        .sum::<f64>()
        / n;
    let std = var.sqrt() + 1e-8;
    for v in x.iter_mut() {
        *v = ((f64::from(*v) - mean) / std) as f32;
    }
}

/// The rows of one minibatch, gathered from the rollout.
#[derive(Default)]
struct MinibatchBuffers {
    obs: Vec<f32>,
    action: Vec<f32>,
    log_pi_old: Vec<f32>,
    mu_old: Vec<f32>,
    advantage: Vec<f32>,
    v_target: Vec<f32>,
}

impl MinibatchBuffers {
    fn gather(&mut self, r: &Rollout, rows: &[usize], o: usize, a: usize) {
        for v in [
            &mut self.obs,
            &mut self.action,
            &mut self.log_pi_old,
            &mut self.mu_old,
            &mut self.advantage,
            &mut self.v_target,
        ] {
            v.clear();
        }
        for &i in rows {
            self.obs.extend_from_slice(&r.obs[i * o..(i + 1) * o]);
            self.action.extend_from_slice(&r.action[i * a..(i + 1) * a]);
            self.mu_old.extend_from_slice(&r.mu_old[i * a..(i + 1) * a]);
            self.log_pi_old.push(r.log_pi_old[i]);
            self.advantage.push(r.advantage[i]);
            self.v_target.push(r.v_target[i]);
        }
    }

    fn view<'a>(&'a self, log_sigma_old: &'a [f32]) -> Minibatch<'a> {
        Minibatch {
            obs: &self.obs,
            action: &self.action,
            log_pi_old: &self.log_pi_old,
            mu_old: &self.mu_old,
            log_sigma_old,
            advantage: &self.advantage,
            v_target: &self.v_target,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ppo::PpoParams;

    #[test]
    fn advantages_are_normalised_to_zero_mean_and_unit_spread() {
        let mut x = vec![1.0, 2.0, 3.0, 6.0];
        normalise_in_place(&mut x);
        let mean: f32 = x.iter().sum::<f32>() / 4.0;
        let var: f32 = x.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 4.0;
        assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-4, "{x:?}");
    }

    /// A rollout of `n` random steps for `nets`, as [`rollout`] would leave it.
    fn random_rollout(ppo: &mut Ppo, n: usize, seed: u64) -> Rollout {
        let (o, a) = (ppo.nets().obs_dim(), ppo.nets().action_dim());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut uniform = |k: usize| -> Vec<f32> {
            (0..k)
                .map(|_| rand::Rng::random_range(&mut rng, -1.0..1.0))
                .collect()
        };
        let obs = uniform(n * o);
        let action = uniform(n * a);
        let advantage = uniform(n);
        let v_target = uniform(n);
        let mu_old = ppo.means(&obs, n);
        let log_sigma_old = ppo.nets().log_std.clone();
        let log_pi_old = log_probs(&action, &mu_old, &log_sigma_old);
        Rollout {
            obs,
            action,
            log_pi_old,
            mu_old,
            log_sigma_old,
            advantage,
            v_target,
            value_mean: 0.0,
        }
    }

    #[test]
    fn epochs_stop_at_the_first_minibatch_past_the_kl_and_keep_the_schedule() {
        let p = PpoConfig {
            epochs: 3,
            minibatch_size: 16,
            lr: 1e-2,
            ..PpoConfig::default()
        };
        let schedule = Schedule {
            kind: crate::LrSchedule::Linear,
            at: 0,
            planned: 1000,
        };
        let nets = PpoNets::seeded(5, &[8], 2, -1.0, 4);
        let run_with = |target_kl: Option<f32>, epochs_n: usize| {
            let mut ppo = Ppo::new(PpoParams::default(), nets.clone(), p.lr);
            let rollout = random_rollout(&mut ppo, 64, 7);
            let p = PpoConfig {
                target_kl,
                epochs: epochs_n,
                ..p.clone()
            };
            let done = epochs(
                &mut ppo,
                &rollout,
                &p,
                schedule,
                &mut ChaCha8Rng::seed_from_u64(1),
                0,
            )
            .unwrap();
            let value: Vec<Vec<f32>> = ppo.nets().value.iter().map(|l| l.w.clone()).collect();
            (done, ppo.nets().log_std.clone(), value)
        };
        let run = |target_kl| run_with(target_kl, 3);
        // The policy after one epoch that stops at its second minibatch: its first step.
        let first_step_only = || run_with(Some(1e-12), 1);
        // No target: every epoch's every minibatch (3 × 64 / 16).
        let (all, _, _) = run(None);
        assert_eq!(
            (all.steps, all.policy_steps, all.stopped_early),
            (12, 12, false)
        );
        // A target no step can stay under: the first step (KL 0, the policy the epochs
        // start from) moves the policy, the second minibatch's KL stops it; the critic
        // goes on through all 12.
        let (tiny, log_std, value) = run(Some(1e-12));
        assert_eq!(
            (tiny.steps, tiny.policy_steps, tiny.stopped_early),
            (12, 1, true)
        );
        assert_ne!(log_std, nets.log_std, "the first step was applied");
        let (_, one_step_log_std, _) = first_step_only();
        assert_eq!(log_std, one_step_log_std, "the policy moved once only");
        let (_, _, all_value) = run(None);
        assert_eq!(
            value, all_value,
            "the critic's steps do not depend on the stop"
        );
        // A target no step reaches changes nothing.
        let (loose, _, _) = run(Some(100.0));
        assert_eq!(
            (loose.steps, loose.policy_steps, loose.stopped_early),
            (12, 12, false)
        );
        assert_eq!(loose.last, all.last);
    }

    /// A PPO run small enough for a unit test that takes every path of the learner's state:
    /// the observation and value normalisers, an early stop on the KL, a linear schedule,
    /// the gradient norm clip and the log σ ceiling.
    fn resume_config() -> Config {
        Config {
            algorithm: armrl_proto::Algorithm::Ppo,
            ppo: Some(PpoConfig {
                hidden: vec![8],
                fragment_steps: 8,
                fragments_per_batch: 4,
                epochs: 3,
                minibatch_size: 8,
                lr: 1e-2,
                target_kl: Some(0.002),
                max_grad_norm: Some(0.5),
                final_log_std: Some(-1.0),
                value_norm_decay: Some(0.9),
                ..PpoConfig::default()
            }),
            normalise_observations: true,
            lr_schedule: crate::LrSchedule::Linear,
            keep_checkpoints: 10,
            ..Config::default()
        }
    }

    fn resume_context() -> RunContext {
        RunContext {
            run_id: "resume-test".into(),
            shape: armrl_proto::ipc::RunShape {
                n_actors: 1,
                step_buffer: 8,
            },
            spec: armrl_proto::EnvSpec {
                obs_dim: 3,
                action_dim: 2,
                frame: armrl_proto::FrameShape::NONE,
            },
            batch_size: 32,
            frame_stack: 1,
            policy_hidden: vec![8],
            policy_encoder: None,
            policy_log_std_bounds: [-5.0, 2.0],
            algorithm: armrl_proto::Algorithm::Ppo,
            fragment_steps: 8,
        }
    }

    /// Replay's answer number `k`: 4 fragments of 8 seeded steps (3 observations, 2
    /// actions, an episode ending in fragment 2).
    fn answer(k: u64) -> (BatchHeader, Vec<f32>) {
        let layout = BatchLayout::on_policy(32, 3, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + k);
        let mut payload: Vec<f32> = (0..layout.len())
            .map(|_| rand::Rng::random_range(&mut rng, -1.0..1.0))
            .collect();
        let [_, _, _, disc, _] = layout.ranges();
        let [logp, end] = layout.behaviour_ranges();
        payload[disc].fill(0.99);
        for v in &mut payload[logp] {
            *v -= 2.0;
        }
        let end_of = |i: usize| f32::from(i == 2 * 8 + 5);
        for (i, v) in payload[end].iter_mut().enumerate() {
            *v = end_of(i);
        }
        let header = BatchHeader {
            batch_size: 32,
            obs_dim: 3,
            action_dim: 2,
            frame_stack: 1,
            behaviour: 1,
            ..BatchHeader::default()
        };
        (header, payload)
    }

    fn train_on(l: &mut PpoLearner<'_>, k: u64) {
        let (header, payload) = answer(k);
        let (rollout, _) = l.prepare(&header, &payload).unwrap().unwrap();
        l.epochs_over(&rollout).unwrap();
    }

    /// Everything a next batch's training reads, as bits: the networks, Adam's moments,
    /// the normalisers, the generator and the counts.
    fn state_of(l: &PpoLearner<'_>) -> (Vec<(String, Vec<u32>)>, ResumeState, CheckpointCounts) {
        let mut t = checkpoint_tensors(l.ppo.nets(), l.norm.as_ref(), l.norm_rows, None);
        l.ppo.optimiser_tensors(&mut t);
        let bits = t
            .into_iter()
            .map(|(k, (_, v))| (k, v.iter().map(|x| x.to_bits()).collect()))
            .collect();
        (bits, ResumeState::of(l), l.progress.counts)
    }

    #[test]
    fn a_resumed_learner_goes_on_bit_for_bit_as_an_uninterrupted_one() {
        let (config, ctx) = (resume_config(), resume_context());
        let dir = std::env::temp_dir().join(format!("armrl-ppo-resume-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let planned = planned_updates(&config.ppo(), 32 * 6);
        let fresh = Resume::default();
        let mut a = PpoLearner::open(&config, &ctx, 1, &dir, &fresh, planned).unwrap();
        for k in 0..3 {
            train_on(&mut a, k);
        }
        assert!(a.early_stops > 0, "the test takes the KL stop's path");
        let path = a.write_checkpoint().unwrap();
        let resume = Resume {
            checkpoint: Some(path.clone()),
            weights_version_floor: 0,
        };
        // Another seed: nothing of the fresh initialisation may leak into the resumed one.
        let mut b = PpoLearner::open(&config, &ctx, 77, &dir, &resume, planned).unwrap();
        assert_eq!(
            state_of(&b),
            state_of(&a),
            "the checkpoint gives back the state"
        );
        for k in 3..6 {
            train_on(&mut a, k);
            train_on(&mut b, k);
            assert_eq!(state_of(&b), state_of(&a), "after batch {k}");
        }

        // A checkpoint missing one of Adam's tensors is refused, naming it.
        let (mut tensors, meta) = params::read_safetensors(&path).unwrap();
        tensors.remove("adam.ppo.value.0.bias.v").unwrap();
        let partial = dir.join("partial.safetensors");
        params::write_safetensors(&partial, &tensors, meta).unwrap();
        let resume = Resume {
            checkpoint: Some(partial),
            weights_version_floor: 0,
        };
        let err = PpoLearner::open(&config, &ctx, 1, &dir, &resume, planned)
            .err()
            .expect("a partial optimiser state is refused")
            .to_string();
        assert!(
            err.contains("adam.ppo.value.0.bias.v") && err.contains("partial.safetensors"),
            "{err}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn planned_updates_count_every_epochs_minibatches() {
        let p = PpoConfig {
            fragment_steps: 100,
            fragments_per_batch: 10,
            epochs: 4,
            minibatch_size: 250,
            ..PpoConfig::default()
        };
        // 10 batches of 1000 steps, 4 epochs of 4 minibatches each.
        assert_eq!(planned_updates(&p, 10_000), 160);
    }

    #[test]
    fn a_checkpoint_gives_back_the_networks_and_refuses_another_shape() {
        let nets = PpoNets::seeded(4, &[8, 8], 2, -0.5, 9);
        let norm = ObsNorm {
            mean: vec![0.5; 4],
            std: vec![2.0; 4],
        };
        let t = checkpoint_tensors(&nets, Some(&norm), 77, None);
        let path = Path::new("ckpt.safetensors");
        let back = nets_from_tensors(&t, PpoNets::seeded(4, &[8, 8], 2, 0.0, 1), path).unwrap();
        assert_eq!(back.log_std, nets.log_std);
        for (a, b) in back
            .policy
            .iter()
            .chain(&back.value)
            .zip(nets.policy.iter().chain(&nets.value))
        {
            assert_eq!((&a.w, &a.b), (&b.w, &b.b));
        }
        assert_eq!(ObsNorm::count_in(&t), 77);
        let other = nets_from_tensors(&t, PpoNets::seeded(4, &[16, 8], 2, 0.0, 1), path);
        let err = other.unwrap_err().to_string();
        assert!(
            err.contains("ppo.policy.0.weight") && err.contains("ckpt.safetensors"),
            "{err}"
        );
    }

    #[test]
    fn acting_reads_a_ppo_checkpoint_as_the_learner_publishes_it() {
        let nets = PpoNets::seeded(4, &[8, 8], 2, -0.5, 9);
        let norm = ObsNorm {
            mean: vec![0.5; 4],
            std: vec![2.0; 4],
        };
        let t = checkpoint_tensors(&nets, Some(&norm), 77, None);
        let dir = std::env::temp_dir().join(format!("armrl-ppo-acting-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ppo-0000000001.safetensors");
        params::write_safetensors(&path, &t, HashMap::new()).unwrap();
        let flat = armrl_policy::checkpoint::load_ppo(&path, 4, &[8, 8], 2).unwrap();
        let published = GaussianPolicy::acting_flat(&nets.policy, &nets.log_std, Some(&norm));
        assert_eq!(flat, published);
        let err = armrl_policy::checkpoint::load_ppo(&path, 4, &[16, 8], 2)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("ppo.policy.0.weight") && err.contains("ppo-0000000001"),
            "{err}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
