//! `armrl`: the command line of the armrl training service.

mod bench;
use armrl_run::{config, rundir, signals};
mod eval;
mod logging;
mod plot;
mod roles;
mod supervisor;
mod sweep;
mod tools;

use armrl_actor::env::pusher::IkMethod;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Distributed actor-learner training for robot arms: actor processes simulate robot
/// episodes with rapier, stream every step through an iceoryx2 shared-memory replay service
/// to a SAC or PPO learner, and get its policy weights back.
#[derive(Parser)]
#[command(name = "armrl", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train: start replay, the recorder, the learner and the actors of EXPERIMENT (or go on
    /// with a run: --resume) and watch them until the step budget is done, restarting a
    /// role that dies (Ctrl-C stops cleanly; a second Ctrl-C kills).
    Train(supervisor::TrainArgs),
    /// Join a run served by `armrl train … --listen` on another host: receive its experiment,
    /// run N actors here under this host's supervision (restarts, heartbeats) and stream
    /// their steps to the learner host, keeping each until replay there acknowledges it (a
    /// link that drops loses nothing). Ctrl-C stops this host's actors only; the learner
    /// host's end of the run stops them too.
    Join(supervisor::JoinArgs),
    /// Run a list of experiments × seeds one after another, evaluate each, and write one
    /// results table (CSV and Markdown) under <RUNS_DIR>/sweeps/.
    Sweep(sweep::SweepArgs),
    /// Inspect a robot model.
    Robot {
        #[command(subcommand)]
        which: tools::RobotCmd,
    },
    /// Check an experiment file and print it with every default filled in.
    Check(tools::CheckArgs),
    /// Certificates for an encrypted run across hosts (quic/ endpoints).
    Certs {
        #[command(subcommand)]
        which: tools::CertsCmd,
    },
    /// Evaluate a run's policy (deterministic) on fresh episodes: the task's final distance
    /// (object to goal, or end-effector to target; median, p90), success within 1 and 2 cm,
    /// joint-limit, singularity and safety-box figures; also written as JSON into the run,
    /// with every episode recorded in full as MCAP for Foxglove (RUN_DIR/eval-*.mcap).
    ///
    /// `--policy scripted` runs the scripted pusher (the simulator's true state: stick behind
    /// the object on the goal line, push, stop) through the task's own control mode instead:
    /// what the physics and action space allow, apart from any learner. It takes a run
    /// directory or an experiment file (reports then go to runs/<experiment>/).
    Eval(eval::EvalArgs),
    /// Learning curves of runs against env steps, from their episodes.csv: one curve per
    /// experiment (runs under one runs/<experiment>/ are its seeds), the mean across seeds
    /// with a 95% confidence band; PNG or SVG, the numbers beside it as CSV.
    Plot(plot::PlotArgs),
    /// Measure speed against a baseline run beside it.
    Bench {
        #[command(subcommand)]
        which: BenchCmd,
    },
    /// Print, as JSON, a fingerprint of one seeded episode of a task under a fixed action
    /// pattern (FNV-1a over its observations, frames and rewards): what the Python
    /// package's tests compare its Gymnasium envs with.
    #[command(hide = true)]
    EnvDigest(tools::EnvDigestArgs),
    /// Run one role of a run (the supervisor starts these; useful for debugging).
    Role {
        #[command(subcommand)]
        role: roles::RoleCmd,
    },
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Steps/s and GB/s from 2 publisher processes into replay through iceoryx2 (polling
    /// and sleeping receiver; state steps one per sample and batched as actors send them),
    /// beside loopback TCP and a plain memory copy, for a state step and an image-sized
    /// step.
    Transport(bench::transport::TransportArgs),
    /// One side of `bench transport --across-hosts` (started by it).
    #[command(hide = true)]
    AcrossSide(bench::across::SideArgs),
    /// Pusher env steps/s on one core for every control mode and object, beside Gymnasium's
    /// MuJoCo Pusher-v5 with --python, and the contact fidelity of the physics settings.
    Env(bench::env::EnvBenchArgs),
    /// The main job split across two simulated hosts (network namespaces joined by a veth
    /// pair, private shared memory each; needs root): the learner host without actors and
    /// an actor host with them, over Zenoh, beside the same job on one host, in env steps/s.
    Hosts(bench::hosts::HostsBenchArgs),
    /// Many actor hosts (one real-time actor each) joining and leaving at random over QUIC
    /// while the learner host trains (simulated hosts; needs root): every session's steps
    /// sent, acknowledged and inserted, and the learner host's memory and threads over time.
    Churn(bench::churn::ChurnArgs),
    /// A TCP forwarder adding DELAY_MS each way and, at random, stalls, or with --udp a
    /// datagram forwarder dropping LOSS_PERCENT (link delay and loss without the kernel's
    /// netem or nftables; used by the across-hosts tests).
    #[command(hide = true)]
    DelayProxy(bench::delay::DelayProxyArgs),
    /// A publisher process of `bench transport` (started by it).
    #[command(hide = true)]
    TransportPeer(bench::transport::PeerArgs),
    /// SAC updates per second of the learner, as a fraction of the FP32 peak measured in the
    /// same run, and beside PyTorch with --torch (same shapes as its reference script).
    Sac(bench::sac::SacCliArgs),
    /// The visual encoder's convolutions one layer and product at a time (forward, the
    /// weights' gradient, the input's) on the implicit GEMM armrl runs and on the im2col +
    /// GEMM path it replaced, in alternating rounds, each as a fraction of the FP32 peak
    /// measured in the same run.
    Conv(bench::conv::ConvBenchArgs),
    /// The whole loop in env steps/s and updates/s, beside Stable-Baselines3's `learn()` on
    /// the same env with --python (through python/bench/sb3_baseline.py), in alternating
    /// rounds: SAC (`armrl train` of deploy/experiments/sac-pusher-cube-jointvel.yaml against
    /// SB3's SAC with the same network, batch and update ratio) or, with `--algorithm ppo`,
    /// the main job's file against SB3's PPO with the same networks, batch and epochs over a
    /// SubprocVecEnv of one env process per actor.
    E2e(bench::e2e::E2eBenchArgs),
    /// What recording episodes costs the actors: the real `armrl train` of the task's file
    /// (pusher: the main job; reacher: the paper's visual reacher, within its random steps)
    /// with no episode recorded, the default (every 10th of actor 0) and every episode (the
    /// recorder's writer at idle priority, then at normal), in alternating rounds; actor
    /// steps/s from episodes.csv, the loss against none, and the episodes written.
    Record(bench::record::RecordBenchArgs),
    /// What the live view (`armrl train --live`) costs training: the main job without it,
    /// with it and no client, with one client reading every channel and with one that never
    /// reads, in alternating rounds (env steps/s over the baseline of the same round; the
    /// clients' messages and the live view's drops).
    Live(bench::live::LiveBenchArgs),
    /// The longest pause a replay snapshot makes an actor see: the real replay service
    /// restored from a full ring of the visual reacher's camera steps, snapshotting every
    /// --every-s, while an actor publishes at --rate; replay waiting for each snapshot (the
    /// baseline) and writing it in the background (the default), in one run. Needs twice
    /// the ring's size free in --dir and in memory.
    Snapshot(bench::snapshot::SnapshotBenchArgs),
    /// What durable acknowledgements cost: the real `armrl train` of the main job and of the
    /// visual reacher with replay.durability none and log, in alternating rounds (env
    /// steps/s and the ratio, the log's bytes and syncs per second), and the recovery time
    /// of a restarted replay from a snapshot of a 1M-step ring and a log of 1M steps.
    Durability(bench::durability::DurabilityBenchArgs),
    /// Large messages both ways at once over one Zenoh link for minutes (the pattern of
    /// upstream zenoh#2557, whose TLS link crashes under it): the QUIC link with mutual TLS,
    /// then plain TCP for the ratio; every message checked whole and in order.
    LinkStress(bench::link_stress::LinkStressArgs),
    /// PPO: the learner's minibatch step beside PyTorch with --torch (the golden test's
    /// reference, same shapes and loss), and the whole loop (`armrl train` of
    /// deploy/experiments/pusher-cube-jointvel.yaml, the main job: actors, queue table, learner) in
    /// env steps/s beside the bare env on one core, with where the time goes.
    Ppo(bench::ppo::PpoBenchArgs),
}

