//! End-to-end: the torque-controlled reacher (state variant) through the real pipeline —
//! actor processes stepping the Panda in rapier and rendering its wrist camera for the
//! reward, replay, the burn learner — and its evaluation; and the visual variant, whose
//! frames travel through replay to a conv-encoder learner and back as weights.

use armrl_tests::{eval, read_json, stderr, train_completed};

#[test]
fn a_reacher_run_trains_evaluates_and_reports_its_safety_box() {
    let (runs, dir, summary) = train_completed("smoke-reacher", "reacher");
    assert_eq!(summary["env_steps"], 1500);
    assert_eq!(summary["replay"]["rejected_total"], 0);

    // Every episode is in the CSV with its box exits; the return is the paper's reward
    // (negative early on: the torque penalty dominates a random policy).
    let csv = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let exits = header.iter().position(|h| *h == "box_exits").unwrap();
    let ret = header.iter().position(|h| *h == "return").unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 20, "1500 steps of 75-step episodes");
    for r in &rows {
        let _: u32 = r[exits].parse().unwrap();
        let g: f64 = r[ret].parse().unwrap();
        assert!(g.is_finite() && g < 50.0, "{r:?}");
    }

    let eval = eval(&dir, &["--episodes", "2"]);
    assert!(eval.status.success(), "{}", stderr(&eval));
    let text = String::from_utf8_lossy(&eval.stdout);
    assert!(text.contains("end-effector to target"), "{text}");
    std::fs::remove_dir_all(runs).unwrap();
}

#[test]
fn a_visual_reacher_run_trains_a_conv_encoder_the_actors_run_on_their_frames() {
    let (runs, dir, summary) = train_completed("smoke-reacher-visual", "reacher-visual");
    assert_eq!(summary["env_steps"], 600);
    assert_eq!(summary["replay"]["rejected_total"], 0);
    assert!(
        summary["learner"]["updates"].as_u64().unwrap() > 0,
        "{summary}"
    );

    // The actors took the learner's encoder + policy weights (the same layout) and acted
    // with them on their own frame stacks.
    for id in 0..2 {
        let actor = read_json(&dir.join(format!("roles/actor-{id}.json")));
        assert_eq!(actor["weights_refused"], 0, "{actor}");
        assert!(actor["weights_loaded"].as_u64().unwrap() > 0, "{actor}");
        assert!(actor["policy_steps"].as_u64().unwrap() > 0, "{actor}");
    }

    // The checkpoint holds the encoders beside the MLPs, and evaluation runs the encoder.
    let ckpt = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .max()
        .unwrap();
    let bytes = std::fs::read(&ckpt).unwrap();
    let header = String::from_utf8_lossy(&bytes[8..8 + 4096.min(bytes.len() - 8)]);
    for group in [
        "actor_encoder.",
        "critic_encoder.",
        "target_encoder.",
        "actor.mlp.",
    ] {
        assert!(
            header.contains(group),
            "{group} missing from {}",
            ckpt.display()
        );
    }
    let eval = eval(&dir, &["--episodes", "1"]);
    assert!(eval.status.success(), "{}", stderr(&eval));
    std::fs::remove_dir_all(runs).unwrap();
}
