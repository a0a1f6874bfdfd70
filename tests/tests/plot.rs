//! End-to-end: `armrl plot` over two seeds of a smoke run draws one curve with its 95%
//! band as PNG and SVG, writes the numbers as CSV, and refuses a metric the runs lack.

use armrl_tests::{armrl_bin, scratch, stderr, train_completed, workspace};
use std::process::Command;

#[test]
fn two_seeds_of_one_experiment_become_one_curve_with_a_band() {
    let runs = scratch("plot");
    let experiment = workspace().join("deploy/experiments/smoke.yaml");
    for seed in ["1", "2"] {
        let out = Command::new(armrl_bin())
            .arg("train")
            .arg(&experiment)
            .args(["--runs-dir"])
            .arg(&runs)
            .args(["--seed", seed, "--quiet"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        // --quiet: the start and the end, no progress lines.
        assert!(stderr(&out).lines().count() <= 3, "{}", stderr(&out));
    }
    let dirs: Vec<_> = std::fs::read_dir(runs.join("smoke"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(dirs.len(), 2);
    let plot = |metric: &str, file: &str| {
        Command::new(armrl_bin())
            .arg("plot")
            .args(&dirs)
            .args(["--metric", metric, "--bins", "10", "-o"])
            .arg(runs.join(file))
            .output()
            .unwrap()
    };
    let out = plot("return", "curves.png");
    assert!(out.status.success(), "{}", stderr(&out));
    let png = std::fs::read(runs.join("curves.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let csv = std::fs::read_to_string(runs.join("curves.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 10, "{csv}");
    for r in &rows {
        assert_eq!((r[0], r[1]), ("smoke", "2"), "{csv}");
        let half: f64 = r[4].parse().unwrap();
        assert!(half.is_finite() && half >= 0.0, "{csv}");
    }

    let out = plot("final_distance", "curves.svg");
    assert!(out.status.success(), "{}", stderr(&out));
    let svg = std::fs::read_to_string(runs.join("curves.svg")).unwrap();
    assert!(
        svg.starts_with("<svg") && svg.contains("env steps"),
        "{}",
        &svg[..200]
    );
    // Distances as the papers give them: in centimetres.
    assert!(svg.contains("final distance (cm)"), "{}", &svg[..400]);
    let csv = std::fs::read_to_string(runs.join("curves.csv")).unwrap();
    assert!(
        csv.lines()
            .skip(1)
            .all(|l| l.ends_with(",final distance (cm)")),
        "{csv}"
    );

    // Against wall-clock time, as the issue compares learners.
    let out = Command::new(armrl_bin())
        .arg("plot")
        .args(&dirs)
        .args(["--metric", "final_distance", "--x", "wall-time", "-o"])
        .arg(runs.join("wall.svg"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let svg = std::fs::read_to_string(runs.join("wall.svg")).unwrap();
    assert!(svg.contains("wall-clock time (s)"), "{}", &svg[..400]);
    let csv = std::fs::read_to_string(runs.join("wall.csv")).unwrap();
    assert!(csv.starts_with("experiment,seeds,wall_time_s,"), "{csv}");

    let out = plot("nope", "x.png");
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("no column \"nope\"") && err.contains("return"),
        "{err}"
    );
    std::fs::remove_dir_all(runs).unwrap();
}

/// `--paper pusher` finds the runs below the directories given, tells their rows apart by
/// config.yaml (a smoke run: cube, near, joint velocity) or by name (kept episodes of the
/// grid), and draws each figure from the rows the paper put in it; one with none is said,
/// not drawn.
#[test]
fn the_pusher_papers_figures_come_from_the_rows_they_compare() {
    let (runs, _, _) = train_completed("smoke", "plot-paper");
    // Two seeds of a far-start row and one of the sphere, as the grid keeps them: no
    // config.yaml, the row in the experiment's name.
    let episodes = |dist: f64| {
        let mut t = String::from(
            "wall_time_s,actor_id,episode_id,actor_env_steps,length,return,final_distance_m,weights_version,random_steps,policy_lag,cycle_time_mean_us,cycle_time_max_us,box_exits,joint_limit_steps\n",
        );
        for e in 0..20 {
            t.push_str(&format!(
                "{e},0,{e},{},300,-1.0,{},1,0,0,80,500,0,0\n",
                300 * (e + 1),
                dist / (1.0 + e as f64)
            ));
        }
        t
    };
    for (exp, seed, dist) in [
        ("main-cube-eepos-far", "s1", 0.15),
        ("main-cube-eepos-far", "s2", 0.12),
        ("main-sphere-jointvel-near", "s1", 0.10),
    ] {
        let dir = runs.join("kept").join(exp).join(seed);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("episodes.csv"), episodes(dist)).unwrap();
    }
    let figures = runs.join("paper");
    let out = Command::new(armrl_bin())
        .args(["plot", "--paper", "pusher", "--bins", "5", "-o"])
        .arg(&figures)
        .arg(runs.join("smoke"))
        .arg(runs.join("kept"))
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{said}{}", stderr(&out));
    let csv = |stem: &str| std::fs::read_to_string(figures.join(format!("{stem}.csv"))).unwrap();
    let far = csv("fig6-far");
    assert!(
        far.lines()
            .skip(1)
            .all(|l| l.starts_with("end-effector position (full features),2,")),
        "{far}"
    );
    let near = csv("fig7-near");
    assert!(
        near.lines()
            .skip(1)
            .all(|l| l.starts_with("joint velocity,1,")),
        "{near}"
    );
    assert!(csv("fig9-sphere-joint").contains("joint velocity (near),1,"));
    assert!(csv("fig8-ee-features").contains("end-effector position, full features (far),2,"));
    for stem in [
        "fig6-far",
        "fig7-near",
        "fig8-ee-features",
        "fig9-sphere-joint",
    ] {
        let png = std::fs::read(figures.join(format!("{stem}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let svg = std::fs::read_to_string(figures.join(format!("{stem}.svg"))).unwrap();
        assert!(
            svg.contains("final distance (cm)") && svg.contains("seed 001"),
            "{stem}"
        );
    }
    // The reacher's figure has no run here: said, and refused as nothing drawn.
    let out = Command::new(armrl_bin())
        .args(["plot", "--paper", "reacher", "-o"])
        .arg(&figures)
        .arg(runs.join("kept"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout)
            .contains("fig4-reacher: not drawn, it needs reacher runs")
    );
}
