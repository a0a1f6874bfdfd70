//! `armrl sweep SWEEP.yaml`: runs a list of experiments × seeds one after another, evaluates
//! each run's final policy, and writes one results table (CSV and Markdown).

use crate::eval::{EvalArgs, newest_checkpoint};
use crate::rundir::{utc_stamp, write_json};
use crate::supervisor::{TrainArgs, train};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A sweep file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// Name; results go to `<runs-dir>/sweeps/<sweep>/<timestamp>/`.
    pub sweep: String,
    /// Experiment files, relative to the sweep file.
    pub experiments: Vec<PathBuf>,
    /// Seeds to run each experiment with (default: `[1]`).
    #[serde(default = "default_seeds")]
    pub seeds: Vec<u64>,
    /// Replaces every experiment's `total_env_steps` (default: `null`, keep each file's).
    #[serde(default)]
    pub total_env_steps: Option<u64>,
    /// Evaluation episodes per run (default: `20`).
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: u64,
}

fn default_seeds() -> Vec<u64> {
    vec![1]
}

fn default_eval_episodes() -> u64 {
    20
}

/// One row of the results table.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Row {
    /// Experiment name.
    pub experiment: String,
    /// Seed.
    pub seed: u64,
    /// completed / failed / interrupted.
    pub status: String,
    /// Env steps taken.
    pub env_steps: u64,
    /// Wall time, s.
    pub wall_time_s: f64,
    /// SAC updates.
    pub updates: u64,
    /// Median final object-goal distance of the evaluation, m.
    pub eval_median_distance_m: f64,
    /// p90 of it, m.
    pub eval_p90_distance_m: f64,
    /// Evaluation episodes within 1 cm.
    pub eval_success_1cm: f64,
    /// Evaluation episodes within 2 cm.
    pub eval_success_2cm: f64,
    /// Evaluation steps with a joint within the margin of a position limit.
    pub eval_joint_limit_fraction: f64,
    /// The run directory.
    pub run_dir: String,
}

fn load(path: &Path) -> Result<Sweep> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let sweep: Sweep =
        serde_saphyr::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    anyhow::ensure!(
        !sweep.experiments.is_empty(),
        "{}: experiments: the list is empty",
        path.display()
    );
    anyhow::ensure!(
        !sweep.seeds.is_empty(),
        "{}: seeds: the list is empty",
        path.display()
    );
    anyhow::ensure!(
        sweep.eval_episodes > 0,
        "{}: eval_episodes must be at least 1",
        path.display()
    );
    Ok(sweep)
}

fn f(v: &serde_json::Value, path: &[&str]) -> f64 {
    path.iter()
        .fold(v, |v, k| &v[*k])
        .as_f64()
        .unwrap_or(f64::NAN)
}

