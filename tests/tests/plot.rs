//! End-to-end: `armrl plot` over two seeds of a smoke run draws one curve with its 95%
//! band as PNG and SVG, writes the numbers as CSV, and refuses a metric the runs lack.

use armrl_tests::{armrl_bin, scratch, stderr, workspace};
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
