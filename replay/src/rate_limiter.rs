//! Reverb's `SampleToInsertRatio` rate limiter: keeps the number of transitions sampled per
//! step inserted near a target, so the learner neither overfits a small buffer nor falls
//! behind the actors.
//!
//! With `diff = inserts · samples_per_insert − samples`, Reverb allows
//! - an insert while `diff + samples_per_insert ≤ max_diff`, and
//! - a sample of `n` transitions once `inserts ≥ min_size_to_sample` and while
//!   `diff − n ≥ min_diff`,
//!
//! where `min_diff = samples_per_insert · min_size_to_sample − error_buffer` and
//! `max_diff = samples_per_insert · min_size_to_sample + error_buffer`. So after the initial
//! fill, `samples / inserts` stays within `error_buffer` samples of `samples_per_insert`.
//! Inserts beyond the limit are never refused here (a step that arrived is stored): actors in
//! simulation mode read [`SampleToInsertRatio::insert_credit`] and wait while it is ≤ 0.

/// Configuration of [`SampleToInsertRatio`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimiterParams {
    /// Steps that must have been inserted before the first sample.
    pub min_size_to_sample: u64,
    /// Target ratio of transitions sampled to steps inserted.
    pub samples_per_insert: f64,
    /// Allowed deviation, in samples, of `diff` from its target.
    pub error_buffer: f64,
}

/// The limiter's counters.
#[derive(Debug, Clone)]
pub struct SampleToInsertRatio {
    params: RateLimiterParams,
    inserts: u64,
    samples: u64,
}

impl SampleToInsertRatio {
    /// A limiter with no inserts and no samples.
    pub fn new(params: RateLimiterParams) -> Self {
        Self {
            params,
            inserts: 0,
            samples: 0,
        }
    }

    /// A limiter that goes on from `inserts` and `samples` (a restored replay).
    pub fn resume(params: RateLimiterParams, inserts: u64, samples: u64) -> Self {
        Self {
            params,
            inserts,
            samples,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &RateLimiterParams {
        &self.params
    }

    fn target(&self) -> f64 {
        self.params.samples_per_insert * self.params.min_size_to_sample as f64
    }

    fn min_diff(&self) -> f64 {
        self.target() - self.params.error_buffer
    }

    fn max_diff(&self) -> f64 {
        self.target() + self.params.error_buffer
    }

    /// `inserts · samples_per_insert − samples`.
    pub fn diff(&self) -> f64 {
        self.inserts as f64 * self.params.samples_per_insert - self.samples as f64
    }

    /// Steps inserted.
    pub fn inserts(&self) -> u64 {
        self.inserts
    }

    /// Transitions sampled.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// May another step be inserted without leaving the band?
    pub fn can_insert(&self) -> bool {
        self.diff() + self.params.samples_per_insert <= self.max_diff()
    }

    /// How many more steps may be inserted now (≤ 0 means: wait).
    pub fn insert_credit(&self) -> i64 {
        let room = self.max_diff() - self.diff();
        if self.params.samples_per_insert <= 0.0 {
            return i64::MAX;
        }
        (room / self.params.samples_per_insert).floor() as i64
    }

    /// May `n` transitions be sampled now?
    pub fn can_sample(&self, n: u64) -> bool {
        self.inserts >= self.params.min_size_to_sample && self.diff() - n as f64 >= self.min_diff()
    }

    /// Counts one inserted step.
    pub fn on_insert(&mut self) {
        self.inserts += 1;
    }

    /// Counts `n` sampled transitions.
    pub fn on_sample(&mut self, n: u64) {
        self.samples += n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limiter(min_size: u64, spi: f64, error: f64) -> SampleToInsertRatio {
        SampleToInsertRatio::new(RateLimiterParams {
            min_size_to_sample: min_size,
            samples_per_insert: spi,
            error_buffer: error,
        })
    }

    #[test]
    fn nothing_is_sampled_before_min_size() {
        let mut l = limiter(10, 4.0, 64.0);
        for _ in 0..9 {
            assert!(l.can_insert());
            l.on_insert();
            assert!(!l.can_sample(1));
        }
        l.on_insert();
        assert!(l.can_sample(1));
    }

    #[test]
    fn inserts_are_held_back_once_samples_lag_by_the_error_buffer() {
        let mut l = limiter(10, 4.0, 8.0);
        // max_diff = 48: inserts stop at 12 (diff 48) without samples.
        let mut n = 0;
        while l.can_insert() {
            l.on_insert();
            n += 1;
        }
        assert_eq!(n, 12);
        assert_eq!(l.insert_credit(), 0);
        l.on_sample(4);
        assert!(l.can_insert());
        assert_eq!(l.insert_credit(), 1);
    }

    #[test]
    fn alternating_until_blocked_keeps_the_ratio_within_the_error_buffer() {
        let (spi, error) = (32.0, 96.0);
        let mut l = limiter(100, spi, error);
        let batch = 32;
        for _ in 0..100_000 {
            if l.can_sample(batch) {
                l.on_sample(batch);
            } else if l.can_insert() {
                l.on_insert();
            } else {
                panic!(
                    "deadlock at inserts {} samples {}",
                    l.inserts(),
                    l.samples()
                );
            }
            if l.inserts() >= 100 {
                let target = spi * 100.0;
                assert!((l.diff() - target).abs() <= error + spi.max(batch as f64));
            }
        }
        let ratio = l.samples() as f64 / l.inserts() as f64;
        assert!((ratio - spi).abs() / spi < 0.05, "ratio {ratio}");
    }
}
