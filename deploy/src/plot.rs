//! `armrl plot RUN_DIR…`: learning curves against env steps from the runs' `episodes.csv`,
//! as the papers draw them — one curve per experiment (runs under the same
//! `runs/<experiment>/` are its seeds), each run's median episode per span of steps, then
//! the mean across seeds with a 95% confidence band (Student's t) — as PNG or SVG, with the
//! numbers beside it as CSV. `armrl plot --paper pusher|reacher` draws a paper's figures
//! from whichever runs it is given ([`paper`]).

use anyhow::{Context, Result, bail};
use armrl_run::records::{self, EpisodeRow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What the horizontal axis counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum XAxis {
    /// Env steps summed over the run's actors when each episode ended.
    EnvSteps,
    /// Wall-clock seconds since the run started (`wall_time_s` of episodes.csv).
    WallTime,
}

impl XAxis {
    fn label(self) -> &'static str {
        match self {
            XAxis::EnvSteps => "env steps",
            XAxis::WallTime => "wall-clock time (s)",
        }
    }
}

/// Options of `armrl plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// Run directories created by `armrl train`.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// A column of episodes.csv: return, final_distance, length, box_exits, ...
    #[arg(long, default_value = "return")]
    pub metric: String,
    /// Points along the horizontal axis.
    #[arg(long, default_value_t = 40)]
    pub bins: usize,
    /// The horizontal axis: env steps (summed over actors) or wall-clock time.
    #[arg(long, value_enum, default_value = "env-steps")]
    pub x: XAxis,
    /// Output image (.png or .svg); with --paper, the directory the figures go in
    /// [default: paper].
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Draw a paper's figures as it lays them out, from the runs given (run directories, or
    /// directories holding runs, e.g. a sweep's runs directory): `pusher`, seed 001's
    /// Figs. 6-9 (final distance to goal in cm against env steps: the far start's control
    /// modes, the near start's, end-effector control with simple vs full features, the
    /// sphere with joint control); `reacher`, seed 000's Fig. 4 (return against steps). Each
    /// curve is the mean over its runs (seeds) with its 95 % band; PNG and SVG, and the
    /// numbers as CSV, per figure. A run's row comes from its config.yaml, or else from its
    /// experiment's name (e.g. main-cube-eepos-near-simple).
    #[arg(long, value_enum)]
    pub paper: Option<Paper>,
}

/// The papers whose figures `--paper` draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Paper {
    /// Seed 001 (the pusher): Figs. 6-9.
    Pusher,
    /// Seed 000 (the visual reacher): Fig. 4.
    Reacher,
}

/// One run's episodes: (env steps summed over actors when the episode ended, or its wall
/// time, metric).
fn episodes(run: &Path, metric: &str, x: XAxis) -> Result<Vec<(f64, f64)>> {
    let path = run.join("episodes.csv");
    if !path.exists() {
        bail!("{} is not a run directory (no episodes.csv)", run.display());
    }
    if !EpisodeRow::COLUMNS.contains(&metric) {
        bail!(
            "{}: no column {metric:?}; the columns are {}",
            path.display(),
            EpisodeRow::COLUMNS.join(", ")
        );
    }
    let mut steps = 0.0;
    let mut out = Vec::new();
    for row in records::episodes(run)? {
        steps += f64::from(row.length);
        let x = match x {
            XAxis::EnvSteps => steps,
            XAxis::WallTime => row.wall_time_s,
        };
        out.push((x, row.column(metric).unwrap_or(f64::NAN)));
    }
    Ok(out)
}

/// The median of each of `bins` equal spans of [0, x_max] over the points in it. A median,
/// not a mean: one pusher episode that sweeps the object a metre away would set a mean on
/// its own (and runs from before issue 31's wider table hold episodes whose object fell off
/// the table, 100–150 m below).
fn binned(points: &[(f64, f64)], x_max: f64, bins: usize) -> Vec<Option<f64>> {
    let mut spans = vec![Vec::new(); bins];
    for &(x, y) in points {
        let b = ((x / x_max * bins as f64).ceil() as usize).clamp(1, bins) - 1;
        spans[b].push(y);
    }
    spans
        .iter_mut()
        .map(|v| {
            v.sort_by(f64::total_cmp);
            let n = v.len();
            (n > 0).then(|| {
                if n % 2 == 1 {
                    v[n / 2]
                } else {
                    0.5 * (v[n / 2 - 1] + v[n / 2])
                }
            })
        })
        .collect()
}

