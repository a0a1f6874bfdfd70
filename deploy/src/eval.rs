//! `armrl eval RUN_DIR`: the deterministic policy (the mean action, squashed; sampled with
//! `--noise-scale`) of a run's newest or a named checkpoint on fresh episode seeds; reports
//! the task metric the way the pusher paper does — final object-to-goal distance — as
//! median, p90 and success rates.
//! `--policy scripted` runs the scripted pusher instead, on a run's or an experiment
//! file's task: what this physics and action space allow, apart from any learner.

use crate::config::Experiment;
use crate::rundir::{RunDir, write_json};
use anyhow::{Context, Result};
use armrl_actor::env::pusher::{IkMethod, Pusher};
use armrl_actor::env::scripted::ScriptedPush;
use armrl_actor::env::{Env, StepType};
use armrl_policy::FrameStack;
use std::path::{Path, PathBuf};

/// Which policy `armrl eval` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyKind {
    /// The run's trained policy (its mean action, squashed).
    Learned,
    /// The scripted pusher (`armrl_actor::env::scripted`): the simulator's true state,
    /// stick behind the object on the goal line, push, stop. Pusher only.
    Scripted,
}

/// Options of `armrl eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Run directory created by `armrl train` (or, with --policy scripted, an
    /// experiment file).
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    /// The policy: the run's trained one, or the scripted pusher.
    #[arg(long, value_enum, default_value = "learned")]
    pub policy: PolicyKind,
    /// Episodes to run.
    #[arg(long, default_value_t = 20)]
    pub episodes: u64,
    /// A checkpoint file (default: the run's newest).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// End-effector runs only: evaluate under this inverse kinematics (dls or qp)
    /// instead of the one the policy was trained with.
    #[arg(long, value_parser = crate::parse_ik)]
    pub ik: Option<IkMethod>,
    /// Do not record the episodes as MCAP.
    #[arg(long)]
    pub no_mcap: bool,
    /// Evaluate the checkpoint's newest policy, not the averaged one it carries
    /// (learner.policy_average_updates); the report is named eval-<checkpoint>-newest.
    #[arg(long)]
    pub newest: bool,
    /// Sample the actions as the actors do, with the policy's σ times this (0: the
    /// deterministic mean, what every learning figure uses; 1: the training noise): how
    /// much of a result comes from the noise. The report is named
    /// eval-<checkpoint>-noise<K>.
    #[arg(long, default_value_t = 0.0, value_parser = crate::parse_noise_scale)]
    pub noise_scale: f32,
    /// Serve the episodes live over the Foxglove WebSocket protocol as they are recorded
    /// (as `armrl train --live`): ws://ADDR, 127.0.0.1:8765 without one. The evaluation
    /// waits for the first client (at most 5 minutes) before its first episode; each
    /// recorded episode plays at simulated speed, and it waits at the end until its last
    /// episode has played (at most 2 minutes).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub live: Option<String>,
    /// With --live: how long to wait for the first client, s (`train --live` gives its
    /// evaluation a few seconds: a client of the training reconnects by then).
    #[arg(skip = 300.0)]
    pub live_wait_s: f64,
}

/// What acts in an evaluation episode: the trained policy, or the scripted one.
trait Acting<E: Env + ?Sized> {
    /// A new episode has started in `env`.
    fn reset(&mut self, env: &E);
    /// The action for observation `obs` of `env`.
    fn act(&mut self, env: &E, obs: &[f32], action: &mut [f32]);
    /// `env` has stepped.
    fn observe(&mut self, env: &E);
}

/// The trained policy (deterministic) and the frames it reads.
struct Learned {
    policy: armrl_run::policy::Policy,
    frames: FrameStack,
    /// Per action element: steps whose mean lay beyond the action bound (|μ| > 1 before
    /// PPO's clip; |μ| > [`armrl_policy::acting::SAC_SATURATED_MEAN`] before SAC's tanh), where the action
    /// saturates and a small change of the mean changes nothing the env sees.
    beyond_bound: Vec<u64>,
    acted: u64,
    /// Sampled actions: the scale on σ, the generator (reseeded per episode from the
    /// evaluation seed stream) and its draws.
    noise: Option<(f32, rand_chacha::ChaCha8Rng, Vec<f32>)>,
    episodes: u64,
}

