//! End-to-end: the torque-controlled reacher (state variant) through the real pipeline —
//! actor processes stepping the Panda in rapier and rendering its wrist camera for the
//! reward, replay, the burn learner — and its evaluation; and the visual variant, whose
//! frames travel through replay to a conv-encoder learner and back as weights.

use armrl_tests::{eval, read_json, read_summary, stderr, train_completed};

#[test]
fn a_reacher_run_trains_evaluates_and_reports_its_safety_box() {
    let (runs, dir, summary) = train_completed("smoke-reacher", "reacher");
    assert_eq!(summary.env_steps, 1500);
    assert_eq!(summary.replay["rejected_total"], 0);

    // Every episode is in the CSV with its box exits; the return is the paper's reward
    // (negative early on: the torque penalty dominates a random policy).
    let rows = armrl_run::records::episodes(&dir).unwrap();
    assert_eq!(rows.len(), 20, "1500 steps of 75-step episodes");
    for r in &rows {
        assert!(
            r.episode_return.is_finite() && r.episode_return < 50.0,
            "{r:?}"
        );
    }

    // An exit is a physics step from inside the box to outside: at most every other one of
    // a 75-step episode's 300 (4 per control step).
    for r in &rows {
        assert!(r.box_exits <= 150, "{r:?}");
    }

    let eval = eval(&dir, &["--episodes", "2"]);
    assert!(eval.status.success(), "{}", stderr(&eval));
    let text = String::from_utf8_lossy(&eval.stdout);
    assert!(text.contains("end-effector to target"), "{text}");
    assert!(text.contains("safety box exits per episode"), "{text}");
    let report = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with("eval-") && name.ends_with(".json")
        })
        .expect("an eval-*.json report");
    let report = read_json(&report);
    let exits = report["box_exits_per_episode"].as_f64().unwrap();
    assert!((0.0..=150.0).contains(&exits), "{report}");
    std::fs::remove_dir_all(runs).unwrap();
}

#[test]
fn a_visual_reacher_run_trains_a_conv_encoder_the_actors_run_on_their_frames() {
    let (runs, dir, summary) = train_completed("smoke-reacher-visual", "reacher-visual");
    assert_eq!(summary.env_steps, 600);
    assert_eq!(summary.replay["rejected_total"], 0);
    assert!(
        summary.learner["updates"].as_u64().unwrap() > 0,
        "{summary:?}"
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
    // safetensors: an 8-byte length, then the JSON header naming every tensor.
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = String::from_utf8_lossy(&bytes[8..8 + n]);
    for group in [
        "actor_encoder.",
        "critic_encoder.",
        "target_encoder.",
        "actor.mlp.",
        "adam.critic.encoder.",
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

/// The `eval-*.mcap` of a run directory.
fn eval_recording(dir: &std::path::Path) -> std::path::PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with("eval-") && name.ends_with(".mcap")
        })
        .expect("armrl eval wrote a recording")
}

