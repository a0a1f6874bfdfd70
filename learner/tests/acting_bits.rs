//! The acting policies' arithmetic, bit for bit: SAC's squashed Gaussian (state-only and
//! behind the image encoder) and PPO's Gaussian, from fixed weights, observations, frames
//! and noise, as the actors and `armrl eval` act. The hashes were taken before issue 32
//! moved the acting code into a crate of its own, the same under every GEMM path
//! (`ARMRL_GEMM=avx512`, `avx2`, `portable`, on an AMD EPYC with AVX-512); any move or
//! refactor must keep them (an action that changes by one ulp changes a run).

use armrl_learner::network::{ConvSpec, PolicyInference, PolicyShape};
use armrl_learner::ppo::{GaussianPolicy, log_prob};
use armrl_proto::FrameShape;

/// Values in [-scale, scale) from SplitMix64: the same on every machine.
fn pseudo(n: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^= z >> 31;
            ((z >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
        })
        .collect()
}

/// FNV-1a over the values' bits.
fn fnv(values: &[f32]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in values {
        for b in v.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// Mean, log σ and the sampled action, for three observations.
fn sac_outputs(shape: &PolicyShape) -> Vec<f32> {
    let mut p = PolicyInference::new(shape).unwrap();
    p.load_flat(&pseudo(p.param_count(), 1, 0.3)).unwrap();
    let a = shape.action_dim;
    let (mut mean, mut log_std) = (vec![0.0; a], vec![0.0; a]);
    let mut out = Vec::new();
    for i in 0..3 {
        let obs = pseudo(shape.obs_dim, 10 + i, 1.0);
        let frames: Vec<u8> = (0..shape.stack_bytes())
            .map(|j| (j as u64 * 31 + i * 7) as u8)
            .collect();
        let noise = pseudo(a, 20 + i, 2.0);
        p.distribution(&obs, &frames, &mut mean, &mut log_std);
        out.extend_from_slice(&mean);
        out.extend_from_slice(&log_std);
        out.extend(
            mean.iter()
                .zip(&log_std)
                .zip(&noise)
                .map(|((m, s), n)| (m + s.exp() * n).tanh()),
        );
    }
    out
}

#[test]
fn sac_state_policy_acts_as_pinned() {
    let shape = PolicyShape::state(21, &[64, 64], 6);
    let out = sac_outputs(&shape);
    assert_eq!(fnv(&out), 13_738_125_630_708_717_182, "{out:?}");
}

#[test]
fn sac_visual_policy_acts_as_pinned() {
    let shape = PolicyShape {
        conv: Some(ConvSpec {
            channels: 4,
            kernel: 3,
            strides: vec![2, 1],
        }),
        frame: FrameShape {
            width: 12,
            height: 9,
            channels: 3,
        },
        frame_stack: 2,
        ..PolicyShape::state(7, &[16], 3)
    };
    let out = sac_outputs(&shape);
    assert_eq!(fnv(&out), 1_094_721_185_978_210_925, "{out:?}");
}

#[test]
fn ppo_policy_acts_as_pinned() {
    let (obs_dim, action_dim) = (21, 6);
    let mut p = GaussianPolicy::new(obs_dim, &[64, 64], action_dim);
    p.load_flat(&pseudo(p.param_count(), 2, 0.3)).unwrap();
    let (mut mean, mut log_std) = (vec![0.0; action_dim], vec![0.0; action_dim]);
    let mut out = Vec::new();
    for i in 0..3 {
        let obs = pseudo(obs_dim, 30 + i, 1.0);
        let noise = pseudo(action_dim, 40 + i, 2.0);
        p.distribution(&obs, &mut mean, &mut log_std);
        let u: Vec<f32> = mean
            .iter()
            .zip(&log_std)
            .zip(&noise)
            .map(|((m, s), n)| m + s.exp() * n)
            .collect();
        out.extend_from_slice(&mean);
        out.extend_from_slice(&log_std);
        out.extend_from_slice(&u);
        out.push(log_prob(&u, &mean, &log_std));
        out.extend(u.iter().map(|x| x.clamp(-1.0, 1.0)));
    }
    assert_eq!(fnv(&out), 11_723_192_434_247_250_606, "{out:?}");
}