impl Acting<dyn Env> for Learned {
    fn reset(&mut self, env: &dyn Env) {
        self.frames.reset(env.image().unwrap_or(&[]));
        if let Some((_, rng, _)) = &mut self.noise {
            use rand::SeedableRng;
            *rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                armrl_run::policy::eval_seed(self.episodes) ^ 0x006e_6f69_7365,
            );
        }
        self.episodes += 1;
    }

    fn act(&mut self, _env: &dyn Env, obs: &[f32], action: &mut [f32]) {
        match &mut self.noise {
            Some((scale, rng, draws)) => {
                use rand::Rng;
                for d in draws.iter_mut() {
                    *d = *scale * rng.sample::<f32, _>(rand_distr::StandardNormal);
                }
                self.policy
                    .sample(obs, self.frames.as_slice(), Some(draws), action);
            }
            None => self.policy.act(obs, self.frames.as_slice(), action),
        }
        let bound = self.policy.acting.saturation_bound();
        let (mean, _) = self.policy.last_distribution();
        for (n, m) in self.beyond_bound.iter_mut().zip(mean) {
            *n += u64::from(m.abs() > bound);
        }
        self.acted += 1;
    }

    fn observe(&mut self, env: &dyn Env) {
        self.frames.push(env.image().unwrap_or(&[]));
    }
}

impl Acting<Pusher> for ScriptedPush {
    fn reset(&mut self, env: &Pusher) {
        ScriptedPush::reset(self, env);
    }

    fn act(&mut self, env: &Pusher, _obs: &[f32], action: &mut [f32]) {
        ScriptedPush::act(self, env, action);
    }

    fn observe(&mut self, _env: &Pusher) {}
}

pub use armrl_run::policy::newest_checkpoint;

/// The q-quantile (0..=1) of sorted values, by linear interpolation.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = q * (sorted.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] * (1.0 - f) + sorted[j] * f
}

/// What the episodes of an evaluation came to.
#[derive(Debug, Default)]
struct Outcome {
    distances: Vec<f64>,
    returns: Vec<f64>,
    steps: u64,
    limit_steps: u64,
    /// Per joint of `joints`: steps at its lower and at its upper limit.
    per_joint: Vec<[u64; 2]>,
    joints: Vec<armrl_actor::robot::JointInfo>,
    singular_steps: u64,
    box_exits: u64,
}

