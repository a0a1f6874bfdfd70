//! `armrl eval --policy scripted`: the scripted pusher, run by the real binary on a shipped
//! experiment file, reaches the distance deploy/results/scripted-pusher.md states for the
//! main job's task, and refuses what it cannot drive.

use armrl_tests::{armrl_bin, read_json, scratch, stderr, workspace};
use std::process::Command;

#[test]
fn the_scripted_pusher_brings_the_main_jobs_cube_within_a_centimetre() {
    let dir = scratch("scripted");
    let experiment = workspace().join("deploy/experiments/pusher-cube-jointvel.yaml");
    let out = Command::new(armrl_bin())
        .args(["eval", "--policy", "scripted", "--episodes", "10"])
        .arg(&experiment)
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let report = read_json(&dir.join("runs/pusher-cube-jointvel/eval-scripted.json"));
    assert_eq!(report["policy"], "scripted", "{report}");
    assert_eq!(report["episodes"], 10, "{report}");
    // 0.1 cm median and every episode within 1 cm over 50 episodes (the results file);
    // on these 10, the same bound.
    let median = report["final_distance_m"]["median"].as_f64().unwrap();
    assert!(median < 0.005, "{report}");
    assert_eq!(report["success_rate"]["within_1cm"], 1.0, "{report}");
    // Limit occupancy per joint, named from the URDF: the scripted push rests on none.
    let joints = report["joint_limits"].as_array().unwrap();
    let names: Vec<&str> = joints
        .iter()
        .map(|j| j["joint"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint"
        ],
        "{report}"
    );
    for j in joints {
        assert_eq!(j["at_lower_fraction"], 0.0, "{report}");
        assert_eq!(j["at_upper_fraction"], 0.0, "{report}");
        assert!(j["lower_rad"].as_f64().unwrap() < j["upper_rad"].as_f64().unwrap());
    }
    // Every evaluation episode recorded, as for a trained policy.
    assert!(
        dir.join("runs/pusher-cube-jointvel/eval-scripted.mcap")
            .exists()
    );

    // What it cannot drive is refused, naming why.
    let reacher = workspace().join("deploy/experiments/smoke-reacher.yaml");
    let out = Command::new(armrl_bin())
        .args(["eval", "--policy", "scripted", "--no-mcap"])
        .arg(&reacher)
        .current_dir(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("pusher task only"),
        "{}",
        stderr(&out)
    );
    let out = Command::new(armrl_bin())
        .args([
            "eval",
            "--policy",
            "scripted",
            "--checkpoint",
            "x.safetensors",
        ])
        .arg(&experiment)
        .current_dir(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("--checkpoint"), "{}", stderr(&out));
    std::fs::remove_dir_all(dir).unwrap();
}
