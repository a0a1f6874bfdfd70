//! A fixed observation normaliser, x̂ = (x − μ) / σ per feature, as checkpoints hold it, and
//! its folding into a policy's first layer: the learner trains on normalised observations
//! (`armrl_learner::normalise` keeps the running statistics), the actors act on raw ones
//! with the normaliser folded in, W' = diag(1/σ) W and b' = b − μᵀ W', so that the folded
//! layer on raw x equals the trained layer on x̂.

use crate::dense::HostLinear;
use crate::network::Actor;
use crate::params::Tensors;

/// The smallest σ a feature gets: features that hardly vary (the object's height, a joint the
/// policy barely moves) are not blown up.
pub const MIN_STD: f32 = 1e-2;

/// Fixed per-feature mean and standard deviation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsNorm {
    /// μ, one per feature.
    pub mean: Vec<f32>,
    /// σ, one per feature (at least [`MIN_STD`]).
    pub std: Vec<f32>,
}

impl ObsNorm {
    /// The statistics replay sends with a batch (the mean and σ of the `count` observations
    /// inserted so far), once `count` reaches `rows`; σ at least [`MIN_STD`].
    pub fn of_inserted(mean: &[f32], std: &[f32], count: u64, rows: u64) -> Option<Self> {
        (count >= rows.max(1)).then(|| Self {
            mean: mean.to_vec(),
            std: std.iter().map(|s| s.max(MIN_STD)).collect(),
        })
    }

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
    pub fn fold_into(&self, first: &mut HostLinear, offset: usize) {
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

    /// As checkpoint tensors: `obs_norm.mean`, `obs_norm.std` and `obs_norm.count` (the
    /// rows they are over, so that a restarted learner goes on with them).
    pub fn to_tensors(&self, count: u64, out: &mut Tensors) {
        let n = vec![self.mean.len()];
        out.insert("obs_norm.mean".into(), (n.clone(), self.mean.clone()));
        out.insert("obs_norm.std".into(), (n, self.std.clone()));
        out.insert("obs_norm.count".into(), (vec![1], vec![count as f32]));
    }

    /// The rows a checkpoint's statistics are over (0 if it does not say).
    pub fn count_in(tensors: &Tensors) -> u64 {
        tensors
            .get("obs_norm.count")
            .and_then(|(_, v)| v.first())
            .map_or(0, |c| c.max(0.0) as u64)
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
        norm.to_tensors(12_288, &mut t);
        assert_eq!(ObsNorm::from_tensors(&t, 2), Ok(Some(norm)));
        assert_eq!(ObsNorm::count_in(&t), 12_288);
        assert!(ObsNorm::from_tensors(&t, 3).unwrap_err().contains("3"));
        t.get_mut("obs_norm.std").unwrap().1[0] = 0.0;
        assert!(ObsNorm::from_tensors(&t, 2).is_err());
    }
}