/// Runs `episodes` episodes of `env` on the evaluation seeds with `actor` choosing the
/// actions, recording each step when `recorder` is given.
fn evaluate<E: Env + ?Sized>(
    env: &mut E,
    actor: &mut impl Acting<E>,
    action_dim: usize,
    episodes: u64,
    mut recorder: Option<&mut armrl_recorder::mcap::Recorder>,
) -> Result<Outcome> {
    // Recorded time: simulated time, episodes one after another, from now.
    let dt_ns = (f64::from(env.control_dt_s()) * 1e9) as u64;
    let mut t_ns = armrl_recorder::mcap::now_ns();
    let record_step = |rec: &mut armrl_recorder::mcap::Recorder,
                       env: &E,
                       t_ns: u64,
                       ep: u64,
                       step: u32,
                       reward: f32|
     -> Result<()> {
        let stats = armrl_actor::env::scene::step_stats(env, ep, step, reward);
        let image = env
            .camera()
            .map(|(rgb, width, height)| armrl_recorder::mcap::Image { rgb, width, height });
        // The shapes with an episode's first frame only, as the actors send them.
        rec.step(0, t_ns, &env.scene_with(step == 0), image, &stats)
    };
    let mut action = vec![0.0; action_dim];
    let joints = env.joints().to_vec();
    let mut out = Outcome {
        per_joint: vec![[0; 2]; joints.len().min(armrl_actor::env::MAX_ARM_JOINTS)],
        joints,
        ..Outcome::default()
    };
    for ep in 0..episodes {
        // Evaluation seeds: a stream of their own, apart from the actors' training seeds.
        let mut obs = env
            .reset(armrl_run::policy::eval_seed(ep))
            .observation
            .to_vec();
        actor.reset(env);
        if let Some(rec) = recorder.as_deref_mut() {
            record_step(rec, env, t_ns, ep, 0, 0.0)?;
        }
        let mut ret = 0.0f64;
        let mut step = 0u32;
        loop {
            actor.act(env, &obs, &mut action);
            let ts = env.step(&action);
            let reward = ts.reward;
            ret += f64::from(reward);
            obs.copy_from_slice(ts.observation);
            let last = ts.step_type == StepType::Last;
            actor.observe(env);
            step += 1;
            t_ns += dt_ns;
            if let Some(rec) = recorder.as_deref_mut() {
                record_step(rec, env, t_ns, ep, step, reward)?;
            }
            if last {
                break;
            }
        }
        let m = env.metrics();
        if let Some(rec) = recorder.as_deref_mut() {
            rec.episode(
                t_ns,
                &serde_json::json!({
                    "episode": ep,
                    "return": ret,
                    "final_distance_m": m.task_distance_m,
                    "steps": m.steps,
                    "joint_limit_steps": m.joint_limit_steps,
                    "near_singular_steps": m.near_singular_steps,
                    "box_exits": m.box_exits,
                }),
            )?;
        }
        // A gap of one second between episodes on the recording's time line.
        t_ns += 1_000_000_000;
        out.distances.push(f64::from(m.task_distance_m));
        out.returns.push(ret);
        out.steps += u64::from(m.steps);
        out.limit_steps += u64::from(m.joint_limit_steps);
        for (total, episode) in out.per_joint.iter_mut().zip(m.joint_limit_steps_per_joint) {
            total[0] += u64::from(episode[0]);
            total[1] += u64::from(episode[1]);
        }
        out.singular_steps += u64::from(m.near_singular_steps);
        out.box_exits += u64::from(m.box_exits);
    }
    Ok(out)
}

/// Runs the evaluation and prints and writes its report.
pub fn run(args: &EvalArgs) -> Result<i32> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .ok();
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    anyhow::ensure!(
        args.noise_scale == 0.0 || args.policy == PolicyKind::Learned,
        "--noise-scale samples a trained policy's actions; the scripted pusher has no noise"
    );
    match args.policy {
        PolicyKind::Learned => run_learned(args),
        PolicyKind::Scripted => run_scripted(args),
    }
}

fn ik_name(ik: IkMethod) -> &'static str {
    match ik {
        IkMethod::Dls => "dls",
        IkMethod::Qp => "qp",
    }
}

fn control_name(exp: &Experiment) -> String {
    serde_json::to_value(exp.env.pusher.control)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_else(|| "?".into())
}

fn recorder_at(args: &EvalArgs, path: PathBuf) -> Result<Option<armrl_recorder::mcap::Recorder>> {
    (!args.no_mcap)
        .then(|| armrl_recorder::mcap::Recorder::create(&path))
        .transpose()
}

