//! Golden tests: one SAC update from fixed weights, batch and noise gives the losses and the
//! updated parameters that the PyTorch reference (`learner/tests/golden/torch_sac_reference.py`,
//! its networks and update unchanged) gives — for the state networks and for the visual
//! ones (image encoders included). The expected numbers are `golden/sac_state.json` and
//! `golden/sac_visual.json`, written by the scripts of the same names beside this file.
//! Likewise two PPO steps (`golden/ppo.json`, from `golden/ppo.py`, a PyTorch PPO written
//! for this test: the paper's loss, separate MLPs, a free log σ, one Adam).
//!
//! Tolerances: losses to 1e-4 relative; parameters to 2e-6 absolute (a first Adam step
//! moves each by at most the learning rate, 3e-4, so this is within 1% of a step).

use armrl_learner::dense::HostLinear;
use armrl_learner::network::{PolicyShape, matrix};
use armrl_learner::params::flatten;
use armrl_learner::ppo::{Minibatch, Ppo, PpoNets, PpoParams};
use armrl_learner::sac::{Batch, Sac, SacParams};
use burn::tensor::{Device, Tensor};
use serde_json::Value;

fn golden(file: &str) -> Value {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(file);
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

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

/// An encoder's convolutions as armrl flattens them: per layer the weight in PyTorch's own
/// [C_out, C_in, k, k] order, then the bias. Nothing for a network without one.
fn conv_flat(layers: &Value, out: &mut Vec<f32>) {
    for layer in layers.as_array().into_iter().flatten() {
        out.extend(floats(&layer[0]));
        out.extend(floats(&layer[1]));
    }
}

/// Policy, critics and target critics of a snapshot, each in armrl's flattening order
/// (its encoder, if any, first).
fn networks(snapshot: &Value) -> [Vec<f32>; 3] {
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

fn dim(g: &Value, key: &str) -> usize {
    g["shapes"][key].as_u64().unwrap() as usize
}

/// The reference's hyper-parameters; log α starts at 0, as the reference's does.
fn sac_params(g: &Value, shared_encoder: bool) -> SacParams {
    let h = &g["hyper"];
    let lr = h["lr"].as_f64().unwrap();
    let tau = h["tau"].as_f64().unwrap() as f32;
    SacParams {
        gamma: h["gamma"].as_f64().unwrap() as f32,
        tau,
        actor_lr: lr,
        critic_lr: lr,
        alpha_lr: lr,
        init_alpha: 1.0,
        target_entropy: h["target_entropy"].as_f64().unwrap() as f32,
        encoder_tau: tau,
        shared_encoder,
    }
}

/// The reference's state blocks of the batch, and its two noise draws (a' first, then ã).
fn batch_and_noise(g: &Value, device: &Device) -> (Batch, (Tensor<2>, Tensor<2>)) {
    let (obs, act, b) = (dim(g, "obs"), dim(g, "act"), dim(g, "batch"));
    let bt = &g["batch"];
    let blocks = ["obs", "act", "rew", "disc", "next_obs"].map(|k| floats(&bt[k]));
    let batch = Batch::from_slices(
        [&blocks[0], &blocks[1], &blocks[2], &blocks[3], &blocks[4]],
        b,
        obs,
        act,
        device,
    );
    let noise = (
        matrix(&floats(&g["noise"]["next"]), b, act, device),
        matrix(&floats(&g["noise"]["current"]), b, act, device),
    );
    (batch, noise)
}

fn assert_loss(name: &str, got: f32, want: &Value, tol: f32) {
    let want = want.as_f64().unwrap() as f32;
    eprintln!("{name}: armrl {got}, PyTorch {want}");
    assert!(
        (got - want).abs() <= tol * want.abs().max(1.0),
        "{name} loss: armrl {got}, PyTorch {want}"
    );
}

fn assert_params(name: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len());
    let d = got
        .iter()
        .zip(want)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max);
    eprintln!("{name}: largest parameter difference {d:e}");
    assert!(d <= tol, "{name}: parameters differ by up to {d}");
}

#[test]
fn one_state_update_matches_the_pytorch_reference() {
    let g = golden("sac_state.json");
    // The reference's policy squashes log σ into [-10, 2].
    let shape = PolicyShape {
        log_std_bounds: [-10.0, 2.0],
        ..PolicyShape::state(
            dim(&g, "obs"),
            &[dim(&g, "hidden"), dim(&g, "hidden")],
            dim(&g, "act"),
        )
    };
    let mut sac = Sac::new(sac_params(&g, true), &shape, 0).unwrap();
    let [a0, c0, t0] = networks(&g["before"]);
    sac.load_flat(&a0, &c0, &t0).unwrap();
    let (batch, noise) = batch_and_noise(&g, &sac.device().clone());
    let info = sac.update_with_noise(&batch, Some(noise));

    let l = &g["losses"];
    assert_loss("critic", info.critic_loss, &l["critic"], 1e-4);
    assert_loss("actor", info.actor_loss, &l["actor"], 1e-4);
    assert_loss(
        "alpha (α-weighted)",
        info.alpha_loss,
        &l["alpha_exp_weighted"],
        1e-4,
    );
    assert_loss("mean Q1", info.q_mean, &l["q1_mean"], 1e-4);
    assert_loss("mean log π", info.log_pi_mean, &l["log_pi_mean"], 1e-4);

    let [a1, c1, t1] = networks(&g["after"]);
    assert_params("policy", &flatten(&sac.acting()), &a1, 2e-6);
    assert_params("critics", &flatten(&sac.critic()), &c1, 2e-6);
    assert_params("target critics", &flatten(&sac.target()), &t1, 2e-6);
    let want = g["after"]["log_alpha"].as_f64().unwrap() as f32;
    assert!(
        (sac.log_alpha() - want).abs() <= 2e-6,
        "log α: armrl {}, PyTorch {want}",
        sac.log_alpha()
    );
}

