//! What the learner loop ([`crate::service`]) drives, whichever the algorithm: a
//! [`LearnerAlgorithm`] turns replay's batches into updates, weights, statistics and
//! checkpoints, and keeps its counts in a [`Progress`].

use crate::checkpoint::{CheckpointCounts, Checkpoints};
use crate::ports::LearnerPorts;
use crate::role::{LearnerError, LearnerSummary};
use armrl_proto::{BatchHeader, SampleRequest};
use std::path::Path;
use std::time::Instant;

/// One learning algorithm as the learner loop drives it: open (in the algorithm's own
/// `open`), [`Self::publish_initial`], then for each answer of replay
/// [`Self::prepare`] and [`Self::train`], and at the end [`Self::finish`].
pub(crate) trait LearnerAlgorithm {
    /// A batch as the algorithm trains on it, copied out of replay's shared memory.
    type Batch;

    /// Sample requests kept in flight, so replay prepares the next batch during an update.
    const REQUESTS_IN_FLIGHT: usize;

    /// Whether the next request may be sent before the batch in hand is trained on. SAC's
    /// requests do not depend on its state; PPO's name the oldest weights version its
    /// batch may come from, which the batch in hand moves on.
    const ASK_AHEAD: bool;

    /// With no request in flight (replay not there yet, or restarting), sleep this long
    /// without refreshing the weights service; `None`: idle as when waiting for a batch.
    const IDLE_WITHOUT_REPLAY: Option<std::time::Duration>;

    /// Values in a weights message.
    fn param_count(&self) -> usize;

    /// The first weights (version 1 of a fresh learner: the untrained policy), so actors
    /// act before the first update.
    fn publish_initial(&mut self, ports: &LearnerPorts) -> Result<(), LearnerError>;

    /// Replay's sample request number `seq`.
    fn request(&self, seq: u64) -> SampleRequest;

    /// The training batch of replay's answer; `None` when the answer only fed the
    /// observation statistics (a normaliser warming up).
    fn prepare(
        &mut self,
        header: &BatchHeader,
        payload: &[f32],
    ) -> Result<Option<Self::Batch>, LearnerError>;

    /// Trains on `batch`, then does what is due: weights to the actors, statistics to the
    /// supervisor, a checkpoint.
    fn train(&mut self, batch: Self::Batch, ports: &mut LearnerPorts) -> Result<(), LearnerError>;

    /// The counts and clocks.
    fn progress(&mut self) -> &mut Progress;

    /// The final checkpoint and the summary.
    fn finish(self, ports: &mut LearnerPorts) -> LearnerSummary;
}

/// A learner's counts and clocks, the same for every algorithm: what it has done (the
/// checkpoint's counts), its checkpoints, when it started updating, and how long it waited.
#[derive(Debug)]
pub(crate) struct Progress {
    /// Updates, samples and the newest weights version, from the checkpoint on.
    pub counts: CheckpointCounts,
    /// The checkpoints written.
    pub checkpoints: Checkpoints,
    /// Seconds spent waiting for a batch from replay.
    pub waiting_s: f64,
    first_update: Option<Instant>,
    /// Since the last statistics: when, and the updates then.
    stats_clock: (Instant, u64),
    /// The updates of the checkpoint resumed from (0 for a fresh learner): a resumed
    /// learner's rates count its own updates, not the checkpoint's.
    resumed_updates: u64,
}

/// The last update's scalars a [`LearnerSummary`] reports.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct FinalLosses {
    pub critic_loss: f32,
    pub actor_loss: f32,
    pub alpha: f32,
}

impl Progress {
    /// Going on from `counts` (a fresh learner's are zero), the checkpoint `resumed` having
    /// been loaded, if any.
    pub fn new(counts: CheckpointCounts, resumed: Option<&Path>) -> Self {
        Self {
            counts,
            checkpoints: Checkpoints::new(resumed),
            waiting_s: 0.0,
            first_update: None,
            stats_clock: (Instant::now(), counts.updates),
            resumed_updates: counts.updates,
        }
    }

    /// Marks the start of updating (the first call counts).
    pub fn updating(&mut self) {
        self.first_update.get_or_insert_with(Instant::now);
    }

    /// Updates per second since the previous call (or the start); restarts that clock.
    pub fn stats_rate(&mut self) -> f32 {
        let (t0, u0) = self.stats_clock;
        let dt = t0.elapsed().as_secs_f64().max(1e-9);
        let updates = self.counts.updates;
        self.stats_clock = (Instant::now(), updates);
        ((updates - u0) as f64 / dt) as f32
    }

    /// The updates this learner made (not the checkpoint's it went on from).
    pub fn own_updates(&self) -> u64 {
        self.counts.updates - self.resumed_updates
    }

    /// The summary: the counts, the mean rate from the first update to now, the
    /// checkpoints and `last`.
    pub fn summary(self, last: FinalLosses, early_stops: Option<u64>) -> LearnerSummary {
        let c = self.counts;
        let own = self.own_updates();
        let updates_per_s = self
            .first_update
            .map_or(0.0, |t| own as f64 / t.elapsed().as_secs_f64().max(1e-9));
        LearnerSummary {
            updates: c.updates,
            samples_total: c.samples_total,
            weights_version: c.weights_version,
            updates_per_s,
            checkpoint: self.checkpoints.newest,
            checkpoint_failures: self.checkpoints.failures,
            checkpoint_error: self.checkpoints.error,
            critic_loss: last.critic_loss,
            actor_loss: last.actor_loss,
            alpha: last.alpha,
            waiting_s: self.waiting_s,
            early_stops,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_learner_counts_its_own_updates_in_its_rates() {
        let counts = CheckpointCounts {
            updates: 1_000_000,
            ..CheckpointCounts::default()
        };
        let mut p = Progress::new(counts, None);
        p.counts.updates += 10;
        assert_eq!(p.own_updates(), 10);
        assert_eq!(
            p.stats_clock.1, 1_000_000,
            "the statistics' clock starts at the checkpoint"
        );
        let _ = p.stats_rate();
        assert_eq!(p.stats_clock.1, 1_000_010, "and moves on with each report");
        let s = p.summary(FinalLosses::default(), Some(3));
        assert_eq!(
            (s.updates, s.updates_per_s, s.early_stops),
            (1_000_010, 0.0, Some(3))
        );
    }
}
