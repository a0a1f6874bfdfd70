//! The learners' updates hold no memory from one update to the next: thousands of updates
//! leave the process's resident set where the first hundred left it.
//!
//! A test binary of its own (one test per process, run one after the other), so that no
//! other test's allocations move the resident set it reads. The bound is loose against the
//! allocator's own noise and tight against the leak it guards: a tracked burn tensor made
//! per SAC update (log α, stepped through burn's module mapper) was kept by burn's autodiff
//! graph until a backward pass that the state learner never runs, ~1.2 KB per update — 12 MB
//! over the 10,000 updates here; the soak's SAC learner grew ~8 MB/s.

use armrl_learner::Config;
use armrl_learner::network::PolicyShape;
use armrl_learner::ppo::{Minibatch, Ppo, PpoNets, PpoParams};
use armrl_learner::sac::{Batch, Sac};

/// The process's resident set in KiB (Linux's /proc/self/status).
fn rss_kib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .expect("VmRSS in /proc/self/status")
}

/// Runs `update` `warm` times, reads the resident set, runs it `n` times more and returns
/// the growth in KiB.
fn growth_kib(warm: usize, n: usize, mut update: impl FnMut()) -> i64 {
    for _ in 0..warm {
        update();
    }
    let before = rss_kib();
    for _ in 0..n {
        update();
    }
    rss_kib() as i64 - before as i64
}

const BOUND_KIB: i64 = 3 * 1024;

#[test]
fn sac_and_ppo_updates_keep_their_memory_flat() {
    // SAC on the state pusher's shapes (21 observations, 6 actions, the soak's [64, 64]).
    let (obs_dim, a_dim, b) = (21, 6, 64);
    let params = Config::default().sac_params(a_dim);
    let shape = PolicyShape::state(obs_dim, &[64, 64], a_dim);
    let mut sac = Sac::new(params, &shape, 1).unwrap();
    let device = sac.device().clone();
    let wave = |n: usize, k: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((i * k % 101) as f32 / 50.0) - 1.0)
            .collect()
    };
    let (obs, act) = (wave(b * obs_dim, 37), wave(b * a_dim, 13));
    let (rew, disc) = (vec![1.0; b], vec![0.99; b]);
    let mut grew = growth_kib(500, 10_000, || {
        let batch = Batch::from_slices([&obs, &act, &rew, &disc, &obs], b, obs_dim, a_dim, &device);
        sac.update(&batch);
    });
    assert!(
        grew < BOUND_KIB,
        "10,000 SAC updates grew the resident set by {grew} KiB"
    );

    // PPO's minibatch step on the same shapes.
    let nets = PpoNets::new(obs_dim, &[64, 64], a_dim, -0.5, &device);
    let mut ppo = Ppo::new(PpoParams::default(), nets, 3e-4);
    let (mu, log_sigma, log_pi) = (wave(b * a_dim, 7), vec![-0.5; a_dim], wave(b, 3));
    let (adv, v_target) = (wave(b, 11), wave(b, 5));
    grew = growth_kib(500, 10_000, || {
        ppo.step(&Minibatch {
            obs: &obs,
            action: &act,
            log_pi_old: &log_pi,
            mu_old: &mu,
            log_sigma_old: &log_sigma,
            advantage: &adv,
            v_target: &v_target,
        });
    });
    assert!(
        grew < BOUND_KIB,
        "10,000 PPO steps grew the resident set by {grew} KiB"
    );
}