/// Runs the sweep; returns the exit code.
pub fn run(path: &Path, runs_dir: &Path) -> Result<i32> {
    let sweep = load(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    let files: Vec<PathBuf> = sweep.experiments.iter().map(|e| base.join(e)).collect();
    // Refuse a bad experiment before the first run starts, not hours into the sweep.
    let mut names = Vec::new();
    for f in &files {
        let exp = crate::config::Experiment::load(f).map_err(anyhow::Error::from)?;
        names.push(exp.experiment);
    }
    let out_dir = runs_dir.join("sweeps").join(&sweep.sweep).join(utc_stamp());
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let total = files.len() * sweep.seeds.len();
    let mut rows = Vec::new();
    let mut code = 0;
    'all: for (file, name) in files.iter().zip(&names) {
        for &seed in &sweep.seeds {
            eprintln!(
                "armrl sweep: run {} of {total}: {name}, seed {seed}",
                rows.len() + 1
            );
            let outcome = train(&TrainArgs {
                experiment: file.clone(),
                resume: None,
                runs_dir: runs_dir.to_path_buf(),
                seed: Some(seed),
                total_env_steps: sweep.total_env_steps,
                quiet: false,
                actors: None,
                listen: None,
            })?;
            let mut row = Row {
                experiment: name.clone(),
                seed,
                ..Default::default()
            };
            if let Some(dir) = &outcome.run_dir {
                row.run_dir = dir.display().to_string();
                let summary: serde_json::Value = std::fs::read_to_string(dir.join("summary.json"))
                    .ok()
                    .and_then(|t| serde_json::from_str(&t).ok())
                    .unwrap_or_default();
                row.status = summary["status"].as_str().unwrap_or("unknown").to_string();
                row.env_steps = summary["env_steps"].as_u64().unwrap_or(0);
                row.wall_time_s = f(&summary, &["wall_time_s"]);
                row.updates = summary["updates"].as_u64().unwrap_or(0);
                if let Ok(ckpt) = newest_checkpoint(dir) {
                    crate::eval::run(&EvalArgs {
                        run_dir: dir.clone(),
                        episodes: sweep.eval_episodes,
                        checkpoint: Some(ckpt.clone()),
                        ik: None,
                        mcap: true,
                        policy: crate::eval::PolicyKind::Learned,
                        newest: false,
                        noise_scale: 0.0,
                    })?;
                    let stem = ckpt.file_stem().and_then(|s| s.to_str()).unwrap_or("");
                    let report: serde_json::Value =
                        std::fs::read_to_string(dir.join(format!("eval-{stem}.json")))
                            .ok()
                            .and_then(|t| serde_json::from_str(&t).ok())
                            .unwrap_or_default();
                    row.eval_median_distance_m = f(&report, &["final_distance_m", "median"]);
                    row.eval_p90_distance_m = f(&report, &["final_distance_m", "p90"]);
                    row.eval_success_1cm = f(&report, &["success_rate", "within_1cm"]);
                    row.eval_success_2cm = f(&report, &["success_rate", "within_2cm"]);
                    row.eval_joint_limit_fraction = f(&report, &["joint_limit_step_fraction"]);
                }
            } else {
                row.status = "refused".into();
            }
            rows.push(row);
            write_tables(&out_dir, &rows)?;
            match outcome.code {
                0 => {}
                130 => {
                    code = 130;
                    break 'all;
                }
                c => code = code.max(c),
            }
        }
    }
    let md = write_tables(&out_dir, &rows)?;
    println!("{md}");
    eprintln!("armrl sweep: results in {}", out_dir.display());
    Ok(code)
}

/// Writes `results.csv`, `results.md` and `results.json`; returns the Markdown.
fn write_tables(dir: &Path, rows: &[Row]) -> Result<String> {
    let mut csv = String::from(
        "experiment,seed,status,env_steps,wall_time_s,updates,eval_median_distance_m,eval_p90_distance_m,eval_success_1cm,eval_success_2cm,eval_joint_limit_fraction,run_dir\n",
    );
    let mut md = String::from(
        "| experiment | seed | status | env steps | wall s | updates | final distance median (cm) | p90 (cm) | success ≤1 cm | ≤2 cm | steps at a joint limit |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        writeln!(
            csv,
            "{},{},{},{},{:.1},{},{:.4},{:.4},{:.3},{:.3},{:.4},{}",
            r.experiment,
            r.seed,
            r.status,
            r.env_steps,
            r.wall_time_s,
            r.updates,
            r.eval_median_distance_m,
            r.eval_p90_distance_m,
            r.eval_success_1cm,
            r.eval_success_2cm,
            r.eval_joint_limit_fraction,
            r.run_dir
        )?;
        writeln!(
            md,
            "| {} | {} | {} | {} | {:.0} | {} | {:.1} | {:.1} | {:.0}% | {:.0}% | {:.1}% |",
            r.experiment,
            r.seed,
            r.status,
            r.env_steps,
            r.wall_time_s,
            r.updates,
            100.0 * r.eval_median_distance_m,
            100.0 * r.eval_p90_distance_m,
            100.0 * r.eval_success_1cm,
            100.0 * r.eval_success_2cm,
            100.0 * r.eval_joint_limit_fraction
        )?;
    }
    std::fs::write(dir.join("results.csv"), csv)?;
    std::fs::write(dir.join("results.md"), &md)?;
    write_json(&dir.join("results.json"), &rows)?;
    Ok(md)
}
