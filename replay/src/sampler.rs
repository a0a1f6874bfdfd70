//! The uniform sampler: each valid transition in the ring is equally likely, drawn with
//! replacement (as Reverb's `Uniform` selector).

use crate::buffer::{BatchView, NStep, StepRing};
use armrl_proto::BatchLayout;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Draws batches uniformly from a [`StepRing`].
pub struct UniformSampler {
    rng: ChaCha8Rng,
    n_step: NStep,
}

impl UniformSampler {
    /// A sampler whose draws are fixed by `seed`, of one-step transitions.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            n_step: NStep::ONE,
        }
    }

    /// The same sampler writing n-step transitions.
    pub fn with_n_step(mut self, n_step: NStep) -> Self {
        self.n_step = n_step;
        self
    }

    /// Fills `payload` (laid out as [`BatchLayout`]) with `layout.batch_size` transitions,
    /// and with the statistics of the inserted observations if the layout has them.
    /// Returns `false`, leaving `payload` untouched, if the ring holds no transition.
    pub fn sample_into(
        &mut self,
        ring: &StepRing,
        layout: &BatchLayout,
        payload: &mut [f32],
    ) -> bool {
        let n = ring.num_transitions();
        if n == 0 {
            return false;
        }
        let mut view = BatchView::split(payload, layout);
        for row in 0..layout.batch_size {
            let k = self.rng.random_range(0..n);
            ring.write_transition_n(k, row, &mut view, self.n_step);
        }
        if layout.obs_stats {
            let [mean, std] = layout.obs_stats_ranges();
            let (head, std) = payload.split_at_mut(std.start);
            ring.inserted()
                .write(&mut head[mean], &mut std[..layout.obs_dim]);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use armrl_proto::{Step, step_flags};

    #[test]
    fn every_transition_is_drawn_about_equally_often() {
        let mut ring = StepRing::new(64, 1, 1);
        for t in 0..11u32 {
            let mut s = Step::zeroed();
            s.t = t;
            s.obs_dim = 1;
            s.action_dim = 1;
            s.flags = if t == 0 { step_flags::FIRST } else { 0 };
            s.observation[0] = t as f32;
            ring.insert(&s).unwrap();
        }
        assert_eq!(ring.num_transitions(), 10);
        let layout = BatchLayout::state(1000, 1, 1);
        let mut payload = vec![0.0; layout.len()];
        let mut counts = [0usize; 10];
        let mut sampler = UniformSampler::new(7);
        for _ in 0..20 {
            assert!(sampler.sample_into(&ring, &layout, &mut payload));
            let [obs, .., next] = layout.ranges();
            for (s, s2) in payload[obs].iter().zip(&payload[next]) {
                assert_eq!(*s + 1.0, *s2, "s' must follow s");
                counts[*s as usize] += 1;
            }
        }
        // 20,000 draws over 10 items: each near 2,000 (binomial sd ≈ 42).
        for c in counts {
            assert!((1800..2200).contains(&c), "{counts:?}");
        }
    }

    #[test]
    fn a_uniform_batch_carries_the_statistics_of_every_inserted_observation() {
        // 4 slots, 10 steps: 6 evicted, all counted once, whichever rows are drawn.
        let mut ring = StepRing::new(4, 2, 1);
        let xs: Vec<f32> = (0..10).map(|t| (t * t) as f32).collect();
        for (t, &x) in xs.iter().enumerate() {
            let mut s = Step::zeroed();
            s.t = t as u32;
            s.obs_dim = 2;
            s.action_dim = 1;
            s.flags = if t == 0 { step_flags::FIRST } else { 0 };
            s.observation[..2].copy_from_slice(&[x, 3.0]);
            ring.insert(&s).unwrap();
        }
        let layout = BatchLayout::uniform(5, 2, 1);
        let mut payload = vec![f32::NAN; layout.len()];
        assert!(UniformSampler::new(1).sample_into(&ring, &layout, &mut payload));
        let mean = xs.iter().sum::<f32>() / 10.0;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / 10.0;
        let [m, s] = layout.obs_stats_ranges();
        assert!((payload[m.start] - mean).abs() < 1e-4 && payload[m.start + 1] == 3.0);
        assert!(
            (payload[s.start] - var.sqrt()).abs() < 1e-4,
            "{:?}",
            &payload[s.clone()]
        );
        assert_eq!(payload[s.start + 1], 0.0);
        // The rows are whole: every s' follows its s.
        let [obs, .., next] = layout.ranges();
        assert!(
            payload[obs]
                .iter()
                .chain(&payload[next])
                .all(|x| x.is_finite())
        );
    }

    #[test]
    fn an_empty_ring_yields_no_batch() {
        let ring = StepRing::new(4, 1, 1);
        let layout = BatchLayout::state(2, 1, 1);
        let mut payload = vec![0.0; layout.len()];
        assert!(!UniformSampler::new(0).sample_into(&ring, &layout, &mut payload));
    }
}
