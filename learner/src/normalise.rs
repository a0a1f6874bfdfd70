//! Observation normalisation: x̂ = (x − μ) / σ per feature, with μ and σ the running mean and
//! standard deviation of every observation the learner samples, or of every observation
//! inserted into replay (`learner.observation_statistics`: replay counts them and sends
//! them with each batch). Training starts once the first [`WARMUP_ROWS`] have been seen;
//! after that the statistics move only as slowly as a mean over millions of rows does. (Statistics fixed from the random warm-up alone were
//! tried first: the warm-up barely moves the joints, their σ came out at 0.02–0.2, and a
//! policy that later turned a joint by a radian fed the critics inputs of 50 and made one
//! of two seeds diverge.)
//!
//! The pusher's state mixes scales: the object's position in metres (a centimetre is 0.01)
//! beside joint features in [−1, 1]. Normalised, a centimetre of the object becomes a
//! fraction of a unit, which is what a network resolves easily.
//!
//! The actors never see the normaliser: the learner folds it into the policy's first layer
//! before it publishes or evaluates, W' = diag(1/σ) W and b' = b − μᵀ W', so that the folded
//! layer on raw x equals the trained layer on x̂. Weights messages and the actors' inference
//! stay as they are.

pub use armrl_policy::norm::{MIN_STD, ObsNorm};

use crate::params::Tensors;

/// Observations seen before the first update (the batches that bring them train nothing).
pub const WARMUP_ROWS: u64 = 4096;

/// The running statistics: count, mean and sum of squared deviations per feature, merged a
/// batch at a time (Chan et al.'s parallel form of Welford's update, in f64).
#[derive(Debug, Clone)]
pub struct Running {
    n: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl Running {
    /// No rows yet, for `dim` features.
    pub fn new(dim: usize) -> Self {
        Self {
            n: 0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    /// Goes on from `norm` over `count` rows (a checkpoint's).
    pub fn resume(norm: &ObsNorm, count: u64) -> Self {
        let n = count as f64;
        Self {
            n: count,
            mean: norm.mean.iter().map(|&m| f64::from(m)).collect(),
            m2: norm
                .std
                .iter()
                .map(|&s| f64::from(s) * f64::from(s) * n)
                .collect(),
        }
    }

    /// Rows seen.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// Adds rows (row-major, one feature per column).
    pub fn add(&mut self, rows: &[f32]) {
        let dim = self.mean.len();
        let nb = (rows.len() / dim) as f64;
        if nb == 0.0 {
            return;
        }
        let n = self.n as f64;
        for f in 0..dim {
            let column = rows.chunks_exact(dim).map(|r| f64::from(r[f]));
            let mean_b = column.clone().sum::<f64>() / nb;
            let m2_b: f64 = column.map(|x| (x - mean_b) * (x - mean_b)).sum();
            let delta = mean_b - self.mean[f];
            let total = n + nb;
            self.mean[f] += delta * nb / total;
            self.m2[f] += m2_b + delta * delta * n * nb / total;
        }
        self.n += nb as u64;
    }

    /// The exact state, bit for bit (a checkpoint's `ppo_resume`: the f32 mean and σ of
    /// [`ObsNorm`] would not give back the same sums).
    pub fn to_bits(&self) -> RunningBits {
        RunningBits {
            n: self.n,
            mean: self.mean.iter().map(|x| x.to_bits()).collect(),
            m2: self.m2.iter().map(|x| x.to_bits()).collect(),
        }
    }

    /// The state [`Self::to_bits`] gave, for `dim` features.
    pub fn from_bits(bits: &RunningBits, dim: usize) -> Result<Self, String> {
        if bits.mean.len() != dim || bits.m2.len() != dim {
            return Err(format!(
                "the observation statistics have {} / {} features, the run's observations {dim}",
                bits.mean.len(),
                bits.m2.len()
            ));
        }
        Ok(Self {
            n: bits.n,
            mean: bits.mean.iter().map(|b| f64::from_bits(*b)).collect(),
            m2: bits.m2.iter().map(|b| f64::from_bits(*b)).collect(),
        })
    }

    /// The statistics now, once at least `rows` rows have been added.
    pub fn current(&self, rows: u64) -> Option<ObsNorm> {
        if self.n < rows.max(1) {
            return None;
        }
        let n = self.n as f64;
        Some(ObsNorm {
            mean: self.mean.iter().map(|m| *m as f32).collect(),
            std: self
                .m2
                .iter()
                .map(|m2| ((m2 / n).sqrt() as f32).max(MIN_STD))
                .collect(),
        })
    }
}

/// [`Running`]'s state as bits: the count, and each feature's mean and sum of squared
/// deviations as `f64::to_bits`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RunningBits {
    /// Rows.
    pub n: u64,
    /// Means.
    pub mean: Vec<u64>,
    /// Sums of squared deviations.
    pub m2: Vec<u64>,
}

/// Value-target normalisation (MAPPO's `ValueNorm`, without PopArt's output rescaling): the
/// critic learns (V^target − m) / s, with m and s² a debiased exponential moving average of
/// the targets' mean and second moment, one update per batch; GAE takes the critic's
/// outputs back to returns, V = m + s·v̂. The returns of the pusher fall from about −60 to
/// −5 over a run; normalised, the critic's targets keep a unit scale throughout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValueNorm {
    decay: f64,
    mean: f64,
    mean_sq: f64,
    /// 1 − decay^batches: the moving averages' weight, which debiases them.
    weight: f64,
}

/// The smallest s [`ValueNorm`] divides by.
pub const VALUE_MIN_STD: f64 = 1e-2;

impl ValueNorm {
    /// No batches yet: the identity until the first [`Self::update`].
    pub fn new(decay: f64) -> Self {
        Self {
            decay,
            mean: 0.0,
            mean_sq: 0.0,
            weight: 0.0,
        }
    }