/// The PyTorch PPO reference `armrl bench ppo --torch` runs.
const PPO_REFERENCE: &str = "learner/tests/golden/ppo.py";

/// A number of seconds: finite, 0 or more, at most a day.
fn parse_seconds(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if (0.0..=86_400.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{text} is out of range 0..=86400 seconds"))
    }
}

fn main() -> ExitCode {
    // iceoryx2 logs to stderr; keep it to real problems unless IOX2_LOG_LEVEL says otherwise.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    // A GEMM path this CPU cannot run (or a misspelt one) is refused before any work.
    if let Err(e) = armrl_policy::gemm::requested() {
        eprintln!("armrl: {e}");
        return ExitCode::from(2);
    }
    let result = match cli.command {
        Cmd::Train(args) => supervisor::train(&args).and_then(|outcome| match outcome.run_dir {
            Some(run_dir) if outcome.code == 0 && args.eval_episodes > 0 => {
                println!(
                    "armrl: evaluating the final policy (armrl eval {} --episodes {}):",
                    run_dir.display(),
                    args.eval_episodes
                );
                eval::run(&eval::EvalArgs {
                    run_dir,
                    episodes: args.eval_episodes,
                    checkpoint: None,
                    ik: None,
                    no_mcap: false,
                    policy: eval::PolicyKind::Learned,
                    newest: false,
                    noise_scale: 0.0,
                    // The live view goes on with the evaluation, on the same address.
                    live: args.live.clone(),
                    live_wait_s: 10.0,
                })
            }
            _ => Ok(outcome.code),
        }),
        Cmd::Join(args) => supervisor::join(&args),
        Cmd::Sweep(args) => sweep::run(&args),
        Cmd::Check(args) => tools::check(&args),
        Cmd::Certs { which } => tools::certs(&which),
        Cmd::EnvDigest(args) => tools::env_digest(&args).map(|()| 0),
        Cmd::Robot { which } => tools::robot(&which),
        Cmd::Eval(args) => eval::run(&args),
        Cmd::Plot(args) => plot::run(&args).map(|()| 0),
        Cmd::Bench { which } => match which {
            BenchCmd::Hosts(args) => bench::hosts::run(&args).map(|()| 0),
            BenchCmd::Churn(args) => bench::churn::run(&args).map(|()| 0),
            BenchCmd::DelayProxy(args) => bench::delay::proxy(&args).map(|()| 0),
            BenchCmd::Env(args) => bench::env::run(&args).map(|()| 0),
            BenchCmd::Transport(args) if args.across_hosts => bench::across::run(&args).map(|()| 0),
            BenchCmd::Transport(args) => bench::transport::run(&args).map(|()| 0),
            BenchCmd::AcrossSide(args) => bench::across::side(&args).map(|()| 0),
            BenchCmd::TransportPeer(args) => bench::transport::peer(&args).map(|()| 0),
            BenchCmd::E2e(args) => bench::e2e::run(&args).map(|()| 0),
            BenchCmd::Record(args) => bench::record::run(&args).map(|()| 0),
            BenchCmd::Live(args) => bench::live::run(&args).map(|()| 0),
            BenchCmd::Snapshot(args) => bench::snapshot::run(&args).map(|()| 0),
            BenchCmd::Durability(args) => bench::durability::run(&args).map(|()| 0),
            BenchCmd::LinkStress(args) => bench::link_stress::run(&args).map(|()| 0),
            BenchCmd::Ppo(args) => bench::ppo::run(&args).map(|()| 0),
            BenchCmd::Sac(args) => bench::sac::run(&args.resolve()).map(|()| 0),
            BenchCmd::Conv(args) => bench::conv::run(&args).map(|()| 0),
        },
        Cmd::Role { role } => {
            logging::init_role();
            roles::run(role, signals::install()).map(|()| 0)
        }
    };
    match result {
        Ok(code) => ExitCode::from(code as u8),
        Err(e) => {
            armrl_proto::log_line!("armrl: {e:#}");
            match e.downcast_ref::<armrl_run::rundir::SummaryUnwritten>() {
                Some(_) => ExitCode::from(armrl_run::rundir::SummaryUnwritten::EXIT_CODE as u8),
                None => ExitCode::from(1),
            }
        }
    }
}

/// `--noise-scale`: a number from 0 to 10.
fn parse_noise_scale(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(k) if k.is_finite() && (0.0..=10.0).contains(&k) => Ok(k),
        _ => Err(format!(
            "`{s}` is not a noise scale: use a number from 0 to 10"
        )),
    }
}

/// `--ik dls|qp`.
fn parse_ik(s: &str) -> Result<IkMethod, String> {
    match s {
        "dls" => Ok(IkMethod::Dls),
        "qp" => Ok(IkMethod::Qp),
        _ => Err(format!("`{s}` is not an inverse kinematics: use dls or qp")),
    }
}
