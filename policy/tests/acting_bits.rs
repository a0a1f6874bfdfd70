//! The acting policies' arithmetic, bit for bit: SAC's squashed Gaussian (state-only and
//! behind the image encoder) and PPO's Gaussian, from fixed weights, observations, frames
//! and noise, through [`Acting`] as the actors and `armrl eval` act. The hashes were taken before issue 32
//! moved the acting code into a crate of its own, the same under every GEMM path
//! (`ARMRL_GEMM=avx512`, `avx2`, `portable`, on an AMD EPYC with AVX-512); any move or
//! refactor must keep them (an action that changes by one ulp changes a run). The visual
//! policy's has two since issue 36 made the convolutions implicit GEMMs on the AVX2 and
//! AVX-512 paths (each output a fused multiply-add per tap in tap order, the same bits on
//! both): those paths' own, and the portable path's (im2col and the `gemm` crate), which is
//! the one from before.

use armrl_policy::Acting;
use armrl_policy::network::{ConvSpec, PolicyShape};
use armrl_proto::{Algorithm, FrameShape};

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
    let mut p = Acting::new(Algorithm::Sac, shape).unwrap();
    p.load_flat(&pseudo(p.param_count(), 1, 0.3)).unwrap();
    let mut action = vec![0.0; shape.action_dim];
    let mut out = Vec::new();
    for i in 0..3 {
        let obs = pseudo(shape.obs_dim, 10 + i, 1.0);
        let frames: Vec<u8> = (0..shape.stack_bytes())
            .map(|j| (j as u64 * 31 + i * 7) as u8)
            .collect();
        let mut noise = pseudo(shape.action_dim, 20 + i, 2.0).into_iter();
        let mut next = || noise.next().unwrap();
        let log_prob = p.draw(&obs, &frames, Some(&mut next), &mut action);
        assert_eq!(log_prob, 0.0);
        let (mean, log_std) = p.last_distribution();
        out.extend_from_slice(mean);
        out.extend_from_slice(log_std);
        out.extend_from_slice(&action);
        let mut clipped = vec![9.0; action.len()];
        assert_eq!(p.env_action(&action, &mut clipped), action);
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
    let kernel = armrl_policy::gemm::kernel();
    let pinned = if armrl_policy::implicit::supported(kernel) {
        14_684_245_687_767_737_471
    } else {
        1_094_721_185_978_210_925
    };
    assert_eq!(fnv(&out), pinned, "{} path: {out:?}", kernel.name());
}

#[test]
fn ppo_policy_acts_as_pinned() {
    let shape = PolicyShape::state(21, &[64, 64], 6);
    let mut p = Acting::new(Algorithm::Ppo, &shape).unwrap();
    p.load_flat(&pseudo(p.param_count(), 2, 0.3)).unwrap();
    let (mut u, mut clipped) = (vec![0.0; 6], vec![0.0; 6]);
    let mut out = Vec::new();
    for i in 0..3 {
        let obs = pseudo(shape.obs_dim, 30 + i, 1.0);
        let mut noise = pseudo(shape.action_dim, 40 + i, 2.0).into_iter();
        let mut next = || noise.next().unwrap();
        let log_prob = p.draw(&obs, &[], Some(&mut next), &mut u);
        let (mean, log_std) = p.last_distribution();
        out.extend_from_slice(mean);
        out.extend_from_slice(log_std);
        out.extend_from_slice(&u);
        out.push(log_prob);
        out.extend_from_slice(p.env_action(&u, &mut clipped));
    }
    assert_eq!(fnv(&out), 11_723_192_434_247_250_606, "{out:?}");
}
