//! Golden tests: one SAC update from fixed weights, batch and noise gives the losses and the
//! updated parameters that the PyTorch reference (`../shared/bench/torch_sac_reference.py`,
//! its networks and update unchanged) gives — for the state networks and for the visual
//! ones (image encoders included). The expected numbers are `golden/sac_state.json` and
//! `golden/sac_visual.json`, written by the scripts of the same names beside this file.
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

/// An encoder's convolutions as armrl flattens them: per layer the weight in PyTorch's own
/// [C_out, C_in, k, k] order, then the bias.
fn conv_flat(layers: &Value, out: &mut Vec<f32>) {
    for layer in layers.as_array().expect("layers") {
        out.extend(floats(&layer[0]));
        out.extend(floats(&layer[1]));
    }
}

fn visual_networks(snapshot: &Value) -> [Vec<f32>; 3] {
    let (mut actor, mut critic, mut target) = (Vec::new(), Vec::new(), Vec::new());
    conv_flat(&snapshot["actor_encoder"], &mut actor);
    mlp_flat(&snapshot["actor"], &mut actor);
    conv_flat(&snapshot["critic_encoder"], &mut critic);
    mlp_flat(&snapshot["q1"], &mut critic);
    mlp_flat(&snapshot["q2"], &mut critic);
    conv_flat(&snapshot["target_encoder"], &mut target);
    mlp_flat(&snapshot["target_q1"], &mut target);
    mlp_flat(&snapshot["target_q2"], &mut target);
    [actor, critic, target]
}

#[test]
fn one_visual_update_matches_the_pytorch_reference() {
    // The reference's visual networks with an encoder each for policy, critics and target
    // critics (armrl's `shared: false`). The critic step and the targets must agree as the
    // state update does. The policy step differs by design: armrl's Q(s, ã) reads the
    // critics' features of s from their step (encoder one Adam step older), where the
    // reference runs the updated encoder again; so its loss is held to 1e-3 and its
    // parameters to a tenth of one Adam step (3e-5).
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/sac_visual.json");
    let g: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let s = &g["shapes"];
    let n = |k: &str| s[k].as_u64().unwrap() as usize;
    let (obs, act, hidden, b, h, w) = (
        n("obs"),
        n("act"),
        n("hidden"),
        n("batch"),
        n("height"),
        n("width"),
    );
    let hy = &g["hyper"];
    let lr = hy["lr"].as_f64().unwrap();
    let params = SacParams {
        gamma: hy["gamma"].as_f64().unwrap() as f32,
        tau: hy["tau"].as_f64().unwrap() as f32,
        actor_lr: lr,
        critic_lr: lr,
        alpha_lr: lr,
        init_alpha: 1.0,
        target_entropy: hy["target_entropy"].as_f64().unwrap() as f32,
        encoder_tau: hy["tau"].as_f64().unwrap() as f32,
        shared_encoder: false,
    };
    let frame = armrl_proto::FrameShape {
        width: w,
        height: h,
        channels: 3,
    };
    let shape = PolicyShape {
        conv: Some(armrl_learner::network::ConvSpec {
            channels: 32,
            kernel: 3,
            strides: vec![2, 2, 2, 1],
        }),
        frame,
        frame_stack: 1,
        log_std_bounds: [-10.0, 2.0],
        ..PolicyShape::state(obs, &[hidden, hidden], act)
    };
    let mut sac = Sac::new(params, &shape, 0).unwrap();
    let [a0, c0, t0] = visual_networks(&g["before"]);
    sac.load_flat(&a0, &c0, &t0).unwrap();

    let device = sac.device().clone();
    let bt = &g["batch"];
    let blocks = ["obs", "act", "rew", "disc", "next_obs"].map(|k| floats(&bt[k]));
    let bytes = |k: &str| -> Vec<u8> { floats(&bt[k]).iter().map(|&v| v as u8).collect() };
    let batch = Batch::from_slices(
        [&blocks[0], &blocks[1], &blocks[2], &blocks[3], &blocks[4]],
        b,
        obs,
        act,
        &device,
    )
    .with_frames(&bytes("frames"), &bytes("next_frames"), 1, frame);
    let noise = (
        matrix(&floats(&g["noise"]["next"]), b, act, &device),
        matrix(&floats(&g["noise"]["current"]), b, act, &device),
    );
    let info = sac.update_with_noise(&batch, Some(noise));

    let l = &g["losses"];
    for (name, got, want, tol) in [
        ("critic", info.critic_loss, &l["critic"], 1e-4),
        ("mean Q1", info.q_mean, &l["q1_mean"], 1e-4),
        ("actor", info.actor_loss, &l["actor"], 1e-3),
        ("mean log π", info.log_pi_mean, &l["log_pi_mean"], 1e-4),
    ] {
        let want = want.as_f64().unwrap() as f32;
        eprintln!("{name}: armrl {got}, PyTorch {want}");
        assert!(
            (got - want).abs() <= tol * want.abs().max(1.0),
            "{name} loss: armrl {got}, PyTorch {want}"
        );
    }
    let [a1, c1, t1] = visual_networks(&g["after"]);
    // Parameters whose reference gradient is numerically zero (below 1e-7: dead ReLUs, and
    // the last convolution's bias, to which the spatial softmax is invariant) take an Adam
    // step of arbitrary sign in any implementation; the others are compared.
    let ga = &g["grad_abs"];
    let mut critic_g = Vec::new();
    conv_flat(&ga["critic_encoder"], &mut critic_g);
    mlp_flat(&ga["q1"], &mut critic_g);
    mlp_flat(&ga["q2"], &mut critic_g);
    let mut actor_g = Vec::new();
    conv_flat(&ga["actor_encoder"], &mut actor_g);
    mlp_flat(&ga["actor"], &mut actor_g);
    let conditioned = |grad: &[f32], v: Vec<f32>| -> Vec<f32> {
        assert_eq!(grad.len(), v.len());
        v.into_iter()
            .zip(grad)
            .map(|(x, &g)| if g > 1e-7 { x } else { 0.0 })
            .collect()
    };
    let skipped = critic_g
        .iter()
        .chain(&actor_g)
        .filter(|&&g| g <= 1e-7)
        .count();
    eprintln!(
        "{skipped} of {} parameters have a gradient below 1e-7",
        critic_g.len() + actor_g.len()
    );
    for (name, got, want, grad, tol) in [
        (
            "critics and their encoder",
            flatten(sac.critic()),
            c1,
            &critic_g,
            2e-6,
        ),
        (
            "target critics and their encoder",
            flatten(sac.target()),
            t1,
            &critic_g,
            2e-6,
        ),
        (
            "policy and its encoder",
            flatten(&sac.acting()),
            a1,
            &actor_g,
            3e-5,
        ),
    ] {
        let d = max_abs_diff(&conditioned(grad, got), &conditioned(grad, want));
        eprintln!("{name}: largest parameter difference {d:e}");
        assert!(d <= tol, "{name}: parameters differ by up to {d}");
    }
}
