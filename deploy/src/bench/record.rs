//! `armrl bench record`: what recording episodes into `run.mcap` costs the actors. The real
//! `armrl train` of a task's experiment file runs with no episode recorded, with the
//! default (every 10th episode of actor 0) and with every episode of every actor (the
//! recorder's writer at idle priority, then at normal), in alternating rounds; each actor's step time (policy, env step, publishing, and the
//! recording's frame when it records) comes from `episodes.csv`, and the cost is the loss
//! of actor steps/s against no recording in the same round.

use super::median;
use anyhow::{Context, Result};
use std::path::Path;

/// The pusher: the main job's file (PPO, 2 actors).
const PUSHER: &str = include_str!("../../experiments/pusher-cube-jointvel.yaml");
/// The visual reacher with the paper's settings (160 × 90 images, 1 actor). Its runs stay
/// within `actors.learning_starts` (5000), so the learner's seconds-long updates never hold
/// the actor back.
const REACHER: &str = include_str!("../../experiments/reacher-torque-visual-paper.yaml");

/// Options of `armrl bench record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordBenchArgs {
    /// `pusher` or `reacher`.
    #[arg(long, default_value = "pusher")]
    pub task: String,
    /// Env steps of each run [default: 200000 pusher, 3000 reacher].
    #[arg(long, default_value_t = 0)]
    pub steps: u64,
    /// Alternating rounds of the three settings (the cost is the median of the
    /// rounds').
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

/// The recording settings compared, as `record` sections.
const SETTINGS: [(&str, &str); 4] = [
    ("none", "record: { every_episodes: 0 }"),
    ("default", ""),
    ("every", "record: { every_episodes: 1, actors: ACTORS }"),
    (
        "every-normal",
        "record: { every_episodes: 1, actors: ACTORS, priority: normal }",
    ),
];

/// One run's figures.
struct Run {
    step_us: f64,
    env_steps_per_s: f64,
    /// The run's wall time, its stop included (the recorder writes what is left then).
    wall_s: f64,
    episodes_recorded: u64,
    /// Recorded episodes the recorder skipped (its writer behind) and instants it dropped.
    episodes_skipped: u64,
    frames_skipped: u64,
    /// Instants written, and sent by the actors.
    frames: u64,
    frames_sent: u64,
    mcap_bytes: u64,
    /// Bytes that waited for the writer in the recorder's spool file.
    spooled_bytes: u64,
    /// The actors' seconds building and sending recorded instants, in all; the recorder's
    /// receiving and writing threads' CPU seconds until the stop; the actors' steps.
    record_time_s: f64,
    recorder_cpu_s: f64,
    env_steps: u64,
}

impl Run {
    /// Shares of the actors' step time while training ran: what the actors spent recording
    /// (part of their step time), and the recorder's CPU time beside it (time the 2 cores
    /// gave the recorder rather than training, at most).
    fn shares(&self) -> (f64, f64) {
        let actors_s = self.step_us * self.env_steps as f64 * 1e-6;
        (
            self.record_time_s / actors_s,
            self.recorder_cpu_s / actors_s,
        )
    }
}

/// Mean actor step time over every step of the run (episodes weighted by length), µs.
fn mean_step_us(run: &Path) -> Result<f64> {
    let path = run.join("episodes.csv");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{} has no column {name}", path.display()))
    };
    let (len_col, cycle_col) = (col("length")?, col("cycle_time_mean_us")?);
    let (mut steps, mut us) = (0.0, 0.0);
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let (Some(n), Some(c)) = (f.get(len_col), f.get(cycle_col)) else {
            continue;
        };
        let (n, c): (f64, f64) = (n.parse()?, c.parse()?);
        steps += n;
        us += n * c;
    }
    anyhow::ensure!(steps > 0.0, "{} has no episodes", path.display());
    Ok(us / steps)
}

