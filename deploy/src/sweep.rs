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

/// What `armrl sweep` was asked.
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Sweep file (YAML): sweep, experiments, seeds, total_env_steps, eval_episodes.
    pub sweep: PathBuf,
    /// Where run directories are created.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Go on with a sweep stopped part-way: a run that an earlier table of the same
    /// sweep under RUNS_DIR lists as completed, with its full budget and an evaluation
    /// of as many episodes, is not run again; its row is carried into the new table.
    #[arg(long = "continue")]
    pub continue_: bool,
    /// Check the sweep file and every experiment it lists, print the runs it would
    /// make (and, with --continue, the ones it would carry over), and exit.
    #[arg(long)]
    pub dry_run: bool,
}

/// One row of an earlier `results.json`, read leniently: a table written by another
/// version may lack a column (and NaN figures are written as null).
fn row_from_json(v: &serde_json::Value) -> Row {
    let n = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let s = |k: &str| v[k].as_str().unwrap_or("").to_string();
    Row {
        experiment: s("experiment"),
        seed: v["seed"].as_u64().unwrap_or(u64::MAX),
        status: s("status"),
        env_steps: v["env_steps"].as_u64().unwrap_or(0),
        wall_time_s: n("wall_time_s"),
        updates: v["updates"].as_u64().unwrap_or(0),
        eval_median_distance_m: n("eval_median_distance_m"),
        eval_p90_distance_m: n("eval_p90_distance_m"),
        eval_success_1cm: n("eval_success_1cm"),
        eval_success_2cm: n("eval_success_2cm"),
        eval_joint_limit_fraction: n("eval_joint_limit_fraction"),
        run_dir: s("run_dir"),
    }
}

/// Every row of the earlier tables of sweep `name` under `runs_dir`, oldest table first.
fn earlier_rows(runs_dir: &Path, name: &str) -> Vec<Row> {
    let dir = runs_dir.join("sweeps").join(name);
    let mut tables: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|it| {
            it.flatten()
                .map(|e| e.path().join("results.json"))
                .collect()
        })
        .unwrap_or_default();
    tables.sort();
    let mut rows = Vec::new();
    for t in tables {
        let Some(list) = std::fs::read_to_string(&t)
            .ok()
            .and_then(|text| serde_json::from_str::<Vec<serde_json::Value>>(&text).ok())
        else {
            continue;
        };
        rows.extend(list.iter().map(row_from_json));
    }
    rows
}

/// Whether an earlier row stands for the run (experiment `name`, `seed`) this sweep plans:
/// completed with at least `steps` env steps, and its run directory's final checkpoint
/// evaluated on `episodes` episodes.
fn is_done(row: &Row, name: &str, seed: u64, steps: u64, episodes: u64) -> bool {
    if row.experiment != name || row.seed != seed || row.status != "completed" {
        return false;
    }
    if row.env_steps < steps || !row.eval_median_distance_m.is_finite() {
        return false;
    }
    let dir = Path::new(&row.run_dir);
    newest_checkpoint(dir).is_ok_and(|ckpt| {
        read_json(&eval_report_path(dir, &ckpt))["episodes"].as_u64() == Some(episodes)
    })
}

/// A JSON file's contents; `Null` where it is missing or unreadable (its figures then read
/// as NaN in the table).
fn read_json(path: &Path) -> serde_json::Value {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default()
}

/// Where `armrl eval` writes its report on checkpoint `ckpt` of run `dir` (deterministic
/// policy, the IK it was trained with).
fn eval_report_path(dir: &Path, ckpt: &Path) -> PathBuf {
    let stem = ckpt.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    dir.join(format!("eval-{stem}.json"))
}