#[test]
fn evaluation_episodes_are_recorded_as_mcap_that_foxglove_reads_even_when_killed() {
    let (runs, dir, _) = train_completed("smoke-reacher", "reacher-mcap");
    let out = eval(&dir, &["--episodes", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let path = eval_recording(&dir);

    // Read with the plain mcap reader: schemas and topics, then every message.
    let read = armrl_tests::read_mcap(&path);
    assert!(read.complete);
    let want = [
        ("/camera/image", "foxglove.RawImage", "protobuf"),
        ("/episode", "armrl.Episode", "json"),
        ("/joint_states", "foxglove.JointStates", "protobuf"),
        ("/scene", "foxglove.SceneUpdate", "protobuf"),
        ("/step", "armrl.Step", "json"),
        ("/tf", "foxglove.FrameTransforms", "protobuf"),
    ];
    let want: Vec<(String, String, String)> = want
        .iter()
        .map(|(a, b, c)| (a.to_string(), b.to_string(), c.to_string()))
        .collect();
    assert_eq!(read.channels, want);
    // Two 75-step episodes: the first observation and every step, on every per-step topic;
    // the scene's primitives once per episode.
    for topic in ["/tf", "/joint_states", "/camera/image", "/step"] {
        assert_eq!(read.count(topic), 152, "{topic}: {:?}", read.counts);
    }
    assert_eq!(read.count("/scene"), 2, "{:?}", read.counts);
    assert_eq!(read.count("/episode"), 2);
    let step = read.last_json("/step");
    for key in ["reward", "reward_target", "reward_torque", "distance_m"] {
        assert!(step[key].as_f64().unwrap().is_finite(), "{key}: {step}");
    }

    // The wrist camera's frame decodes to 160 x 90 rgb8 by the schema's own field numbers.
    let (schema, data) = &read.first["/camera/image"];
    assert_eq!(
        armrl_tests::raw_image(schema, data),
        (160, 90, "rgb8".into(), 160 * 90 * 3)
    );

    // An evaluation killed mid-way leaves a file whose finished chunks read back.
    std::fs::remove_file(&path).unwrap();
    let mut child = armrl_tests::KillOnDrop(
        std::process::Command::new(armrl_tests::armrl_bin())
            .arg("eval")
            .arg(&dir)
            .args(["--episodes", "100000"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    // Killed once more than the two episodes above are in finished chunks of the file
    // (the same name: the same checkpoint).
    armrl_tests::wait_until(
        "the evaluation's recording holds more than 152 messages",
        std::time::Duration::from_secs(120),
        || path.exists() && armrl_tests::read_mcap(&path).counts.values().sum::<usize>() > 152,
    );
    child.0.kill().unwrap();
    child.0.wait().unwrap();
    let killed = armrl_tests::read_mcap(&path);
    let read: usize = killed.counts.values().sum();
    assert!(
        read > 152,
        "only {read} messages read back from the killed recording"
    );
    std::fs::remove_dir_all(runs).unwrap();
}

#[test]
fn a_training_run_leaves_a_run_mcap_with_the_arms_the_camera_and_learner_statistics() {
    // Both actors record every third episode: episodes 0, 3, 6 and 9 of 10 each; the
    // recorder keeps nothing in memory, so that every instant goes through its spool file.
    let runs = armrl_tests::scratch("run-mcap");
    let text = std::fs::read_to_string(
        armrl_tests::workspace().join("deploy/experiments/smoke-reacher.yaml"),
    )
    .unwrap()
        + "\nrecord:\n  every_episodes: 3\n  actors: 2\n  memory_mb: 0\n";
    let experiment = runs.join("smoke-reacher.yaml");
    std::fs::write(&experiment, text).unwrap();
    let out = armrl_tests::train(&experiment, &runs.join("runs"));
    assert!(out.status.success(), "{}", stderr(&out));
    let dir = armrl_tests::only_run_dir(&runs.join("runs"), "smoke-reacher");
    let summary = read_summary(&dir);
    let recorder = &summary.recorder;
    assert!(summary.recorder_failure.is_none(), "{summary:?}");

    let read = armrl_tests::read_mcap(&dir.join("run.mcap"));
    assert!(read.complete, "the recorder finished its file");
    let mut want = Vec::new();
    for prefix in ["", "/actor1"] {
        for (topic, schema, encoding) in [
            ("/camera/image", "foxglove.RawImage", "protobuf"),
            ("/joint_states", "foxglove.JointStates", "protobuf"),
            ("/scene", "foxglove.SceneUpdate", "protobuf"),
            ("/step", "armrl.Step", "json"),
            ("/tf", "foxglove.FrameTransforms", "protobuf"),
        ] {
            want.push((format!("{prefix}{topic}"), schema.into(), encoding.into()));
        }
    }
    want.push(("/episode".into(), "armrl.Episode".into(), "json".into()));
    want.push((
        "/learner".into(),
        "armrl.SacLearnerStats".into(),
        "json".into(),
    ));
    want.sort();
    assert_eq!(read.channels, want);

    // Every recorded instant the actors delivered is in the file, on every per-step topic;
    // with none dropped, that is 4 episodes of 76 instants per actor.
    let actors = &summary.actors;
    let field = |a: &serde_json::Value, k: &str| a[k].as_u64().unwrap();
    let delivered: u64 = actors
        .iter()
        .map(|a| field(a, "frames_sent") - field(a, "frames_dropped"))
        .sum();
    assert_eq!(field(recorder, "frames"), delivered, "{summary:?}");
    assert_eq!(field(recorder, "frames_rejected"), 0);
    assert_eq!(field(recorder, "episodes_skipped"), 0, "{recorder}");
    assert_eq!(field(recorder, "frames_skipped"), 0, "{recorder}");
    // Through the spool, which is gone at the end: each instant's image and more.
    assert!(
        field(recorder, "spooled_bytes") >= delivered * 160 * 90 * 3,
        "{recorder}"
    );
    assert_eq!(field(recorder, "backlog_peak_bytes"), 0, "{recorder}");
    assert!(!dir.join("run.mcap.spool").exists());
    for (i, prefix) in ["", "/actor1"].iter().enumerate() {
        let a = &actors[i];
        assert_eq!(field(a, "episodes_recorded"), 4, "{a}");
        assert_eq!(field(a, "frames_sent"), 4 * 76, "{a}");
        let n = (field(a, "frames_sent") - field(a, "frames_dropped")) as usize;
        for topic in ["/tf", "/joint_states", "/camera/image", "/step"] {
            assert_eq!(
                read.count(&format!("{prefix}{topic}")),
                n,
                "{:?}",
                read.counts
            );
        }
        // The primitives with each episode's first frame (one per episode, unless a first
        // frame was among the dropped).
        let scenes = read.count(&format!("{prefix}/scene"));
        if field(a, "frames_dropped") == 0 {
            assert_eq!(scenes, 4, "{:?}", read.counts);
        } else {
            assert!(scenes <= 4, "{:?}", read.counts);
        }
        let (schema, data) = &read.first[&format!("{prefix}/camera/image")];
        assert_eq!(
            armrl_tests::raw_image(schema, data),
            (160, 90, "rgb8".into(), 160 * 90 * 3)
        );
    }
    // Actor 1's arm is drawn beside actor 0's, under a root of its own.
    let tf1 = &read.first["/actor1/tf"].1;
    assert!(tf1.windows(12).any(|w| w == b"actor1/world"));

    // Every episode, and the learner's statistics with replay's size and the policy lag.
    assert_eq!(read.count("/episode"), 20);
    assert_eq!(field(recorder, "episodes"), 20);
    assert!(read.count("/learner") >= 3, "{:?}", read.counts);
    assert_eq!(
        read.count("/learner") as u64,
        field(recorder, "learner_stats")
    );
    let learner = read.last_json("/learner");
    for key in [
        "critic_loss",
        "actor_loss",
        "alpha",
        "q_mean",
        "updates_per_s",
        "replay_size",
        "policy_lag",
    ] {
        assert!(
            learner[key].as_f64().is_some_and(f64::is_finite),
            "{key}: {learner}"
        );
    }
    let episode = read.last_json("/episode");
    for key in ["return", "final_distance_m", "policy_lag", "actor_id"] {
        assert!(
            episode[key].as_f64().is_some_and(f64::is_finite),
            "{key}: {episode}"
        );
    }
    std::fs::remove_dir_all(runs).unwrap();
}
