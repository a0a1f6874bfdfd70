//! armrl replay: the buffer that stores each env step once, the sampler, the FIFO remover and
//! the `SampleToInsertRatio` rate limiter, composed as in Reverb, and the iceoryx2 service
//! around them that actors insert into and the learner samples from.
//!
//! The buffer logic ([`buffer`], [`sampler`], [`rate_limiter`]) is pure and unit-tested
//! without shared memory; [`service`] is the process loop.

#![forbid(unsafe_code)]

pub mod buffer;
mod codec;
pub mod durable;
pub mod log;
pub mod queue;
pub mod rate_limiter;
pub mod sampler;
mod service;
pub mod snapshot;

pub use buffer::NStep;
pub use service::{Persist, ReplayError, ReplaySummary, restore, run};

use serde::{Deserialize, Serialize};

/// The replay section of an experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Steps stored before the oldest is removed (default: `1000000`).
    pub capacity: usize,
    /// Steps inserted before the learner may sample (default: `5000`).
    pub min_size_to_sample: u64,
    /// Target transitions sampled per step inserted; with batch B, `B` means one update per
    /// env step (default: `256.0`).
    pub samples_per_insert: f64,
    /// Allowed deviation from the target, in samples; must be at least the batch size plus
    /// `samples_per_insert` so that one of sampling and inserting is always allowed
    /// (default: `25600.0`, i.e. 100 updates of 256).
    pub error_buffer: f64,
    /// Steps a replay subscriber buffers per actor before that actor waits (default: `1024`).
    pub step_buffer: usize,
    /// How long the service sleeps when a poll found nothing to do, in microseconds
    /// (default: `200`).
    pub idle_sleep_us: u64,
    /// Camera frames stacked per observation in a sampled batch, gathered from each
    /// step's predecessors in its episode (default: `1`; visual tasks only).
    pub frame_stack: usize,
    /// Seconds between snapshots of the buffer to `replay/snapshot.bin` in the run
    /// directory; a restarted replay goes on from the newest and its log, and one is also
    /// written when the run stops, for `armrl train --resume`; with the log, one is also due
    /// once the log since the last holds more than the ring (at least 256 MiB) (default:
    /// `60.0`; `0`: only at the stop and by the log's size).
    /// Actors wait while one is written (the time is in `roles/replay.json`).
    pub snapshot_every_s: f64,
    /// n-step returns: each sampled transition sums the discounted rewards of up to this
    /// many consecutive steps of its episode (γ is the learner's) and bootstraps from the
    /// state after them (default: `1`, the plain transition).
    pub n_step: usize,
    /// The queue table's size limit (PPO runs), in fragments queued or being filled: the
    /// actors wait while it is reached. At least the learner's `fragments_per_batch` plus
    /// the number of actors, so that a full queue always holds a whole batch (default:
    /// `32`).
    pub queue_fragments: usize,
    /// When replay acknowledges a step to its actor (the acknowledgement actors trim the
    /// steps they keep by): `log`, once the step is in replay's write-ahead log on disk
    /// (`replay/log/` in the run directory, synced in groups and truncated by each
    /// snapshot), so a replay killed at any moment comes back with every step it
    /// acknowledged; `none`, once received, so the steps since the last snapshot die with
    /// replay, counted as `lost_total` (default: `log`).
    pub durability: Durability,
    /// The log's group commit: the longest a step waits before its group is written and
    /// synced, in milliseconds (default: `20.0`). Each sync costs the host's I/O path CPU:
    /// at 2 ms (315 syncs/s) the main job ran at 0.85 of its speed without the log, at 20 ms
    /// (47 syncs/s) within noise of it (deploy/results/durability.md). Actors keep their
    /// steps until acknowledged, so a longer wait costs memory (tens of kB), never steps.
    pub log_commit_ms: f64,
}

/// See [`Config::durability`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Durability {
    /// Acknowledged once in the write-ahead log on disk.
    Log,
    /// Acknowledged once received.
    None,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            capacity: 1_000_000,
            min_size_to_sample: 5_000,
            samples_per_insert: 256.0,
            error_buffer: 25_600.0,
            step_buffer: 1024,
            idle_sleep_us: 200,
            frame_stack: 1,
            snapshot_every_s: 60.0,
            n_step: 1,
            queue_fragments: 32,
            durability: Durability::Log,
            log_commit_ms: 20.0,
        }
    }
}

/// A setting of the replay section that is out of range: its key within the section and
/// why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct ConfigError {
    /// The key, relative to the replay section (`capacity`).
    pub key: String,
    /// What is wrong with its value.
    pub message: String,
}

impl Config {
    /// Checks the section for a learner that samples batches of `batch_size` (SAC's):
    /// every value in range, the table large enough for a batch, the rate limiter's band
    /// wide enough that one of sampling and inserting is always allowed.
    pub fn validate(&self, batch_size: usize) -> Result<(), ConfigError> {
        let refuse = |key: &str, message: String| {
            Err(ConfigError {
                key: key.to_string(),
                message,
            })
        };
        if self.capacity < batch_size.max(2) || self.capacity > 100_000_000 {
            return refuse(
                "capacity",
                format!(
                    "{} must be at least learner.batch_size ({batch_size}) and at most 100000000",
                    self.capacity
                ),
            );
        }
        if self.min_size_to_sample == 0 || self.min_size_to_sample > self.capacity as u64 {
            return refuse(
                "min_size_to_sample",
                format!(
                    "{} must be in 1..=replay.capacity ({})",
                    self.min_size_to_sample, self.capacity
                ),
            );
        }
        if !(self.samples_per_insert.is_finite() && self.samples_per_insert > 0.0) {
            return refuse(
                "samples_per_insert",
                format!("{} must be > 0", self.samples_per_insert),
            );
        }
        let band = batch_size as f64 + self.samples_per_insert;
        if !(self.error_buffer.is_finite() && self.error_buffer >= band) {
            return refuse(
                "error_buffer",
                format!(
                    "{} must be at least learner.batch_size + replay.samples_per_insert ({band}), or the rate limiter can block both actors and learner",
                    self.error_buffer
                ),
            );
        }
        if self.frame_stack == 0 || self.frame_stack > 16 {
            return refuse(
                "frame_stack",
                format!("{} is out of range 1..=16", self.frame_stack),
            );
        }
        if self.n_step == 0 || self.n_step > 100 {
            return refuse("n_step", format!("{} is out of range 1..=100", self.n_step));
        }
        if !(self.log_commit_ms.is_finite()
            && self.log_commit_ms > 0.0
            && self.log_commit_ms <= 1000.0)
        {
            return refuse(
                "log_commit_ms",
                format!("{} is out of range (0, 1000]", self.log_commit_ms),
            );
        }
        if self.step_buffer == 0 || self.step_buffer > 1 << 20 {
            return refuse(
                "step_buffer",
                format!("{} is out of range 1..=1048576", self.step_buffer),
            );
        }
        Ok(())
    }

    /// The rate limiter's parameters.
    pub fn rate_limiter(&self) -> rate_limiter::RateLimiterParams {
        rate_limiter::RateLimiterParams {
            min_size_to_sample: self.min_size_to_sample,
            samples_per_insert: self.samples_per_insert,
            error_buffer: self.error_buffer,
        }
    }
}