#[test]
fn one_visual_update_matches_the_pytorch_reference() {
    // The reference's visual networks with an encoder each for policy, critics and target
    // critics (armrl's `shared: false`). The critic step and the targets must agree as the
    // state update does. The policy step differs by design: armrl's Q(s, ã) reads the
    // critics' features of s from their step (encoder one Adam step older), where the
    // reference runs the updated encoder again; so its loss is held to 1e-3 and its
    // parameters to a tenth of one Adam step (3e-5).
    let g = golden("sac_visual.json");
    let frame = armrl_proto::FrameShape {
        width: dim(&g, "width"),
        height: dim(&g, "height"),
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
        ..PolicyShape::state(
            dim(&g, "obs"),
            &[dim(&g, "hidden"), dim(&g, "hidden")],
            dim(&g, "act"),
        )
    };
    let mut sac = Sac::new(sac_params(&g, false), &shape, 0).unwrap();
    let [a0, c0, t0] = networks(&g["before"]);
    sac.load_flat(&a0, &c0, &t0).unwrap();
    let (batch, noise) = batch_and_noise(&g, &sac.device().clone());
    let bytes = |k: &str| -> Vec<u8> { floats(&g["batch"][k]).iter().map(|&v| v as u8).collect() };
    let batch = batch.with_frames(&bytes("frames"), &bytes("next_frames"), 1, frame);
    let info = sac.update_with_noise(&batch, Some(noise));

    let l = &g["losses"];
    assert_loss("critic", info.critic_loss, &l["critic"], 1e-4);
    assert_loss("mean Q1", info.q_mean, &l["q1_mean"], 1e-4);
    assert_loss("actor", info.actor_loss, &l["actor"], 1e-3);
    assert_loss("mean log π", info.log_pi_mean, &l["log_pi_mean"], 1e-4);

    let [a1, c1, t1] = networks(&g["after"]);
    // Parameters whose reference gradient is numerically zero (below 1e-7: dead ReLUs, and
    // the last convolution's bias, to which the spatial softmax is invariant) take an Adam
    // step of arbitrary sign in any implementation; the others are compared. The critics'
    // gradients mask the target critics too (Polyak-averaged from them).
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
            flatten(&sac.critic()),
            c1,
            &critic_g,
            2e-6,
        ),
        (
            "target critics and their encoder",
            flatten(&sac.target()),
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
        assert_params(name, &conditioned(grad, got), &conditioned(grad, want), tol);
    }
}

/// An MLP's layers from the JSON (PyTorch's [out, in] weights into armrl's [in, out]).
fn host_layers(layers: &Value) -> Vec<HostLinear> {
    layers
        .as_array()
        .expect("layers")
        .iter()
        .map(|layer| {
            let mut flat = Vec::new();
            mlp_flat(&Value::Array(vec![layer.clone()]), &mut flat);
            let b = floats(&layer[1]);
            HostLinear {
                w: flat[..flat.len() - b.len()].to_vec(),
                b,
            }
        })
        .collect()
}

fn ppo_nets(snapshot: &Value) -> PpoNets {
    PpoNets {
        policy: host_layers(&snapshot["policy"]),
        log_std: floats(&snapshot["log_std"]),
        value: host_layers(&snapshot["value"]),
    }
}

fn assert_layers(name: &str, got: &[HostLinear], want: &[HostLinear], tol: f32) {
    for (n, (g, w)) in got.iter().zip(want).enumerate() {
        assert_params(&format!("{name} layer {n} weights"), &g.w, &w.w, tol);
        assert_params(&format!("{name} layer {n} biases"), &g.b, &w.b, tol);
    }
}

#[test]
fn two_ppo_steps_match_the_pytorch_reference() {
    let g = golden("ppo.json");
    let h = &g["hyper"];
    let f = |k: &str| h[k].as_f64().unwrap() as f32;
    let params = PpoParams {
        clip_epsilon: f("clip_epsilon"),
        kl_beta: f("kl_beta"),
        entropy_coef: f("entropy_coef"),
        value_coef: f("value_coef"),
        ..PpoParams::default()
    };
    let mut ppo = Ppo::new(params, ppo_nets(&g["before"]), h["lr"].as_f64().unwrap());
    let steps = g["steps"].as_array().unwrap();
    for (k, (mb, want)) in g["minibatches"]
        .as_array()
        .unwrap()
        .iter()
        .zip(steps)
        .enumerate()
    {
        let d = [
            "obs",
            "action",
            "log_pi_old",
            "mu_old",
            "log_sigma_old",
            "advantage",
            "v_target",
        ]
        .map(|key| floats(&mb[key]));
        let info = ppo.step(&Minibatch {
            obs: &d[0],
            action: &d[1],
            log_pi_old: &d[2],
            mu_old: &d[3],
            log_sigma_old: &d[4],
            advantage: &d[5],
            v_target: &d[6],
        });
        for (key, got) in [
            ("loss", info.loss),
            ("l_clip", info.l_clip),
            ("kl", info.kl),
            ("entropy", info.entropy),
            ("value_loss", info.value_loss),
            ("clip_fraction", info.clip_fraction),
        ] {
            assert_loss(&format!("step {k} {key}"), got, &want[key], 1e-4);
        }
    }
    // Two Adam steps of 3e-4 move a parameter by at most 6e-4: 2e-6 is within 1 % of them.
    let want = ppo_nets(&g["after"]);
    let got = ppo.nets();
    assert_layers("policy", &got.policy, &want.policy, 2e-6);
    assert_params("log σ", &got.log_std, &want.log_std, 2e-6);
    assert_layers("value", &got.value, &want.value, 2e-6);
}
