//! The SAC learner loop: sample requests in flight, one SAC update per batch, weights and
//! statistics out, checkpoints on disk.

use crate::Config;
use crate::algorithm::{FinalLosses, LearnerAlgorithm, Progress};
use crate::checkpoint::{CheckpointCounts, checkpoint_counts, write_checkpoint_as};
use crate::network::PolicyShape;
use crate::normalise::{self, ObsNorm, Running};
use crate::params::{self, ParamsError};
use crate::ports::LearnerPorts;
use crate::role::{LearnerError, LearnerSummary, Resume, port_err};
use crate::sac::{Batch, Sac, UpdateInfo};
use armrl_policy::checkpoint::{POLICY_AVERAGE, acting_on_raw};
use armrl_proto::ipc::MAX_SAMPLE_REQUESTS_IN_FLIGHT;
use armrl_proto::{BatchHeader, BatchLayout, LearnerStats, RunContext, SampleRequest};
use std::path::{Path, PathBuf};

fn write_checkpoint(
    run_dir: &Path,
    tensors: &crate::sac::Tensors,
    config: &Config,
    ctx: &RunContext,
    counts: CheckpointCounts,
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
        counts,
        [("hidden".to_string(), hidden)].into(),
    )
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

/// The SAC learner between its batches: the networks and their optimisers, the observation
/// normaliser, the averaged policy, the counts, and what it reports.
pub(crate) struct SacLearner<'a> {
    config: &'a Config,
    ctx: &'a RunContext,
    run_dir: &'a Path,
    planned_updates: u64,
    shape: PolicyShape,
    sac: Sac,
    device: burn::tensor::Device,
    /// The observation normaliser: the running statistics of every sampled (or inserted)
    /// observation, from the checkpoint on, or from the first batches (which are then not
    /// trained on until the statistics cover `WARMUP_ROWS`).
    norm: Option<ObsNorm>,
    norm_rows: u64,
    /// Sampled statistics are the learner's own; inserted ones come with each batch.
    running: Option<Running>,
    inserted_stats: bool,
    /// The averaged policy that checkpoints carry for evaluation (actors act with the
    /// newest).
    average: Option<PolicyAverage>,
    /// The checkpoint's average, which the first weights' average starts from.
    resumed_average: Option<Vec<f32>>,
    layout_hash: u64,
    param_count: usize,
    expected: BatchLayout,
    last: UpdateInfo,
    progress: Progress,
}

impl<'a> SacLearner<'a> {
    /// Fresh networks, or the checkpoint `resume` names.
    pub fn open(
        config: &'a Config,
        ctx: &'a RunContext,
        seed: u64,
        run_dir: &'a Path,
        resume: &Resume,
        planned_updates: u64,
    ) -> Result<Self, LearnerError> {
        let (obs_dim, action_dim) = (ctx.spec.obs_dim, ctx.spec.action_dim);
        let shape = PolicyShape::of_run(ctx)?;
        let mut sac = Sac::new(config.sac_params(action_dim), &shape, seed)?;
        let mut counts = CheckpointCounts::default();
        let mut norm: Option<ObsNorm> = None;
        let mut norm_rows = 0u64;
        let mut resumed_average: Option<Vec<f32>> = None;
        if let Some(path) = &resume.checkpoint {
            let (tensors, meta) = params::read_safetensors(path)?;
            counts = checkpoint_counts(&meta, path, "armrl-sac")?;
            sac.load_checkpoint(&tensors, path)?;
            norm = ObsNorm::from_tensors(&tensors, obs_dim).map_err(|reason| {
                ParamsError::Checkpoint {
                    path: path.display().to_string(),
                    reason,
                }
            })?;
            norm_rows = ObsNorm::count_in(&tensors);
            resumed_average = tensors
                .get(POLICY_AVERAGE)
                .map(|(_, values)| values.clone());
            tracing::info!(
                "armrl learner: resuming from {} ({} updates, weights v{})",
                path.display(),
                counts.updates,
                counts.weights_version
            );
        }
        counts.weights_version = counts.weights_version.max(resume.weights_version_floor);
        if config.lr_schedule != crate::LrSchedule::Constant {
            tracing::info!(
                "armrl learner: learning rates {:?} over {planned_updates} planned updates",
                config.lr_schedule
            );
        }
        let inserted_stats = config.normalise_observations
            && config.observation_statistics == crate::ObservationStatistics::Inserted;
        let running = (config.normalise_observations && !inserted_stats).then(|| match &norm {
            Some(n) => Running::resume(n, norm_rows),
            None => Running::new(obs_dim),
        });
        let device = sac.device().clone();
        let layout = params::layout(&sac.acting());
        Ok(Self {
            config,
            ctx,
            run_dir,
            planned_updates,
            expected: BatchLayout {
                frame_bytes: ctx.spec.frame.bytes(),
                frame_stack: ctx.frame_stack,
                ..BatchLayout::uniform(config.batch_size, obs_dim, action_dim)
            },
            shape,
            sac,
            device,
            norm,
            norm_rows,
            running,
            inserted_stats,
            average: None,
            resumed_average,
            layout_hash: params::layout_hash(&layout),
            param_count: layout.iter().map(|p| p.numel()).sum(),
            last: UpdateInfo::default(),
            progress: Progress::new(counts, resume.checkpoint.as_deref()),
        })
    }