fn run_once(task: &str, text: &str, name: &str, steps: u64) -> Result<Run> {
    super::train_scratch(&format!("record-{task}"), name, text, steps, |run| {
        let s = super::read_summary(run)?;
        Ok(Run {
            step_us: mean_step_us(run)?,
            env_steps_per_s: s["env_steps_per_s"].as_f64().unwrap_or(f64::NAN),
            wall_s: s["wall_time_s"].as_f64().unwrap_or(f64::NAN),
            episodes_recorded: s["recorder"]["episodes_recorded"].as_u64().unwrap_or(0),
            episodes_skipped: s["recorder"]["episodes_skipped"].as_u64().unwrap_or(0),
            frames_skipped: s["recorder"]["frames_skipped"].as_u64().unwrap_or(0),
            frames: s["recorder"]["frames"].as_u64().unwrap_or(0),
            frames_sent: s["actors"].as_array().map_or(0, |a| {
                a.iter().filter_map(|a| a["frames_sent"].as_u64()).sum()
            }),
            mcap_bytes: s["recorder"]["bytes"].as_u64().unwrap_or(0),
            spooled_bytes: s["recorder"]["spooled_bytes"].as_u64().unwrap_or(0),
            record_time_s: s["actors"].as_array().map_or(0.0, |a| {
                a.iter().filter_map(|a| a["record_time_s"].as_f64()).sum()
            }),
            recorder_cpu_s: s["recorder"]["receiver_cpu_s"].as_f64().unwrap_or(0.0)
                + s["recorder"]["writer_cpu_s"].as_f64().unwrap_or(0.0),
            env_steps: s["env_steps"].as_u64().unwrap_or(0),
        })
    })
}

