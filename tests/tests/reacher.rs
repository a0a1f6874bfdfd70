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
    let buf = std::fs::read(&path).unwrap();

    // Read with the plain mcap reader: schemas and topics, then every message.
    let summary = mcap::Summary::read(&buf)
        .unwrap()
        .expect("a finished file has a summary");
    let mut topics: Vec<(String, String, String)> = summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().expect("every channel has a schema");
            (c.topic.clone(), s.name.clone(), c.message_encoding.clone())
        })
        .collect();
    topics.sort();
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
    assert_eq!(topics, want);
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    let mut image = None;
    let mut last_step = None;
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        match m.channel.topic.as_str() {
            "/camera/image" if image.is_none() => {
                let schema = m.channel.schema.as_ref().unwrap();
                image = Some((schema.data.to_vec(), m.data.to_vec()));
            }
            "/step" => last_step = Some(m.data.to_vec()),
            _ => {}
        }
    }
    // Two 75-step episodes: the first observation and every step, on every per-step topic.
    for topic in ["/tf", "/scene", "/joint_states", "/camera/image", "/step"] {
        assert_eq!(counts.get(topic), Some(&152), "{topic}: {counts:?}");
    }
    assert_eq!(counts.get("/episode"), Some(&2));
    let step: serde_json::Value = serde_json::from_slice(&last_step.unwrap()).unwrap();
    for key in ["reward", "reward_target", "reward_torque", "distance_m"] {
        assert!(step[key].as_f64().unwrap().is_finite(), "{key}: {step}");
    }

    // The wrist camera's frame decodes to 160 x 90 rgb8 by the schema's own field numbers.
    let (schema, data) = image.unwrap();
    let numbers = armrl_tests::protobuf_field_numbers(&schema, "RawImage");
    let number = |name: &str| {
        numbers
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("RawImage has no {name}: {numbers:?}"))
            .1
    };
    let fields = armrl_tests::protobuf_fields(&data);
    let get = |name: &str| {
        fields
            .iter()
            .find(|(f, _)| *f == number(name))
            .unwrap_or_else(|| panic!("no {name} in the image"))
            .1
            .clone()
    };
    assert_eq!(get("width"), Ok(160));
    assert_eq!(get("height"), Ok(90));
    assert_eq!(get("encoding"), Err(b"rgb8".to_vec()));
    assert_eq!(get("data").unwrap_err().len(), 160 * 90 * 3);

    // An evaluation killed mid-way leaves a file whose finished chunks read back.
    std::fs::remove_file(&path).unwrap();
    let mut child = std::process::Command::new(armrl_tests::armrl_bin())
        .arg("eval")
        .arg(&dir)
        .args(["--episodes", "100000"])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(4500));
    child.kill().unwrap();
    child.wait().unwrap();
    let buf = std::fs::read(eval_recording(&dir)).unwrap();
    let mut read = 0usize;
    for m in mcap::MessageStream::new(&buf).unwrap() {
        match m {
            Ok(_) => read += 1,
            // The unfinished chunk ends the data.
            Err(_) => break,
        }
    }
    assert!(
        read > 152,
        "only {read} messages read back from the killed recording"
    );
    std::fs::remove_dir_all(runs).unwrap();
}