    /// The same averages, going on with `decay` (a resumed run's configured one).
    pub fn with_decay(self, decay: f64) -> Self {
        Self { decay, ..self }
    }

    /// Folds one batch of value targets (returns) into the averages.
    pub fn update(&mut self, targets: &[f32]) {
        if targets.is_empty() {
            return;
        }
        let n = targets.len() as f64;
        let mean_b = targets.iter().map(|x| f64::from(*x)).sum::<f64>() / n;
        let sq_b = targets.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>() / n;
        let d = self.decay;
        self.mean = d * self.mean + (1.0 - d) * mean_b;
        self.mean_sq = d * self.mean_sq + (1.0 - d) * sq_b;
        self.weight = d * self.weight + (1.0 - d);
    }

    /// (m, s) now; (0, 1) before the first batch.
    pub fn stats(&self) -> (f64, f64) {
        if self.weight <= 0.0 {
            return (0.0, 1.0);
        }
        let mean = self.mean / self.weight;
        let var = (self.mean_sq / self.weight - mean * mean).max(0.0);
        (mean, var.sqrt().max(VALUE_MIN_STD))
    }

    /// Returns to the critic's scale, in place: (x − m) / s.
    pub fn normalise(&self, x: &mut [f32]) {
        let (m, s) = self.stats();
        for v in x {
            *v = ((f64::from(*v) - m) / s) as f32;
        }
    }

    /// The critic's outputs to returns, in place: m + s·x.
    pub fn denormalise(&self, x: &mut [f32]) {
        let (m, s) = self.stats();
        for v in x {
            *v = (m + s * f64::from(*v)) as f32;
        }
    }

    /// The averages' exact state, `f64::to_bits` of (mean, mean², weight); the decay is the
    /// run's.
    pub fn to_bits(&self) -> [u64; 3] {
        [self.mean, self.mean_sq, self.weight].map(f64::to_bits)
    }

    /// The averages [`Self::to_bits`] gave, going on with `decay`.
    pub fn from_bits(bits: [u64; 3], decay: f64) -> Self {
        let [mean, mean_sq, weight] = bits.map(f64::from_bits);
        Self {
            decay,
            mean,
            mean_sq,
            weight,
        }
    }

    /// Into checkpoint tensors (`value_norm`: decay, mean, mean², weight).
    pub fn to_tensors(&self, out: &mut Tensors) {
        let v = [self.decay, self.mean, self.mean_sq, self.weight];
        out.insert(
            "value_norm".into(),
            (vec![4], v.iter().map(|x| *x as f32).collect()),
        );
    }