/// The live view of `--live`, serving `recorder`'s channels.
fn serve_live(
    args: &EvalArgs,
    recorder: Option<&armrl_recorder::mcap::Recorder>,
    name: &str,
) -> Result<Option<armrl_recorder::live::Live>> {
    use armrl_recorder::live;
    let Some(addr) = args.live.as_deref() else {
        return Ok(None);
    };
    let Some(recorder) = recorder else {
        anyhow::bail!("--live serves the episodes' recording, which --no-mcap turns off");
    };
    let addr = live::parse_address(addr)?;
    let served = live::Live::serve(live::bind(addr)?, &format!("armrl eval {name}"), name)?;
    if let Some(w) = live::exposure_warning(&addr) {
        eprintln!("{w}");
    }
    recorder.serve_live(&served);
    eprintln!(
        "armrl: live view on ws://{addr} (Foxglove: Open connection → Foxglove WebSocket; layout deploy/foxglove/armrl.json); waiting up to {:.0} s for a client before the first episode",
        args.live_wait_s
    );
    let t0 = std::time::Instant::now();
    while served.connected() == 0 && t0.elapsed().as_secs_f64() < args.live_wait_s {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    if served.connected() == 0 {
        eprintln!("armrl: no live client came; evaluating without one");
    }
    Ok(Some(served))
}

/// With a client watching, waits (at most 2 minutes) until the live view has played the
/// last episode.
fn play_out(live: Option<armrl_recorder::live::Live>) {
    let Some(live) = live else { return };
    let t0 = std::time::Instant::now();
    if live.connected() > 0 && live.playing() {
        eprintln!("armrl: the live view is playing the last episode (Ctrl-C stops)");
    }
    while live.connected() > 0 && live.playing() && t0.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let c = live.counts();
    eprintln!(
        "armrl: live view: {} clients, {} episodes played ({} passed over), {} messages sent, {} dropped",
        c.clients, c.episodes_played, c.episodes_passed_over, c.messages_sent, c.messages_dropped
    );
}

fn run_learned(args: &EvalArgs) -> Result<i32> {
    let run_dir = RunDir::new(args.run_dir.clone());
    // Evaluation reads the config and a checkpoint and runs the env in this process: the
    // message protocol of the run does not matter.
    let (mut exp, info) = run_dir.read_any_protocol()?;
    anyhow::ensure!(
        exp.env.task != armrl_actor::Task::Gymnasium,
        "{} trained on Gymnasium's {}, which only Python builds: evaluate it from the Python package, armrl.eval({:?}) (README, From Python)",
        run_dir.path().display(),
        exp.env.gymnasium.id,
        run_dir.path().display().to_string()
    );
    let trained_ik = exp.env.pusher.ik;
    let ee = exp.env.task == armrl_actor::Task::Pusher && exp.env.pusher.control.is_end_effector();
    if let Some(ik) = args.ik {
        anyhow::ensure!(
            ee,
            "--ik applies to the pusher's end-effector control only; {} is {}",
            run_dir.path().display(),
            match exp.env.task {
                armrl_actor::Task::Pusher => format!("{} control", control_name(&exp)),
                armrl_actor::Task::Reacher => "the reacher".into(),
                armrl_actor::Task::Gymnasium => format!("Gymnasium's {}", exp.env.gymnasium.id),
            }
        );
        exp.env.pusher.ik = ik;
    }
    let policy =
        armrl_run::policy::Policy::load(&run_dir, args.checkpoint.as_deref(), args.newest)?;
    let (ckpt, averaged) = (policy.checkpoint.clone(), policy.averaged);
    let mut env = armrl_actor::make_env(&exp.env).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut learned = Learned {
        frames: FrameStack::for_policy(&policy.shape),
        beyond_bound: vec![0; policy.action_dim],
        acted: 0,
        noise: (args.noise_scale > 0.0).then(|| {
            use rand::SeedableRng;
            (
                args.noise_scale,
                rand_chacha::ChaCha8Rng::seed_from_u64(0),
                vec![0.0; policy.action_dim],
            )
        }),
        episodes: 0,
        policy,
    };
    let stem = ckpt
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("checkpoint")
        .to_string();
    let suffix = match args.ik {
        Some(ik) if ik != trained_ik => format!("-{}", ik_name(ik)),
        _ => String::new(),
    };
    let name = format!(
        "eval-{stem}{suffix}{}{}",
        if args.newest { "-newest" } else { "" },
        if args.noise_scale > 0.0 {
            format!("-noise{}", args.noise_scale)
        } else {
            String::new()
        }
    );
    let mut recorder = recorder_at(args, run_dir.path().join(format!("{name}.mcap")))?;
    let live = serve_live(args, recorder.as_ref(), &name)?;
    let outcome = evaluate(
        env.as_mut(),
        &mut learned,
        info.action_dim,
        args.episodes,
        recorder.as_mut(),
    )?;
    let what = format!(
        "{} ({}{}policy{})",
        ckpt.display(),
        if args.noise_scale > 0.0 {
            format!("sampled with σ × {}, ", args.noise_scale)
        } else {
            "deterministic ".to_string()
        },
        if averaged { "averaged " } else { "" },
        if ee {
            format!(", {} inverse kinematics", ik_name(exp.env.pusher.ik))
        } else {
            String::new()
        }
    );
    let acted = learned.acted.max(1) as f64;
    let beyond: Vec<f64> = learned
        .beyond_bound
        .iter()
        .map(|n| *n as f64 / acted)
        .collect();
    let extra = serde_json::json!({
        "action_mean_beyond_bound_fraction": beyond,
        "run_dir": run_dir.path(),
        "checkpoint": ckpt,
        "policy": "learned",
        "weights": if averaged { "average" } else { "newest" },
        "noise_scale": args.noise_scale,
        "ik": ee.then(|| ik_name(exp.env.pusher.ik)),
        "trained_with_ik": ee.then(|| ik_name(trained_ik)),
    });
    let code = report(
        args,
        &exp,
        &outcome,
        extra,
        &what,
        &run_dir.path().join(format!("{name}.json")),
        recorder,
    )?;
    // Beside the run's curves, if it keeps them: `eval/…` (`eval-newest/…`,
    // `eval-noise0.5/…`, `eval-qp/…` for the other kinds), at the run's env steps; only
    // for the run's newest checkpoint, whose steps those are.
    let group = format!(
        "eval{}",
        name.strip_prefix(&format!("eval-{stem}")).unwrap_or("")
    );
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if armrl_run::policy::newest_checkpoint(run_dir.path()).is_ok_and(|n| same(&n, &ckpt)) {
        tensorboard_eval(run_dir.path(), &group, &outcome);
    }
    play_out(live);
    let saturated: Vec<String> = beyond
        .iter()
        .enumerate()
        .filter(|(_, f)| **f > 0.0)
        .map(|(i, f)| format!("action[{i}] in {:.1}%", 100.0 * f))
        .collect();
    if !saturated.is_empty() {
        println!(
            "  the policy's mean beyond the action bound (the action saturated): {}",
            saturated.join(", ")
        );
    }
    Ok(code)
}

/// The scripted pusher on a run's or an experiment file's task. Reports go into the run
/// directory, or for an experiment file into `runs/<experiment>/`.
fn run_scripted(args: &EvalArgs) -> Result<i32> {
    anyhow::ensure!(
        args.checkpoint.is_none(),
        "--checkpoint applies to --policy learned only: the scripted policy has no weights"
    );
    let (exp, out_dir) = if args.run_dir.is_dir() {
        (
            RunDir::new(args.run_dir.clone()).read_any_protocol()?.0,
            args.run_dir.clone(),
        )
    } else {
        let exp = Experiment::load(&args.run_dir).map_err(|e| anyhow::anyhow!("{e}"))?;
        let dir = PathBuf::from("runs").join(&exp.experiment);
        (exp, dir)
    };
    anyhow::ensure!(
        exp.env.task == armrl_actor::Task::Pusher,
        "--policy scripted drives the pusher task only; {} is the {:?} task",
        args.run_dir.display(),
        exp.env.task
    );
    let mut cfg = exp.env.pusher.clone();
    if let Some(ik) = args.ik {
        anyhow::ensure!(
            cfg.control.is_end_effector(),
            "--ik applies to the pusher's end-effector control only; {} is {} control",
            args.run_dir.display(),
            control_name(&exp)
        );
        cfg.ik = ik;
    }
    let mut env = Pusher::new(&cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
    let action_dim = env.spec().action_dim;
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let name = "eval-scripted";
    let mut recorder = recorder_at(args, out_dir.join(format!("{name}.mcap")))?;
    let live = serve_live(args, recorder.as_ref(), name)?;
    let mut scripted = ScriptedPush::for_env(&env).map_err(|e| anyhow::anyhow!("{e}"))?;
    let outcome = evaluate(
        &mut env,
        &mut scripted,
        action_dim,
        args.episodes,
        recorder.as_mut(),
    )?;
    let ee = cfg.control.is_end_effector();
    let what = format!(
        "the scripted pusher on {} ({} control{}, {:?} start, {:?})",
        args.run_dir.display(),
        control_name(&exp),
        if ee {
            format!(", {} inverse kinematics", ik_name(cfg.ik))
        } else {
            String::new()
        },
        cfg.start,
        cfg.object,
    );
    let extra = serde_json::json!({
        "source": args.run_dir,
        "policy": "scripted",
        "object": cfg.object,
        "start": cfg.start,
        "ik": ee.then(|| ik_name(cfg.ik)),
    });
    let code = report(
        args,
        &exp,
        &outcome,
        extra,
        &what,
        &out_dir.join(format!("{name}.json")),
        recorder,
    )?;
    play_out(live);
    Ok(code)
}

/// Writes the report (JSON, with `extra`'s fields) and prints its summary.
fn report(
    args: &EvalArgs,
    exp: &Experiment,
    o: &Outcome,
    extra: serde_json::Value,
    what: &str,
    out: &Path,
    recorder: Option<armrl_recorder::mcap::Recorder>,
) -> Result<i32> {
    let distance_name = match exp.env.task {
        armrl_actor::Task::Pusher => "object to goal",
        armrl_actor::Task::Reacher => "end-effector to target",
        armrl_actor::Task::Gymnasium => "the env's task distance",
    };
    let mut sorted = o.distances.clone();
    sorted.sort_by(f64::total_cmp);
    let n = o.distances.len() as f64;
    let within = |m: f64| o.distances.iter().filter(|d| **d <= m).count() as f64 / n;
    let mean_return = o.returns.iter().sum::<f64>() / n;
    let limit = o.limit_steps as f64 / o.steps.max(1) as f64;
    let singular = o.singular_steps as f64 / o.steps.max(1) as f64;
    let steps = o.steps.max(1) as f64;
    let per_joint: Vec<serde_json::Value> = o
        .joints
        .iter()
        .zip(&o.per_joint)
        .map(|(j, [lower, upper])| {
            serde_json::json!({
                "joint": j.name,
                "lower_rad": j.lower,
                "upper_rad": j.upper,
                "at_lower_fraction": *lower as f64 / steps,
                "at_upper_fraction": *upper as f64 / steps,
            })
        })
        .collect();
    let at_limits = limit_occupancy_line(&o.joints, &o.per_joint, steps);
    let mut report = serde_json::json!({
        "episodes": args.episodes,
        "task": exp.env.task,
        "control": (exp.env.task == armrl_actor::Task::Pusher).then_some(exp.env.pusher.control),
        "final_distance_m": {
            "median": quantile(&sorted, 0.5),
            "p90": quantile(&sorted, 0.9),
            "mean": o.distances.iter().sum::<f64>() / n,
        },
        "success_rate": { "within_1cm": within(0.01), "within_2cm": within(0.02) },
        "mean_return": mean_return,
        "joint_limit_step_fraction": limit,
        "joint_limits": per_joint,
        "near_singular_step_fraction": singular,
        "box_exits_per_episode": o.box_exits as f64 / n,
        "distance": distance_name,
        "distances_m": o.distances,
    });
    if let (Some(r), serde_json::Value::Object(extra)) = (report.as_object_mut(), extra) {
        r.extend(extra);
    }
    write_json(out, &report)?;
    let recording = match recorder {
        Some(rec) => format!(
            "\n  episodes recorded in {} (open it in Foxglove)",
            rec.finish()?.display()
        ),
        None => String::new(),
    };
    println!(
        "{} episodes of {what}:\n  final {} distance: median {:.1} cm, p90 {:.1} cm\n  success: {:.0}% within 1 cm, {:.0}% within 2 cm; mean return {:.1}\n  steps at a joint limit {:.1}%{at_limits}, near a singularity {:.1}%; safety box exits per episode {:.2}\n  written to {}{recording}",
        args.episodes,
        distance_name,
        100.0 * quantile(&sorted, 0.5),
        100.0 * quantile(&sorted, 0.9),
        100.0 * within(0.01),
        100.0 * within(0.02),
        mean_return,
        100.0 * limit,
        100.0 * singular,
        o.box_exits as f64 / n,
        out.display()
    );
    Ok(0)
}

/// Writes an evaluation's figures into the run's TensorBoard files (`RUN_DIR/tb/`, when the
/// run keeps them) as `group/…` at the env steps its `summary.json` gives; an evaluation of
/// the same steps again adds nothing. A failure is a warning: the report is written.
fn tensorboard_eval(run_dir: &Path, group: &str, o: &Outcome) {
    let dir = run_dir.join("tb");
    if !dir.is_dir() || o.distances.is_empty() {
        return;
    }
    let steps =
        armrl_run::records::Summary::read(&run_dir.join("summary.json")).map_or(0, |s| s.env_steps);
    let mut sorted = o.distances.clone();
    sorted.sort_by(f64::total_cmp);
    let n = o.distances.len() as f64;
    let within = |m: f64| o.distances.iter().filter(|d| **d <= m).count() as f64 / n;
    let figures = [
        ("final_distance_cm_median", 100.0 * quantile(&sorted, 0.5)),
        ("final_distance_cm_p90", 100.0 * quantile(&sorted, 0.9)),
        (
            "final_distance_cm_mean",
            100.0 * o.distances.iter().sum::<f64>() / n,
        ),
        ("success_within_1cm", within(0.01)),
        ("success_within_2cm", within(0.02)),
        ("mean_return", o.returns.iter().sum::<f64>() / n),
        (
            "joint_limit_step_fraction",
            o.limit_steps as f64 / o.steps.max(1) as f64,
        ),
    ];
    let tagged: Vec<(String, f32)> = figures
        .iter()
        .map(|(t, v)| (format!("{group}/{t}"), *v as f32))
        .collect();
    let tagged: Vec<(&str, f32)> = tagged.iter().map(|(t, v)| (t.as_str(), *v)).collect();
    let written = armrl_run::tensorboard::EventWriter::append(&dir).and_then(|mut w| {
        w.scalars(steps, &tagged)?;
        w.flush()
    });
    if let Err(e) = written {
        eprintln!("armrl: warning: the evaluation is not in the run's TensorBoard curves: {e:#}");
    }
}

/// " (wrist_1_joint at its lower limit −3.14 rad in 93.0 %, …)": the joints that spent
/// any step at a limit, most occupied first; empty if none did.
fn limit_occupancy_line(
    joints: &[armrl_actor::robot::JointInfo],
    per_joint: &[[u64; 2]],
    steps: f64,
) -> String {
    let mut at: Vec<(f64, String)> = Vec::new();
    for (j, counts) in joints.iter().zip(per_joint) {
        for (n, side, limit) in [(counts[0], "lower", j.lower), (counts[1], "upper", j.upper)] {
            if n > 0 {
                let fraction = n as f64 / steps;
                at.push((
                    fraction,
                    format!(
                        "{} at its {side} limit {limit:.2} rad in {:.1}%",
                        j.name,
                        100.0 * fraction
                    ),
                ));
            }
        }
    }
    if at.is_empty() {
        return String::new();
    }
    at.sort_by(|a, b| b.0.total_cmp(&a.0));
    let parts: Vec<String> = at.into_iter().map(|(_, s)| s).collect();
    format!(" ({})", parts.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limit_occupancy_names_the_joints_at_a_limit_most_occupied_first() {
        let joint = |name: &str| armrl_actor::robot::JointInfo {
            name: name.into(),
            lower: -std::f32::consts::PI,
            upper: std::f32::consts::PI,
            velocity: 3.2,
            effort: 28.0,
        };
        let joints = [joint("shoulder"), joint("wrist_1_joint"), joint("wrist_2")];
        assert_eq!(limit_occupancy_line(&joints, &[[0, 0]; 3], 100.0), "");
        assert_eq!(
            limit_occupancy_line(&joints, &[[0, 2], [93, 0], [0, 0]], 100.0),
            " (wrist_1_joint at its lower limit -3.14 rad in 93.0%, shoulder at its upper limit 3.14 rad in 2.0%)"
        );
    }

    #[test]
    fn quantiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 5.0);
        assert!((quantile(&v, 0.9) - 4.6).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
    }
}
