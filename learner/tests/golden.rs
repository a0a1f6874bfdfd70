//! Golden test: one SAC update from fixed weights, batch and noise gives the losses and the
//! updated parameters that the PyTorch reference (`../shared/bench/torch_sac_reference.py`,
//! its networks and update unchanged) gives. The expected numbers are
//! `golden/sac_state.json`, written by `golden/sac_state.py` beside this file.
//!
//! Tolerances: losses to 1e-4 relative; parameters to 2e-6 absolute (a first Adam step
//! moves each by at most the learning rate, 3e-4, so this is within 1% of a step).

use armrl_learner::network::{PolicyShape, matrix};
use armrl_learner::params::flatten;
use armrl_learner::sac::{Batch, Sac, SacParams};
use serde_json::Value;

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

/// An MLP's layers as armrl flattens them: per layer the weight [in, out] (PyTorch stores
/// [out, in]), then the bias.
fn mlp_flat(layers: &Value, out: &mut Vec<f32>) {
    for layer in layers.as_array().expect("layers") {
        let w: Vec<Vec<f32>> = layer[0].as_array().unwrap().iter().map(floats).collect();
        let (n_out, n_in) = (w.len(), w[0].len());
        for i in 0..n_in {
            for row in w.iter().take(n_out) {
                out.push(row[i]);
            }
        }
        out.extend(floats(&layer[1]));
    }
}

fn networks(snapshot: &Value) -> [Vec<f32>; 3] {
    let (mut actor, mut critic, mut target) = (Vec::new(), Vec::new(), Vec::new());
    mlp_flat(&snapshot["actor"], &mut actor);
    mlp_flat(&snapshot["q1"], &mut critic);
    mlp_flat(&snapshot["q2"], &mut critic);
    mlp_flat(&snapshot["target_q1"], &mut target);
    mlp_flat(&snapshot["target_q2"], &mut target);
    [actor, critic, target]
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn one_state_update_matches_the_pytorch_reference() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/sac_state.json");
    let g: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let s = &g["shapes"];
    let (obs, act, hidden, b) = (
        s["obs"].as_u64().unwrap() as usize,
        s["act"].as_u64().unwrap() as usize,
        s["hidden"].as_u64().unwrap() as usize,
        s["batch"].as_u64().unwrap() as usize,
    );
    let h = &g["hyper"];
    let lr = h["lr"].as_f64().unwrap();
    let params = SacParams {
        gamma: h["gamma"].as_f64().unwrap() as f32,
        tau: h["tau"].as_f64().unwrap() as f32,
        actor_lr: lr,
        critic_lr: lr,
        alpha_lr: lr,
        init_alpha: 1.0, // log α = 0, as the reference starts
        target_entropy: h["target_entropy"].as_f64().unwrap() as f32,
        encoder_tau: 0.005,
        shared_encoder: true,
    };
    // The reference's policy squashes log σ into [-10, 2].
    let shape = PolicyShape {
        log_std_bounds: [-10.0, 2.0],
        ..PolicyShape::state(obs, &[hidden, hidden], act)
    };
    let mut sac = Sac::new(params, &shape, 0).unwrap();
    let [a0, c0, t0] = networks(&g["before"]);
    sac.load_flat(&a0, &c0, &t0).unwrap();

    let device = sac.device().clone();
    let bt = &g["batch"];
    let blocks = ["obs", "act", "rew", "disc", "next_obs"].map(|k| floats(&bt[k]));
    let batch = Batch::from_slices(
        [&blocks[0], &blocks[1], &blocks[2], &blocks[3], &blocks[4]],
        b,
        obs,
        act,
        &device,
    );
    let noise = (
        matrix(&floats(&g["noise"]["next"]), b, act, &device),
        matrix(&floats(&g["noise"]["current"]), b, act, &device),
    );
    let info = sac.update_with_noise(&batch, Some(noise));

    let l = &g["losses"];
    for (name, got, want) in [
        ("critic", info.critic_loss, &l["critic"]),
        ("actor", info.actor_loss, &l["actor"]),
        (
            "alpha (α-weighted)",
            info.alpha_loss,
            &l["alpha_exp_weighted"],
        ),
        ("mean Q1", info.q_mean, &l["q1_mean"]),
        ("mean log π", info.log_pi_mean, &l["log_pi_mean"]),
    ] {
        let want = want.as_f64().unwrap() as f32;
        eprintln!("{name}: armrl {got}, PyTorch {want}");
        assert!(
            (got - want).abs() <= 1e-4 * want.abs().max(1.0),
            "{name} loss: armrl {got}, PyTorch {want}"
        );
    }

    let [a1, c1, t1] = networks(&g["after"]);
    for (name, got, want) in [
        ("policy", flatten(&sac.acting()), a1),
        ("critics", flatten(sac.critic()), c1),
        ("target critics", flatten(sac.target()), t1),
    ] {
        let d = max_abs_diff(&got, &want);
        eprintln!("{name}: largest parameter difference {d:e}");
        assert!(d <= 2e-6, "{name}: parameters differ by up to {d}");
    }
    let want = g["after"]["log_alpha"].as_f64().unwrap() as f32;
    assert!(
        (sac.log_alpha() - want).abs() <= 2e-6,
        "log α: armrl {}, PyTorch {want}",
        sac.log_alpha()
    );
}