/// Runs the benchmark and prints its report.
pub fn run(args: &RecordBenchArgs) -> Result<()> {
    let (base, name, default_steps) = match args.task.as_str() {
        "pusher" => (PUSHER, "pusher-cube-jointvel", 200_000),
        "reacher" => (REACHER, "reacher-torque-visual-paper", 3_000),
        other => anyhow::bail!("--task {other:?}: expected pusher or reacher"),
    };
    let exp = crate::config::Experiment::from_text(base, Path::new(name))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let steps = if args.steps > 0 {
        args.steps
    } else {
        default_steps
    };
    if args.task == "reacher" && steps > exp.actors.learning_starts {
        anyhow::bail!(
            "--steps {steps}: the reacher's runs must stay within actors.learning_starts ({}), \
             or its learner's updates hold the actor back",
            exp.actors.learning_starts
        );
    }
    // The reacher's learner must not start within the run (a run shorter than replay's
    // minimum is refused): its minimum becomes the run's length.
    let base = if args.task == "reacher" {
        let from = format!("min_size_to_sample: {}", exp.replay.min_size_to_sample);
        anyhow::ensure!(base.contains(&from), "{name}: no `{from}` to shorten");
        base.replace(&from, &format!("min_size_to_sample: {steps}"))
    } else {
        base.to_string()
    };
    let rounds = args.rounds.max(1);
    let mut runs: Vec<Vec<Run>> = SETTINGS.iter().map(|_| Vec::new()).collect();
    for r in 0..rounds {
        for (i, (setting, section)) in SETTINGS.iter().enumerate() {
            if !args.json {
                eprintln!(
                    "round {} of {rounds}: {} with recording {setting} ({steps} env steps)",
                    r + 1,
                    args.task
                );
            }
            let text = format!(
                "{base}\n{}\n",
                section.replace("ACTORS", &exp.actors.count.to_string())
            );
            runs[i].push(run_once(&args.task, &text, name, steps)?);
        }
    }
    // The cost of a setting: 1 − its actor steps/s over no recording's, per round.
    let rows: Vec<serde_json::Value> = SETTINGS
        .iter()
        .zip(&runs)
        .map(|((setting, _), rs)| {
            let costs: Vec<f64> = rs
                .iter()
                .zip(&runs[0])
                .map(|(r, none)| 1.0 - none.step_us / r.step_us)
                .collect();
            let step_us = median(&mut rs.iter().map(|r| r.step_us).collect::<Vec<_>>());
            serde_json::json!({
                "recording": setting,
                "actor_step_us_median": step_us,
                "actor_steps_per_s": 1e6 / step_us,
                "cost_vs_none_rounds": costs,
                "cost_vs_none": median(&mut costs.clone()),
                "run_env_steps_per_s": median(&mut rs.iter().map(|r| r.env_steps_per_s).collect::<Vec<_>>()),
                "run_wall_s": median(&mut rs.iter().map(|r| r.wall_s).collect::<Vec<_>>()),
                "episodes_recorded_rounds": rs.iter().map(|r| r.episodes_recorded).collect::<Vec<_>>(),
                "episodes_skipped_rounds": rs.iter().map(|r| r.episodes_skipped).collect::<Vec<_>>(),
                "frames_written_rounds": rs.iter().map(|r| r.frames).collect::<Vec<_>>(),
                "frames_sent_rounds": rs.iter().map(|r| r.frames_sent).collect::<Vec<_>>(),
                "frames_skipped_rounds": rs.iter().map(|r| r.frames_skipped).collect::<Vec<_>>(),
                "episodes_recorded": rs.last().map_or(0, |r| r.episodes_recorded),
                "mcap_bytes": rs.last().map_or(0, |r| r.mcap_bytes),
                "spooled_bytes_rounds": rs.iter().map(|r| r.spooled_bytes).collect::<Vec<_>>(),
                "actor_record_share": median(&mut rs.iter().map(|r| r.shares().0).collect::<Vec<_>>()),
                "recorder_cpu_share": median(&mut rs.iter().map(|r| r.shares().1).collect::<Vec<_>>()),
            })
        })
        .collect();
    let report = serde_json::json!({
        "task": args.task,
        "experiment": name,
        "actors": exp.actors.count,
        "env_steps_per_run": steps,
        "rounds": rounds,
        "settings": rows,
    });
    if args.json {
        println!("{report}");
        return Ok(());
    }
    println!(
        "recording cost, {} ({name}, {} actor(s), {steps} env steps per run, median of {rounds} round(s)):",
        args.task, exp.actors.count
    );
    for row in &rows {
        let f = |k: &str| row[k].as_f64().unwrap_or(f64::NAN);
        let last = |k: &str| row[k].as_array().and_then(|a| a.last()).cloned();
        println!(
            "  {:<12} actor step {:>8.1} µs = {:>7.0} steps/s per actor, cost {:>5.1}% vs none (rounds {}); run {:.0} env steps/s, {:.1} s; {} episodes in {:.1} MB ({} skipped; {} of {} instants written; {:.1} MB through the spool); recording in the actors {:.1}% of their step time, recorder CPU while training {:.1}% of it",
            row["recording"].as_str().unwrap_or(""),
            f("actor_step_us_median"),
            f("actor_steps_per_s"),
            100.0 * f("cost_vs_none"),
            row["cost_vs_none_rounds"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .map(|c| format!("{:.1}", 100.0 * c.as_f64().unwrap_or(f64::NAN)))
                        .collect::<Vec<_>>()
                        .join(", ")
                })
                .unwrap_or_default(),
            f("run_env_steps_per_s"),
            f("run_wall_s"),
            row["episodes_recorded"],
            f("mcap_bytes") / 1e6,
            last("episodes_skipped_rounds").unwrap_or_default(),
            last("frames_written_rounds").unwrap_or_default(),
            last("frames_sent_rounds").unwrap_or_default(),
            last("spooled_bytes_rounds")
                .and_then(|v| v.as_f64())
                .unwrap_or(0.0)
                / 1e6,
            100.0 * f("actor_record_share"),
            100.0 * f("recorder_cpu_share"),
        );
    }
    println!(
        "  (default: every 10th episode of actor 0; every: every episode of every actor; \
         the writer at idle priority, what it cannot write yet waiting in memory and its spool file; every-normal: the same with the writer at training's priority; the run's time includes the recorder's finish; the shares are of the same run, medians; the step time is the actor's own work per step, waits excluded; the last round's episodes and instants)"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_step_time_weighs_episodes_by_their_length() {
        let dir = std::env::temp_dir().join(format!("armrl-record-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("episodes.csv"),
            "wall_time_s,actor_id,length,cycle_time_mean_us\n1,0,100,10.0\n2,1,300,30.0\n",
        )
        .unwrap();
        // (100·10 + 300·30) / 400.
        assert_eq!(mean_step_us(&dir).unwrap(), 25.0);
        std::fs::write(dir.join("episodes.csv"), "wall_time_s,length\n").unwrap();
        let err = mean_step_us(&dir).unwrap_err().to_string();
        assert!(err.contains("no column cycle_time_mean_us"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