    /// Publishes the acting network (on raw observations) as the next weights version,
    /// taken after `updates` updates.
    fn publish(&mut self, ports: &LearnerPorts, updates: u64) -> Result<Vec<f32>, LearnerError> {
        self.progress.counts.weights_version += 1;
        let flat = params::flatten(&acting_on_raw(self.sac.acting(), self.norm.as_ref()));
        ports.send_weights(
            &flat,
            self.progress.counts.weights_version,
            self.layout_hash,
            updates,
        )?;
        Ok(flat)
    }

    /// The first weights: version 1 is the initial policy, so actors past `learning_starts`
    /// act with the same untrained policy SAC starts from rather than waiting for the first
    /// update; the average starts from it (or from the checkpoint's).
    fn publish_first(&mut self, ports: &LearnerPorts) -> Result<(), LearnerError> {
        let initial = self.publish(ports, 0)?;
        let c = self.config;
        let resumed_average = self.resumed_average.take();
        self.average = (c.policy_average_updates > 0).then(|| {
            PolicyAverage::new(
                resumed_average
                    .filter(|a| a.len() == initial.len())
                    .unwrap_or(initial),
                c.publish_weights_every as f32 / c.policy_average_updates as f32,
            )
        });
        Ok(())
    }

    /// The training batch of replay's answer: the observation statistics fed, s and s'
    /// normalised, the frames attached; `None` while the normaliser warms up.
    fn batch_of(
        &mut self,
        h: &BatchHeader,
        payload: &[f32],
    ) -> Result<Option<Batch>, LearnerError> {
        let expected = self.expected;
        let got = BatchLayout::of(h);
        if got != expected || payload.len() != expected.len() {
            return Err(LearnerError::BatchShape { got, expected });
        }
        let [obs_r, act_r, rew_r, disc_r, next_r] = expected.ranges();
        let fresh = if let Some(r) = self.running.as_mut() {
            r.add(&payload[obs_r.clone()]);
            self.norm_rows = r.count();
            Some(r.current(normalise::WARMUP_ROWS))
        } else if self.inserted_stats {
            let [mean, std] = expected.obs_stats_ranges();
            self.norm_rows = h.inserts_total;
            Some(ObsNorm::of_inserted(
                &payload[mean],
                &payload[std],
                self.norm_rows,
                normalise::WARMUP_ROWS,
            ))
        } else {
            None
        };
        if let Some(fresh) = fresh {
            let warming = self.norm.is_none();
            self.norm = fresh;
            match &self.norm {
                None => return Ok(None),
                Some(n) if warming => tracing::info!(
                    "armrl learner: observation normaliser from {} rows: mean {:?}, std {:?}",
                    self.norm_rows,
                    n.mean,
                    n.std
                ),
                Some(_) => {}
            }
        }
        // Normalised copies of s and s'; the payload as it is otherwise.
        let normalised = self.norm.as_ref().map(|n| {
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
        let (obs_dim, action_dim) = (self.ctx.spec.obs_dim, self.ctx.spec.action_dim);
        let mut b = Batch::from_slices(
            [
                obs,
                &payload[act_r],
                &payload[rew_r],
                &payload[disc_r],
                next_obs,
            ],
            self.config.batch_size,
            obs_dim,
            action_dim,
            &self.device,
        );
        if self.shape.conv.is_some() {
            let bytes = bytemuck::cast_slice::<f32, u8>(&payload[expected.state_len()..]);
            let n = expected.frames_block_bytes();
            b = b.with_frames(
                &bytes[..n],
                &bytes[n..2 * n],
                self.shape.frame_stack,
                self.shape.frame,
            );
        }
        Ok(Some(b))
    }

    /// One SAC update on `batch`, then what is due: weights to the actors, statistics to
    /// the supervisor, a checkpoint.
    fn update(&mut self, batch: &Batch, ports: &mut LearnerPorts) -> Result<(), LearnerError> {
        let config = self.config;
        self.progress.updating();
        self.sac.set_lr_factor(
            config
                .lr_schedule
                .factor(self.progress.counts.updates, self.planned_updates),
        );
        self.last = self.sac.update(batch);
        self.progress.counts.updates += 1;
        self.progress.counts.samples_total += config.batch_size as u64;
        let (updates, last) = (self.progress.counts.updates, self.last);
        if !(last.critic_loss.is_finite() && last.actor_loss.is_finite() && last.alpha.is_finite())
        {
            return Err(LearnerError::Diverged {
                update: updates,
                info: last,
            });
        }
        if updates.is_multiple_of(config.publish_weights_every) {
            let flat = self.publish(ports, updates)?;
            if let Some(avg) = self.average.as_mut() {
                avg.add(&flat);
            }
        }
        if updates.is_multiple_of(config.stats_every) {
            self.send_stats(ports)?;
        }
        if updates.is_multiple_of(config.checkpoint_every) {
            self.checkpoint(ports);
        }
        Ok(())
    }

    /// The last update's scalars to the supervisor.
    fn send_stats(&mut self, ports: &LearnerPorts) -> Result<(), LearnerError> {
        let updates_per_s = self.progress.stats_rate();
        let (c, last) = (self.progress.counts, self.last);
        ports
            .stats
            .send_copy(LearnerStats {
                updates: c.updates,
                samples_total: c.samples_total,
                weights_version: c.weights_version,
                critic_loss: last.critic_loss,
                actor_loss: last.actor_loss,
                alpha_loss: last.alpha_loss,
                alpha: last.alpha,
                q_mean: last.q_mean,
                log_pi_mean: last.log_pi_mean,
                updates_per_s,
                algorithm: armrl_proto::algorithm::SAC,
            })
            .map_err(|e| port_err("publish stats", e))?;
        Ok(())
    }

    /// Writes a checkpoint (a failure is accounted for and training goes on).
    fn checkpoint(&mut self, ports: &mut LearnerPorts) {
        let written = write_checkpoint(
            self.run_dir,
            &checkpoint_tensors(
                &self.sac,
                self.norm.as_ref(),
                self.norm_rows,
                self.average.as_ref().map(PolicyAverage::values),
            ),
            self.config,
            self.ctx,
            self.progress.counts,
        );
        self.progress.checkpoints.record(written, &mut ports.heart);
    }
}

impl LearnerAlgorithm for SacLearner<'_> {
    type Batch = Batch;
    const REQUESTS_IN_FLIGHT: usize = MAX_SAMPLE_REQUESTS_IN_FLIGHT;
    const ASK_AHEAD: bool = true;
    const IDLE_WITHOUT_REPLAY: Option<std::time::Duration> = None;

    fn param_count(&self) -> usize {
        self.param_count
    }

    fn publish_initial(&mut self, ports: &LearnerPorts) -> Result<(), LearnerError> {
        self.publish_first(ports)
    }

    fn request(&self, seq: u64) -> SampleRequest {
        SampleRequest {
            seq,
            batch_size: self.config.batch_size as u32,
            min_weights_version: 0,
        }
    }

    fn prepare(
        &mut self,
        header: &BatchHeader,
        payload: &[f32],
    ) -> Result<Option<Batch>, LearnerError> {
        self.batch_of(header, payload)
    }

    fn train(&mut self, batch: Batch, ports: &mut LearnerPorts) -> Result<(), LearnerError> {
        self.update(&batch, ports)
    }

    fn progress(&mut self) -> &mut Progress {
        &mut self.progress
    }

    fn finish(mut self, ports: &mut LearnerPorts) -> LearnerSummary {
        self.checkpoint(ports);
        let last = FinalLosses {
            critic_loss: self.last.critic_loss,
            actor_loss: self.last.actor_loss,
            alpha: self.last.alpha,
        };
        self.progress.summary(last, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
