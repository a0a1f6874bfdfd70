//! End-to-end: the torque-controlled reacher (state variant) through the real pipeline —
//! actor processes stepping the Panda in rapier and rendering its wrist camera for the
//! reward, replay, the burn learner — and its evaluation.

use armrl_tests::{eval, only_run_dir, read_json, scratch, stderr, train, workspace};

#[test]
fn a_reacher_run_trains_evaluates_and_reports_its_safety_box() {
    let runs = scratch("reacher");
    let out = train(
        &workspace().join("deploy/experiments/smoke-reacher.yaml"),
        &runs,
    );
    assert!(
        out.status.success(),
        "armrl train failed:\n{}",
        stderr(&out)
    );
    let dir = only_run_dir(&runs, "smoke-reacher");
    let summary = read_json(&dir.join("summary.json"));
    assert_eq!(summary["status"], "completed", "{summary}");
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
