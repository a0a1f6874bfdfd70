//! Observation normalisation: x̂ = (x − μ) / σ per feature, with μ and σ estimated once from
//! the first observations the learner samples (replay's warm-up, before any update) and then
//! held fixed, so the critics' inputs never drift under them.
//!
//! The pusher's state mixes scales: the object's position in metres (a centimetre is 0.01)
//! beside joint features in [−1, 1]. Normalised, a centimetre of the object becomes a
//! fraction of a unit, which is what a network resolves easily.
//!
//! The actors never see the normaliser: the learner folds it into the policy's first layer
//! before it publishes or evaluates, W' = diag(1/σ) W and b' = b − μᵀ W', so that the folded
//! layer on raw x equals the trained layer on x̂. Weights messages and the actors' inference
//! stay as they are.

use crate::dense::Linear;
use crate::network::Actor;
use crate::sac::Tensors;

/// Rows of observations the statistics are estimated from (obs and next obs of the first
/// batches).
pub const WARMUP_ROWS: usize = 4096;

/// The smallest σ a feature gets: features that hardly vary during warm-up (the object's
/// height, a joint the random policy barely moves) are not blown up.
pub const MIN_STD: f32 = 1e-2;

/// Fixed per-feature mean and standard deviation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsNorm {
    /// μ, one per feature.
    pub mean: Vec<f32>,
    /// σ, one per feature (at least [`MIN_STD`]).
    pub std: Vec<f32>,
}

/// Collects warm-up rows until there are enough to fix the statistics.
#[derive(Debug, Clone)]
pub struct Warmup {
    dim: usize,
    n: usize,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
}

impl Warmup {
    /// No rows yet, for `dim` features.
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            n: 0,
            sum: vec![0.0; dim],
            sum_sq: vec![0.0; dim],
        }
    }

    /// Adds rows (row-major, `dim` each).
    pub fn add(&mut self, rows: &[f32]) {
        for row in rows.chunks_exact(self.dim) {
            for ((s, q), &x) in self.sum.iter_mut().zip(&mut self.sum_sq).zip(row) {
                *s += f64::from(x);
                *q += f64::from(x) * f64::from(x);
            }
            self.n += 1;
        }
    }

    /// The statistics, once at least `rows` rows have been added.
    pub fn finish(&self, rows: usize) -> Option<ObsNorm> {
        if self.n < rows.max(1) {
            return None;
        }
        let n = self.n as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std = self
            .sum_sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| ((q / n - m * m).max(0.0).sqrt() as f32).max(MIN_STD))
            .collect();
        Some(ObsNorm {
            mean: mean.iter().map(|m| *m as f32).collect(),
            std,
        })
    }
}