/// Two-sided 97.5% quantile of Student's t with `df` degrees of freedom.
fn t975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    T.get(df.wrapping_sub(1)).copied().unwrap_or(1.96)
}

/// Mean and 95% half-width across seeds (half-width 0 for one seed).
fn mean_ci(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, t975(values.len() - 1) * (var / n).sqrt())
}

/// How a metric is drawn: the factor from its column's unit to the axis's, and the axis's
/// name (distances in centimetres, as the papers give them).
fn axis_of(metric: &str) -> (f64, String) {
    match metric.strip_suffix("_m") {
        Some(stem) => (100.0, format!("{} (cm)", stem.replace('_', " "))),
        None => (1.0, metric.replace('_', " ")),
    }
}

/// One curve: experiment name, seeds, and per bin (x, mean, half-width).
struct Curve {
    name: String,
    seeds: usize,
    points: Vec<(f64, f64, f64)>,
}

/// Draws the curves.
fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    curves: &[Curve],
    metric: &str,
    x_axis: XAxis,
    x_max: f64,
    title: Option<&str>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("cannot draw: {e}");
    root.fill(&WHITE).map_err(err)?;
    let range = |values: &mut dyn Iterator<Item = f64>| {
        values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        })
    };
    // The axis follows the means; a band wider than half their span again (2 seeds give
    // t = 12.7) is cut at the edge rather than squeezing the curves flat, and a metric
    // that is never negative (a distance, a count) gets no band below 0.
    let (mean_lo, mean_hi) = range(&mut curves.iter().flat_map(|c| c.points.iter().map(|p| p.1)));
    let (band_lo, band_hi) = range(
        &mut curves
            .iter()
            .flat_map(|c| c.points.iter().flat_map(|p| [p.1 - p.2, p.1 + p.2])),
    );
    let non_negative = mean_lo >= 0.0;
    let span = (mean_hi - mean_lo).max(1e-9);
    let hi = band_hi.min(mean_hi + 0.5 * span);
    let mut lo = band_lo.max(mean_lo - 0.5 * span);
    if non_negative {
        lo = lo.max(0.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    let (_, y_desc) = axis_of(metric);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            title.map_or_else(
                || format!("{y_desc} against {}", x_axis.label()),
                str::to_string,
            ),
            ("sans-serif", 22),
        )
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(72)
        .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_axis.label())
        .y_desc(y_desc)
        // Whole steps (never 1.7e5) and one decimal on the metric.
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.1}"))
        .axis_desc_style(("sans-serif", 18))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        if c.seeds > 1 {
            let cut = |y: f64| y.clamp(lo, hi);
            let upper = c.points.iter().map(|p| (p.0, cut(p.1 + p.2)));
            let lower = c.points.iter().rev().map(|p| (p.0, cut(p.1 - p.2)));
            let band: Vec<(f64, f64)> = upper.chain(lower).collect();
            chart
                .draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled())))
                .map_err(err)?;
        }
        let label = format!(
            "{} ({} seed{})",
            c.name,
            c.seeds,
            if c.seeds == 1 { "" } else { "s" }
        );
        chart
            .draw_series(LineSeries::new(
                c.points.iter().map(|p| (p.0, p.1)),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        // Distances fall as training goes on, returns rise: keep the legend off the end.
        .position(if metric.ends_with("_m") {
            SeriesLabelPosition::UpperRight
        } else {
            SeriesLabelPosition::LowerRight
        })
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Runs `f`, turning a panic of the font library (plotters lays text out through
/// fontconfig, loaded at run time) into an error that says what to install.
fn guarded(csv: &Path, f: impl FnOnce() -> Result<()>) -> Result<()> {
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    std::panic::set_hook(hook);
    r.unwrap_or_else(|p| {
        let why = p
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default();
        bail!(
            "cannot lay out the figure's text ({why}): armrl plot needs fontconfig and a font \
             (Debian: apt install fontconfig fonts-dejavu-core); the numbers are in {}",
            csv.display()
        )
    })
}

/// The curves of `groups` (a curve's name → its runs' points): each run's median per bin
/// of `bins` equal spans of [0, the longest run], then the mean over runs and its 95 %
/// half-width; and that longest run's end.
fn curves_of(groups: &BTreeMap<String, Vec<Vec<(f64, f64)>>>, bins: usize) -> (Vec<Curve>, f64) {
    let x_max = groups
        .values()
        .flatten()
        .filter_map(|e| e.last().map(|p| p.0))
        .fold(0.0, f64::max);
    let curves = groups
        .iter()
        .map(|(name, runs)| {
            let per_run: Vec<Vec<Option<f64>>> =
                runs.iter().map(|e| binned(e, x_max, bins)).collect();
            let points = (0..bins)
                .filter_map(|b| {
                    let v: Vec<f64> = per_run.iter().filter_map(|r| r[b]).collect();
                    (!v.is_empty()).then(|| {
                        let (m, h) = mean_ci(&v);
                        ((b + 1) as f64 * x_max / bins as f64, m, h)
                    })
                })
                .collect();
            Curve {
                name: name.clone(),
                seeds: runs.len(),
                points,
            }
        })
        .collect();
    (curves, x_max)
}

/// Writes the numbers of `curves` beside `output` (its `.csv`), then draws them into
/// `output` (.png or .svg).
fn write_figure(
    curves: &[Curve],
    metric: &str,
    x: XAxis,
    x_max: f64,
    output: &Path,
    title: Option<&str>,
) -> Result<PathBuf> {
    // The numbers first: they survive a figure that cannot be drawn.
    let csv = output.with_extension("csv");
    let (_, axis) = axis_of(metric);
    let x_name = match x {
        XAxis::EnvSteps => "env_steps",
        XAxis::WallTime => "wall_time_s",
    };
    let mut text = format!("experiment,seeds,{x_name},mean,ci95_half_width,axis\n");
    for c in curves {
        for p in &c.points {
            text.push_str(&format!(
                "{},{},{},{},{},{axis}\n",
                c.name, c.seeds, p.0, p.1, p.2
            ));
        }
    }
    std::fs::write(&csv, text).with_context(|| format!("cannot write {}", csv.display()))?;
    let size = (1000, 620);
    let svg = match output.extension().and_then(|e| e.to_str()) {
        Some("png") => false,
        Some("svg") => true,
        _ => bail!("{}: the output must end in .png or .svg", output.display()),
    };
    guarded(&csv, || {
        if svg {
            draw(
                SVGBackend::new(output, size).into_drawing_area(),
                curves,
                metric,
                x,
                x_max,
                title,
            )
        } else {
            draw(
                BitMapBackend::new(output, size).into_drawing_area(),
                curves,
                metric,
                x,
                x_max,
                title,
            )
        }
    })?;
    Ok(csv)
}

/// One run's points of `metric` (distances in cm), or an error naming it.
fn run_points(run: &Path, metric: &str, x: XAxis) -> Result<Vec<(f64, f64)>> {
    let (factor, _) = axis_of(metric);
    let eps: Vec<(f64, f64)> = episodes(run, metric, x)?
        .into_iter()
        .map(|(x, y)| (x, y * factor))
        .collect();
    anyhow::ensure!(!eps.is_empty(), "{} has no finished episode", run.display());
    Ok(eps)
}

/// Reads the runs, draws the figure and writes the numbers.
pub fn run(args: &PlotArgs) -> Result<()> {
    anyhow::ensure!(!args.runs.is_empty(), "give at least one run directory");
    anyhow::ensure!(args.bins >= 2, "--bins must be at least 2");
    if let Some(which) = args.paper {
        return paper::run(args, which);
    }
    let metric = match args.metric.as_str() {
        "final_distance" => "final_distance_m",
        m => m,
    };
    // Experiment → its runs' episodes.
    let mut groups: BTreeMap<String, Vec<Vec<(f64, f64)>>> = BTreeMap::new();
    for run in &args.runs {
        let dir = run.canonicalize().unwrap_or_else(|_| run.clone());
        let name = dir.parent().and_then(|p| p.file_name()).map_or_else(
            || dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        groups
            .entry(name)
            .or_default()
            .push(run_points(run, metric, args.x)?);
    }
    let (curves, x_max) = curves_of(&groups, args.bins);
    let output = args
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from("curves.png"));
    let csv = write_figure(&curves, metric, args.x, x_max, &output, None)?;
    println!(
        "{} curve(s) of {metric} ({} runs) drawn in {}; the numbers in {}",
        curves.len(),
        args.runs.len(),
        output.display(),
        csv.display()
    );
    Ok(())
}

/// `--paper`: the papers' figures.
mod paper {
    use super::*;

    /// What a run is, as the paper's figures tell rows apart.
    #[derive(Debug, Clone, PartialEq, Eq)]
    pub(super) struct Row {
        pub(super) task: String,
        pub(super) experiment: String,
        pub(super) object: String,
        pub(super) control: String,
        pub(super) start: String,
        pub(super) features: String,
    }

    fn name_of<T: serde::Serialize>(v: T) -> String {
        serde_json::to_value(v)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default()
    }

    /// A row from an experiment's name: its tokens `cube|sphere`, `jointvel|jointpos|
    /// eevel|eepos` (or the control's own name), `far|near`, and `simple|full` (without one,
    /// end-effector rows have full features, as the grid's files do, joint rows simple).
    pub(super) fn row_from_name(name: &str) -> Option<Row> {
        let tokens: Vec<&str> = name.split(['-', '_']).collect();
        let has = |t: &str| tokens.contains(&t);
        let object = ["cube", "sphere"].into_iter().find(|t| has(t))?;
        let control = [
            ("jointvel", "joint_velocity"),
            ("jointpos", "joint_position"),
            ("eevel", "ee_velocity"),
            ("eepos", "ee_position"),
        ]
        .into_iter()
        .find(|(t, _)| has(t))
        .map(|(_, c)| c)?;
        let start = ["far", "near"].into_iter().find(|t| has(t))?;
        let ee = control.starts_with("ee_");
        let features = if has("simple") {
            "simple"
        } else if has("full") || ee {
            "full"
        } else {
            "simple"
        };
        Some(Row {
            task: "pusher".into(),
            experiment: name.into(),
            object: object.into(),
            control: control.into(),
            start: start.into(),
            features: features.into(),
        })
    }

    /// The row of the run in `run`: its config.yaml, or else its experiment's name (the
    /// directory above it).
    pub(super) fn row_of(run: &Path) -> Result<Row> {
        let config = run.join("config.yaml");
        let dir = run.canonicalize().unwrap_or_else(|_| run.to_path_buf());
        let experiment = dir
            .parent()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if config.exists() {
            let exp =
                crate::config::Experiment::load(&config).map_err(|e| anyhow::anyhow!("{e}"))?;
            let p = &exp.env.pusher;
            return Ok(Row {
                task: name_of(exp.env.task),
                experiment: exp.experiment.clone(),
                object: name_of(p.object),
                control: name_of(p.control),
                start: name_of(p.start),
                features: name_of(p.features),
            });
        }
        if let Some(r) = row_from_name(&experiment) {
            return Ok(r);
        }
        if experiment.contains("reacher") {
            return Ok(Row {
                task: "reacher".into(),
                experiment,
                object: String::new(),
                control: String::new(),
                start: String::new(),
                features: String::new(),
            });
        }
        bail!(
            "{}: no config.yaml, and its experiment's name {experiment:?} does not say its row (cube|sphere, jointvel|jointpos|eevel|eepos, far|near)",
            run.display()
        )
    }

    /// The run directories in `paths`: each one holding an `episodes.csv`, or found below
    /// it (three levels deep at most).
    pub(super) fn find_runs(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
        fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) {
            if dir.join("episodes.csv").exists() {
                out.push(dir.to_path_buf());
                return;
            }
            if depth == 0 {
                return;
            }
            let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
                .into_iter()
                .flatten()
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.is_dir())
                .collect();
            entries.sort();
            for e in entries {
                walk(&e, depth - 1, out);
            }
        }
        let mut runs = Vec::new();
        for p in paths {
            anyhow::ensure!(p.is_dir(), "{}: not a directory", p.display());
            let before = runs.len();
            walk(p, 3, &mut runs);
            anyhow::ensure!(
                runs.len() > before,
                "{}: no run below it (no episodes.csv)",
                p.display()
            );
        }
        Ok(runs)
    }

    fn control_label(control: &str) -> &'static str {
        match control {
            "joint_velocity" => "joint velocity",
            "joint_position" => "joint position",
            "ee_velocity" => "end-effector velocity",
            "ee_position" => "end-effector position",
            _ => "?",
        }
    }

    /// A figure: its file stem, caption, and each row's curve name (none: not in it).
    pub(super) struct Figure {
        pub(super) stem: &'static str,
        pub(super) caption: &'static str,
        pub(super) needs: &'static str,
        pub(super) curve: fn(&Row) -> Option<String>,
    }

    /// The figures of seed 001 (Figs. 6-9) and seed 000 (Fig. 4).
    pub(super) fn figures(which: Paper) -> Vec<Figure> {
        // Figs. 6 and 7 compare the control modes on the cube: joint modes with simple
        // features, end-effector modes with full ones where there are (the paper found the
        // full features needed by end-effector position control).
        fn modes(r: &Row, start: &str) -> Option<String> {
            (r.task == "pusher" && r.object == "cube" && r.start == start).then_some(())?;
            let ee = r.control.starts_with("ee_");
            match (ee, r.features.as_str()) {
                (false, "simple") => Some(control_label(&r.control).to_string()),
                (true, "full") => Some(format!("{} (full features)", control_label(&r.control))),
                _ => None,
            }
        }
        match which {
            Paper::Pusher => vec![
                Figure {
                    stem: "fig6-far",
                    caption: "Fig. 6 (seed 001): final distance to goal, far configuration",
                    needs: "cube runs with the far start",
                    curve: |r| modes(r, "far"),
                },
                Figure {
                    stem: "fig7-near",
                    caption: "Fig. 7 (seed 001): final distance to goal, near configuration",
                    needs: "cube runs with the near start",
                    curve: |r| modes(r, "near"),
                },
                Figure {
                    stem: "fig8-ee-features",
                    caption: "Fig. 8 (seed 001): end-effector control with simple vs full features",
                    needs: "cube runs with end-effector control",
                    curve: |r| {
                        (r.task == "pusher" && r.object == "cube" && r.control.starts_with("ee_"))
                            .then(|| {
                                format!(
                                    "{}, {} features ({})",
                                    control_label(&r.control),
                                    r.features,
                                    r.start
                                )
                            })
                    },
                },
                Figure {
                    stem: "fig9-sphere-joint",
                    caption: "Fig. 9 (seed 001): pushing the sphere with joint control",
                    needs: "sphere runs with joint control",
                    curve: |r| {
                        (r.task == "pusher"
                            && r.object == "sphere"
                            && r.control.starts_with("joint_"))
                        .then(|| format!("{} ({})", control_label(&r.control), r.start))
                    },
                },
            ],
            Paper::Reacher => vec![Figure {
                stem: "fig4-reacher",
                caption: "Fig. 4 (seed 000): return against steps, visual reacher",
                needs: "reacher runs",
                curve: |r| (r.task == "reacher").then(|| r.experiment.clone()),
            }],
        }
    }

    pub(super) fn run(args: &PlotArgs, which: Paper) -> Result<()> {
        let out = args
            .output
            .clone()
            .unwrap_or_else(|| PathBuf::from("paper"));
        let runs = find_runs(&args.runs)?;
        let rows: Vec<(PathBuf, Row)> = runs
            .into_iter()
            .map(|r| row_of(&r).map(|row| (r, row)))
            .collect::<Result<_>>()?;
        std::fs::create_dir_all(&out)
            .with_context(|| format!("cannot create {}", out.display()))?;
        let metric = match which {
            Paper::Pusher => "final_distance_m",
            Paper::Reacher => "return",
        };
        let mut drawn = 0;
        for fig in figures(which) {
            let mut groups: BTreeMap<String, Vec<Vec<(f64, f64)>>> = BTreeMap::new();
            for (run, row) in &rows {
                if let Some(name) = (fig.curve)(row) {
                    groups
                        .entry(name)
                        .or_default()
                        .push(run_points(run, metric, XAxis::EnvSteps)?);
                }
            }
            if groups.is_empty() {
                println!(
                    "{}: not drawn, it needs {} and none of the {} runs given is one",
                    fig.stem,
                    fig.needs,
                    rows.len()
                );
                continue;
            }
            let (curves, x_max) = curves_of(&groups, args.bins);
            for ext in ["png", "svg"] {
                write_figure(
                    &curves,
                    metric,
                    XAxis::EnvSteps,
                    x_max,
                    &out.join(format!("{}.{ext}", fig.stem)),
                    Some(fig.caption),
                )?;
            }
            let described: Vec<String> = curves
                .iter()
                .map(|c| format!("{} ({} runs)", c.name, c.seeds))
                .collect();
            println!(
                "{}: {} in {} (.png, .svg, .csv)",
                fig.stem,
                described.join(", "),
                out.join(fig.stem).display()
            );
            drawn += 1;
        }
        anyhow::ensure!(
            drawn > 0,
            "none of the figures has a run among the {} given",
            rows.len()
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_fall_in_the_bin_of_their_end() {
        let pts = [(10.0, 1.0), (50.0, 3.0), (51.0, 5.0), (100.0, 7.0)];
        assert_eq!(
            binned(&pts, 100.0, 2),
            vec![Some(2.0), Some(6.0)],
            "50 is the end of the first half"
        );
        assert_eq!(binned(&pts, 100.0, 4)[1], Some(3.0));
        // A median: one episode far off does not move it.
        let pts = [(10.0, 1.0), (20.0, 2.0), (30.0, 1e4)];
        assert_eq!(binned(&pts, 100.0, 1), vec![Some(2.0)]);
        assert_eq!(binned(&[(10.0, 1.0)], 100.0, 4)[3], None);
    }

    #[test]
    fn distances_are_drawn_in_centimetres() {
        assert_eq!(
            axis_of("final_distance_m"),
            (100.0, "final distance (cm)".into())
        );
        assert_eq!(axis_of("return"), (1.0, "return".into()));
    }

    #[test]
    fn a_rows_name_says_its_object_control_start_and_features() {
        let r = paper::row_from_name("main-cube-eepos-near-simple").unwrap();
        assert_eq!(
            (
                r.object.as_str(),
                r.control.as_str(),
                r.start.as_str(),
                r.features.as_str()
            ),
            ("cube", "ee_position", "near", "simple")
        );
        let r = paper::row_from_name("pusher-sphere-jointvel-far").unwrap();
        assert_eq!(
            (r.control.as_str(), r.features.as_str()),
            ("joint_velocity", "simple")
        );
        assert_eq!(
            paper::row_from_name("main-cube-eevel-far")
                .unwrap()
                .features,
            "full"
        );
        assert!(paper::row_from_name("smoke").is_none());
        // Each row falls in the figures the paper puts it in.
        let figs = paper::figures(Paper::Pusher);
        let curve = |name: &str, stem: &str| {
            let row = paper::row_from_name(name).unwrap();
            (figs.iter().find(|f| f.stem == stem).unwrap().curve)(&row)
        };
        assert_eq!(
            curve("main-cube-jointvel-far", "fig6-far").as_deref(),
            Some("joint velocity")
        );
        assert_eq!(curve("main-cube-jointvel-far", "fig7-near"), None);
        assert_eq!(curve("main-cube-eepos-near-simple", "fig7-near"), None);
        assert_eq!(
            curve("main-cube-eepos-near-simple", "fig8-ee-features").as_deref(),
            Some("end-effector position, simple features (near)")
        );
        assert_eq!(
            curve("main-sphere-jointpos-near", "fig9-sphere-joint").as_deref(),
            Some("joint position (near)")
        );
    }

    #[test]
    fn the_interval_is_students() {
        let (m, h) = mean_ci(&[1.0, 2.0, 3.0]);
        assert_eq!(m, 2.0);
        // sd 1, n 3: t(2) = 4.303.
        assert!((h - 4.303 / 3f64.sqrt()).abs() < 1e-9);
        assert_eq!(mean_ci(&[5.0]), (5.0, 0.0));
        assert_eq!(t975(100), 1.96);
    }
}