/// Runs the sweep; returns the exit code.
pub fn run(args: &SweepArgs) -> Result<i32> {
    let (path, runs_dir) = (args.sweep.as_path(), args.runs_dir.as_path());
    let sweep = load(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    let files: Vec<PathBuf> = sweep.experiments.iter().map(|e| base.join(e)).collect();
    // Refuse a bad experiment before the first run starts, not hours into the sweep.
    let mut plan = Vec::new();
    for f in &files {
        let exp = crate::config::Experiment::load(f).map_err(|e| {
            anyhow::anyhow!(
                "{}: experiments: {} is refused: {e}",
                path.display(),
                f.display()
            )
        })?;
        let steps = sweep.total_env_steps.unwrap_or(exp.total_env_steps);
        plan.push((exp.experiment, steps));
    }
    let earlier = if args.continue_ {
        earlier_rows(runs_dir, &sweep.sweep)
    } else {
        Vec::new()
    };
    let done = |name: &str, seed: u64, steps: u64| {
        earlier
            .iter()
            .rev()
            .find(|r| is_done(r, name, seed, steps, sweep.eval_episodes))
            .cloned()
    };
    let total = files.len() * sweep.seeds.len();
    if args.dry_run {
        let mut k = 0;
        for (name, steps) in &plan {
            for &seed in &sweep.seeds {
                k += 1;
                match done(name, seed, *steps) {
                    Some(r) => println!(
                        "run {k} of {total}: {name}, seed {seed}: done in {}",
                        r.run_dir
                    ),
                    None => println!(
                        "run {k} of {total}: {name}, seed {seed}: {steps} env steps, then {} evaluation episodes",
                        sweep.eval_episodes
                    ),
                }
            }
        }
        return Ok(0);
    }
    let out_dir = new_table_dir(&runs_dir.join("sweeps").join(&sweep.sweep))?;
    let mut rows = Vec::new();
    let mut code = 0;
    'all: for (file, (name, steps)) in files.iter().zip(&plan) {
        for &seed in &sweep.seeds {
            if let Some(row) = done(name, seed, *steps) {
                eprintln!(
                    "armrl sweep: run {} of {total}: {name}, seed {seed}: done in {}, carried over",
                    rows.len() + 1,
                    row.run_dir
                );
                rows.push(row);
                write_tables(&out_dir, &rows)?;
                continue;
            }
            eprintln!(
                "armrl sweep: run {} of {total}: {name}, seed {seed}",
                rows.len() + 1
            );
            let outcome = train(&TrainArgs {
                seed: Some(seed),
                total_env_steps: sweep.total_env_steps,
                ..TrainArgs::new(file.clone(), runs_dir.to_path_buf())
            })?;
            let mut row = Row {
                experiment: name.clone(),
                seed,
                ..Default::default()
            };
            if let Some(dir) = &outcome.run_dir {
                row.run_dir = dir.display().to_string();
                let summary = read_json(&dir.join("summary.json"));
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
                        no_mcap: false,
                        policy: crate::eval::PolicyKind::Learned,
                        newest: false,
                        noise_scale: 0.0,
                        live: None,
                        live_wait_s: 0.0,
                    })?;
                    let report = read_json(&eval_report_path(dir, &ckpt));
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

/// A new directory for this sweep's table under `parent`, named by the time: two sweeps
/// started in the same second (a `--continue` with nothing left to run takes less) get
/// `<stamp>`, `<stamp>-2`, …, which sort in the order they were made.
fn new_table_dir(parent: &Path) -> Result<PathBuf> {
    std::fs::create_dir_all(parent)
        .with_context(|| format!("cannot create {}", parent.display()))?;
    let stamp = utc_stamp();
    for k in 1.. {
        let dir = if k == 1 {
            parent.join(&stamp)
        } else {
            parent.join(format!("{stamp}-{k}"))
        };
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot create {}", dir.display())),
        }
    }
    unreachable!("an unbounded range ends only by returning")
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

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("armrl-sweep-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn run_dir_with_eval(root: &Path, episodes: u64) -> PathBuf {
        let run = root.join("exp").join("20261223T000000Z");
        std::fs::create_dir_all(run.join("checkpoints")).unwrap();
        std::fs::write(run.join("checkpoints/ppo-0000000010.safetensors"), b"").unwrap();
        std::fs::write(
            run.join("eval-ppo-0000000010.json"),
            format!("{{\"episodes\": {episodes}}}"),
        )
        .unwrap();
        run
    }

    fn completed(run: &Path) -> Row {
        Row {
            experiment: "exp".into(),
            seed: 3,
            status: "completed".into(),
            env_steps: 1000,
            eval_median_distance_m: 0.01,
            run_dir: run.display().to_string(),
            ..Default::default()
        }
    }

    #[test]
    fn a_run_is_done_only_when_complete_at_its_budget_and_evaluated_as_planned() {
        let root = scratch("done");
        let run = run_dir_with_eval(&root, 100);
        let row = completed(&run);
        assert!(is_done(&row, "exp", 3, 1000, 100));
        assert!(
            !is_done(&row, "exp", 3, 1000, 50),
            "evaluated on other episodes"
        );
        assert!(!is_done(&row, "exp", 3, 2000, 100), "a smaller budget");
        assert!(!is_done(&row, "exp", 4, 1000, 100), "another seed");
        assert!(!is_done(&row, "other", 3, 1000, 100), "another experiment");
        let stopped = Row {
            status: "interrupted".into(),
            ..row.clone()
        };
        assert!(!is_done(&stopped, "exp", 3, 1000, 100));
        std::fs::remove_file(run.join("eval-ppo-0000000010.json")).unwrap();
        assert!(!is_done(&row, "exp", 3, 1000, 100), "no evaluation report");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn tables_made_in_the_same_second_do_not_share_a_directory() {
        let root = scratch("same-second");
        let dirs: Vec<PathBuf> = (0..3).map(|_| new_table_dir(&root).unwrap()).collect();
        let mut sorted = dirs.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(
            sorted, dirs,
            "three directories, in the order they were made"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn earlier_tables_are_read_oldest_first_with_missing_figures_as_nan() {
        let root = scratch("earlier");
        let run = run_dir_with_eval(&root, 100);
        for (stamp, status) in [
            ("20261222T000000Z", "interrupted"),
            ("20261223T000000Z", "completed"),
        ] {
            let dir = root.join("sweeps/s").join(stamp);
            std::fs::create_dir_all(&dir).unwrap();
            let mut row = completed(&run);
            row.status = status.into();
            write_tables(&dir, &[row]).unwrap();
        }
        // A table of another version: a figure written as null, a column missing.
        let odd = root.join("sweeps/s/20261221T000000Z");
        std::fs::create_dir_all(&odd).unwrap();
        std::fs::write(
            odd.join("results.json"),
            r#"[{"experiment": "exp", "seed": 3, "status": "completed", "env_steps": 1000, "eval_median_distance_m": null}]"#,
        )
        .unwrap();
        let rows = earlier_rows(&root, "s");
        let status: Vec<&str> = rows.iter().map(|r| r.status.as_str()).collect();
        assert_eq!(status, ["completed", "interrupted", "completed"]);
        assert!(rows[0].eval_median_distance_m.is_nan() && rows[0].run_dir.is_empty());
        assert!(!is_done(&rows[0], "exp", 3, 1000, 100));
        assert!(is_done(&rows[2], "exp", 3, 1000, 100));
        assert!(earlier_rows(&root, "none").is_empty());
        std::fs::remove_dir_all(&root).unwrap();
    }
}