impl ObsNorm {
    /// Normalises rows of observations (row-major, one feature per column) in place.
    pub fn apply(&self, rows: &mut [f32]) {
        for row in rows.chunks_exact_mut(self.mean.len()) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / s;
            }
        }
    }

    /// Folds the normaliser into `first`, a layer whose inputs `offset..offset + dim` are the
    /// normalised observation (weights [in, out], row-major): afterwards it takes raw ones.
    pub fn fold_into(&self, first: &mut Linear, offset: usize) {
        let out = first.out();
        for (i, (m, s)) in self.mean.iter().zip(&self.std).enumerate() {
            let row = &mut first.w[(offset + i) * out..(offset + i + 1) * out];
            for (w, b) in row.iter_mut().zip(&mut first.b) {
                *w /= s;
                *b -= m * *w;
            }
        }
    }

    /// The acting network for raw observations: `actor` (trained on normalised ones) with
    /// the normaliser folded into its policy's first layer, behind the encoder's features.
    pub fn fold(&self, actor: Actor) -> Actor {
        let mut linears = actor.policy.mlp().linears();
        let Some(first) = linears.first_mut() else {
            return actor;
        };
        let offset = first.w.len() / first.out() - self.mean.len();
        self.fold_into(first, offset);
        Actor {
            encoder: actor.encoder,
            policy: actor.policy.with_host(&linears),
        }
    }

    /// As checkpoint tensors: `obs_norm.mean`, `obs_norm.std`.
    pub fn to_tensors(&self, out: &mut Tensors) {
        let n = vec![self.mean.len()];
        out.insert("obs_norm.mean".into(), (n.clone(), self.mean.clone()));
        out.insert("obs_norm.std".into(), (n, self.std.clone()));
    }

    /// From checkpoint tensors; `None` when the checkpoint has none (a run without
    /// normalisation), an error when they are there but not of `dim` features.
    pub fn from_tensors(tensors: &Tensors, dim: usize) -> Result<Option<Self>, String> {
        match (tensors.get("obs_norm.mean"), tensors.get("obs_norm.std")) {
            (None, None) => Ok(None),
            (Some((sm, mean)), Some((ss, std))) if *sm == [dim] && *ss == [dim] => {
                if std.iter().any(|s| !(s.is_finite() && *s > 0.0))
                    || mean.iter().any(|m| !m.is_finite())
                {
                    return Err("obs_norm holds a non-finite mean or a σ ≤ 0".into());
                }
                Ok(Some(Self {
                    mean: mean.clone(),
                    std: std.clone(),
                }))
            }
            (Some((sm, _)), Some(_)) => Err(format!(
                "obs_norm has {sm:?} features, the observation has {dim}"
            )),
            _ => Err("obs_norm.mean and obs_norm.std must come together".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::{PolicyShape, matrix};
    use burn::tensor::Device;

    #[test]
    fn warmup_statistics_are_the_sample_mean_and_std_with_a_floor() {
        let mut w = Warmup::new(2);
        w.add(&[1.0, 5.0, 3.0, 5.0]);
        assert!(w.finish(3).is_none());
        w.add(&[5.0, 5.0]);
        let n = w.finish(3).unwrap();
        assert_eq!(n.mean, vec![3.0, 5.0]);
        // Population std of 1, 3, 5; the constant feature gets the floor.
        assert!((n.std[0] - (8.0f32 / 3.0).sqrt()).abs() < 1e-6);
        assert_eq!(n.std[1], MIN_STD);
        let mut rows = vec![5.0, 5.0];
        n.apply(&mut rows);
        assert!((rows[0] - 2.0 / n.std[0]).abs() < 1e-6 && rows[1] == 0.0);
    }

    #[test]
    fn the_folded_policy_on_raw_observations_equals_the_policy_on_normalised_ones() {
        let device = Device::flex();
        let shape = PolicyShape::state(5, &[16, 16], 2);
        let actor = Actor::new(&shape, &device);
        let norm = ObsNorm {
            mean: vec![0.1, -2.0, 0.0, 3.0, 0.02],
            std: vec![0.05, 1.5, 1.0, 0.2, MIN_STD],
        };
        let raw = vec![0.12, -1.0, 0.3, 2.9, 0.021, 0.0, -3.0, 1.0, 3.3, 0.019];
        let mut normalised = raw.clone();
        norm.apply(&mut normalised);
        let (m0, s0) = actor.forward(matrix(&normalised, 2, 5, &device), None);
        let folded = norm.fold(actor);
        let (m1, s1) = folded.forward(matrix(&raw, 2, 5, &device), None);
        for (a, b) in [(m0, m1), (s0, s1)] {
            let (a, b) = (
                a.into_data().try_into_vec::<f32>().unwrap(),
                b.into_data().try_into_vec::<f32>().unwrap(),
            );
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-4 * (1.0 + x.abs()), "{a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn checkpoint_tensors_round_trip_and_bad_ones_are_refused() {
        let norm = ObsNorm {
            mean: vec![1.0, 2.0],
            std: vec![0.5, 0.25],
        };
        let mut t = Tensors::new();
        assert_eq!(ObsNorm::from_tensors(&t, 2), Ok(None));
        norm.to_tensors(&mut t);
        assert_eq!(ObsNorm::from_tensors(&t, 2), Ok(Some(norm)));
        assert!(ObsNorm::from_tensors(&t, 3).unwrap_err().contains("3"));
        t.get_mut("obs_norm.std").unwrap().1[0] = 0.0;
        assert!(ObsNorm::from_tensors(&t, 2).is_err());
    }
}