    /// From checkpoint tensors; `None` when the checkpoint has none.
    pub fn from_tensors(tensors: &Tensors) -> Result<Option<Self>, String> {
        match tensors.get("value_norm") {
            None => Ok(None),
            Some((shape, v)) if *shape == [4] && v.iter().all(|x| x.is_finite()) => {
                let [decay, mean, mean_sq, weight] = [v[0], v[1], v[2], v[3]].map(f64::from);
                Ok(Some(Self {
                    decay,
                    mean,
                    mean_sq,
                    weight,
                }))
            }
            Some((shape, _)) => Err(format!(
                "value_norm has shape {shape:?} or a non-finite value; it needs 4 finite values"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exact_state_gives_back_the_same_statistics_bit_for_bit() {
        let mut r = Running::new(2);
        r.add(&[0.1, -3.0, 0.7, 2.5, 1e-3, 9.0]);
        let back = Running::from_bits(&r.to_bits(), 2).unwrap();
        let (mut a, mut b) = (r.clone(), back);
        a.add(&[0.3, 0.2]);
        b.add(&[0.3, 0.2]);
        assert_eq!(a.to_bits(), b.to_bits());
        assert!(
            Running::from_bits(&r.to_bits(), 3)
                .unwrap_err()
                .contains("2 / 2 features")
        );
        let mut v = ValueNorm::new(0.99);
        v.update(&[-12.5, -3.25, 7.0]);
        assert_eq!(ValueNorm::from_bits(v.to_bits(), 0.99), v);
    }

    #[test]
    fn value_norm_is_the_identity_first_then_the_targets_moments() {
        let mut vn = ValueNorm::new(0.9);
        let mut x = vec![-3.0, 5.0];
        vn.normalise(&mut x);
        assert_eq!(x, vec![-3.0, 5.0]);
        // One batch: debiased, its own mean and spread.
        vn.update(&[-10.0, -20.0, -30.0]);
        let (m, s) = vn.stats();
        assert!((m + 20.0).abs() < 1e-9 && (s - (200.0f64 / 3.0).sqrt()).abs() < 1e-9);
        let mut y = vec![-20.0, -30.0];
        vn.normalise(&mut y);
        vn.denormalise(&mut y);
        assert!(
            (y[0] + 20.0).abs() < 1e-4 && (y[1] + 30.0).abs() < 1e-4,
            "{y:?}"
        );
        // Later batches move it at the decay's rate.
        vn.update(&[0.0, 0.0, 0.0]);
        let (m2, _) = vn.stats();
        // (0.9·0.1·(−20) + 0.1·0) / (1 − 0.81)
        assert!((m2 - (-1.8 / 0.19)).abs() < 1e-9, "{m2}");
        let mut t = Tensors::new();
        vn.to_tensors(&mut t);
        let back = ValueNorm::from_tensors(&t).unwrap().unwrap();
        let (mb, sb) = back.stats();
        let (ma, sa) = vn.stats();
        assert!((mb - ma).abs() < 1e-4 && (sb - sa).abs() < 1e-4);
        assert_eq!(ValueNorm::from_tensors(&Tensors::new()).unwrap(), None);
    }

    #[test]
    fn inserted_statistics_wait_for_the_warm_up_and_keep_the_floor() {
        assert_eq!(ObsNorm::of_inserted(&[1.0], &[2.0], 10, 11), None);
        let n = ObsNorm::of_inserted(&[1.0, -2.0], &[2.0, 0.0], 11, 11).unwrap();
        assert_eq!((n.mean, n.std), (vec![1.0, -2.0], vec![2.0, MIN_STD]));
    }

    #[test]
    fn running_statistics_are_the_sample_mean_and_std_with_a_floor() {
        let mut w = Running::new(2);
        w.add(&[1.0, 5.0, 3.0, 5.0]);
        assert!(w.current(3).is_none());
        w.add(&[5.0, 5.0]);
        let n = w.current(3).unwrap();
        assert_eq!(n.mean, vec![3.0, 5.0]);
        // Population std of 1, 3, 5; the constant feature gets the floor.
        assert!((n.std[0] - (8.0f32 / 3.0).sqrt()).abs() < 1e-6);
        assert_eq!(n.std[1], MIN_STD);
        let mut rows = vec![5.0, 5.0];
        n.apply(&mut rows);
        assert!((rows[0] - 2.0 / n.std[0]).abs() < 1e-6 && rows[1] == 0.0);
        // Batches merged one at a time give the statistics of all rows at once, and a
        // resumed accumulator goes on as the original does.
        let rows: Vec<f32> = (0..40).map(|i| ((i * 7) % 13) as f32 * 0.3).collect();
        let mut whole = Running::new(2);
        whole.add(&rows);
        let mut parts = Running::new(2);
        for chunk in rows.chunks(6) {
            parts.add(chunk);
        }
        let (a, b) = (whole.current(1).unwrap(), parts.current(1).unwrap());
        for (x, y) in a.mean.iter().zip(&b.mean).chain(a.std.iter().zip(&b.std)) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
        let mut resumed = Running::resume(&a, whole.count());
        resumed.add(&[100.0, -100.0]);
        whole.add(&[100.0, -100.0]);
        let (a, b) = (whole.current(1).unwrap(), resumed.current(1).unwrap());
        for (x, y) in a.mean.iter().zip(&b.mean).chain(a.std.iter().zip(&b.std)) {
            assert!((x - y).abs() < 1e-3 * (1.0 + x.abs()), "{a:?} vs {b:?}");
        }
    }
}
