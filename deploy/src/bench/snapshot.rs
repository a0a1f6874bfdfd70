//! `armrl bench snapshot`: the longest pause a replay snapshot makes an actor see. The real
//! replay service (its own thread here) starts from a full ring of the visual reacher's
//! camera steps (160 × 90 RGB, 100k of them by default: 4.3 GB) and snapshots it every few
//! seconds, while an actor publishes steps at a steady rate through the real steps
//! service, with a simulation actor's publisher (it waits for room, and gives a step up
//! after 5 s). Each send's time is the pause the actor sees. Two rounds in one run: the
//! baseline, replay waiting while the snapshot is written, and the default, the snapshot
//! written on its own thread from a copy of the ring (frames shared copy-on-write).

use anyhow::{Context, Result};
use armrl_proto::ipc;
use armrl_proto::{Step, step_flags};
use armrl_replay::buffer::StepRing;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The visual reacher with the paper's settings: its shapes and replay section.
const REACHER: &str = include_str!("../../experiments/reacher-torque-visual-paper.yaml");

/// Options of `armrl bench snapshot`.
#[derive(Debug, Clone, clap::Args)]
pub struct SnapshotBenchArgs {
    /// Camera steps (160 × 90 RGB, 43.2 kB each) in the ring.
    #[arg(long, default_value_t = 100_000)]
    pub frames: usize,
    /// Steps per second the actor publishes.
    #[arg(long, default_value_t = 500.0)]
    pub rate: f64,
    /// Seconds between snapshots.
    #[arg(long, default_value_t = 3.0)]
    pub every_s: f64,
    /// Seconds the actor publishes in each round (long enough for a whole snapshot).
    #[arg(long, default_value_t = 25.0)]
    pub window_s: f64,
    /// Where the snapshot files go [default: a directory in the system's temp dir].
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

/// One round's figures.
#[derive(Debug, serde::Serialize)]
struct Round {
    mode: &'static str,
    steps_sent: u64,
    /// The longest send, s: how long the actor was held.
    longest_pause_s: f64,
    /// Sends longer than 10 ms.
    sends_over_10ms: u64,
    /// Steps given up after waiting 5 s (replay counts them lost).
    steps_given_up: u64,
    /// Replay's: snapshots written (the stop's included), the last one's write time, the
    /// longest replay stopped for one.
    snapshots: u64,
    snapshot_write_s: f64,
    replay_pause_s: f64,
    lost_total: u64,
}

/// Step `t` of an episode of 100, with a frame.
fn step(obs_dim: usize, action_dim: usize, episode: u64, t: u32, seq: u32) -> Step {
    let mut s = Step::zeroed();
    s.actor_id = 0;
    s.episode_id = episode;
    s.t = t;
    s.seq = seq;
    s.obs_dim = obs_dim as u16;
    s.action_dim = action_dim as u16;
    s.flags =
        if t == 0 { step_flags::FIRST } else { 0 } | if t == 99 { step_flags::LAST } else { 0 };
    s.reward = -0.1;
    s.discount = if t == 99 { 0.0 } else { 1.0 };
    s.observation[..obs_dim].fill(0.01 * t as f32);
    s.action[..action_dim].fill(0.1);
    s
}

/// The ring both rounds start from, as a snapshot at `path`.
fn seed_snapshot(path: &Path, frames: usize, obs: usize, act: usize, fb: usize) -> Result<()> {
    let mut ring = StepRing::with_frames(frames, obs, act, fb);
    let mut frame = vec![0u8; fb];
    for i in 0..frames {
        frame.fill((i % 251) as u8);
        let s = step(obs, act, (i / 100) as u64, (i % 100) as u32, i as u32);
        ring.insert_with_frame(&s, &frame)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let mut counts = armrl_replay::snapshot::Counts {
        inserts: frames as u64,
        ..Default::default()
    };
    counts.per_actor[0] = frames as u64;
    counts.next_seq[0] = frames as u64;
    armrl_replay::snapshot::write(path, &ring, None, &counts).map_err(|e| anyhow::anyhow!(e))
}

/// One round: replay restored from `seed` (snapshotting in the background or not), an
/// actor publishing for the window.
fn round(
    args: &SnapshotBenchArgs,
    exp: &crate::config::Experiment,
    info: &crate::rundir::RunInfo,
    dir: &Path,
    seed: &Path,
    background: bool,
) -> Result<Round> {
    let mode = if background { "background" } else { "blocking" };
    let mut info = info.clone();
    info.run_id = format!("bench-snapshot-{}-{mode}", std::process::id());
    let ctx = crate::rundir::context(exp, &info);
    // A hard link: replay's snapshots replace it by a rename and leave the seed whole.
    let snapshot = dir.join(format!("snapshot-{mode}.bin"));
    let _ = std::fs::remove_file(&snapshot);
    std::fs::hard_link(seed, &snapshot)
        .with_context(|| format!("cannot link {} to {}", seed.display(), snapshot.display()))?;
    let persist = armrl_replay::Persist {
        snapshot: Some(snapshot.clone()),
        restore: true,
        background,
    };
    let shutdown = AtomicBool::new(false);
    let (obs, act, fb) = (
        ctx.spec.obs_dim,
        ctx.spec.action_dim,
        ctx.spec.frame.bytes(),
    );
    let node = ipc::node(&format!("armrl-bench-snapshot-{mode}"))?;
    let figures = std::thread::scope(|scope| -> Result<Round> {
        let replay = scope.spawn(|| {
            armrl_replay::run(&exp.replay, &ctx, 7, exp.learner.gamma, &persist, &shutdown)
        });
        let result = (|| -> Result<(u64, f64, u64, u64)> {
            // As a simulation actor's.
            let publisher = ipc::steps_publisher(
                &node,
                &ctx.run_id,
                &ctx.shape,
                fb,
                BackpressureStrategy::RetryUntilDelivered,
            )?;
            let status = ipc::replay_status_service(&node, &ctx.run_id, &ctx.shape)?
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("status subscriber: {e:?}"))?;
            // Replay is up (restored) once it publishes a status.
            let t0 = Instant::now();
            while status
                .receive()
                .map_err(|e| anyhow::anyhow!("status: {e:?}"))?
                .is_none()
            {
                anyhow::ensure!(
                    !replay.is_finished() && t0.elapsed() < Duration::from_secs(300),
                    "replay did not come up"
                );
                std::thread::sleep(Duration::from_millis(10));
            }
            publisher
                .update_connections()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let period = Duration::from_secs_f64(1.0 / args.rate);
            let start = Instant::now();
            let mut frame = vec![0u8; fb];
            let (mut sent, mut longest, mut over, mut given_up) = (0u64, 0f64, 0u64, 0u64);
            let first = args.frames as u64;
            while start.elapsed().as_secs_f64() < args.window_s {
                let i = first + sent;
                frame.fill((i % 251) as u8);
                let s = step(obs, act, i / 100, (i % 100) as u32, i as u32);
                let t = Instant::now();
                let mut sample = publisher
                    .loan_slice_uninit(fb)
                    .map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
                *sample.user_header_mut() = s;
                let n = sample
                    .write_from_slice(&frame)
                    .send()
                    .map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
                let took = t.elapsed().as_secs_f64();
                longest = longest.max(took);
                over += u64::from(took > 0.010);
                given_up += u64::from(n == 0);
                sent += 1;
                // The steady rate: the next send at its time (none made up after a pause).
                let next = start + period.mul_f64(sent as f64);
                if let Some(wait) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            Ok((sent, longest, over, given_up))
        })();
        shutdown.store(true, Ordering::Relaxed);
        let summary = replay
            .join()
            .map_err(|_| anyhow::anyhow!("replay panicked"))?
            .map_err(|e| anyhow::anyhow!("replay: {e}"))?;
        let (steps_sent, longest_pause_s, sends_over_10ms, steps_given_up) = result?;
        Ok(Round {
            mode,
            steps_sent,
            longest_pause_s,
            sends_over_10ms,
            steps_given_up,
            snapshots: summary.snapshots,
            snapshot_write_s: summary.snapshot_s,
            replay_pause_s: summary.snapshot_pause_s,
            lost_total: summary.lost_total,
        })
    });
    let _ = std::fs::remove_file(&snapshot);
    figures
}

/// Runs the benchmark and prints its table.
pub fn run(args: &SnapshotBenchArgs) -> Result<()> {
    anyhow::ensure!(args.frames >= 2, "--frames must be at least 2");
    anyhow::ensure!(
        args.rate > 0.0 && args.window_s > args.every_s && args.every_s > 0.0,
        "--rate must be positive and --window-s longer than --every-s (> 0)"
    );
    let mut exp = crate::config::Experiment::from_text(
        REACHER,
        Path::new("reacher-torque-visual-paper.yaml"),
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    exp.replay.capacity = args.frames;
    exp.replay.snapshot_every_s = args.every_s;
    // The snapshot's pause alone (`armrl bench durability` measures the log).
    exp.replay.durability = armrl_replay::Durability::None;
    let spec = armrl_actor::make_env(&exp.env)?.spec();
    let info = crate::rundir::RunInfo {
        run_id: String::new(),
        protocol_version: armrl_proto::PROTOCOL_VERSION,
        obs_dim: spec.obs_dim,
        action_dim: spec.action_dim,
        frame: [spec.frame.width, spec.frame.height, spec.frame.channels],
        resumes: 0,
        shared_budget: false,
    };
    let dir = args.dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("armrl-bench-snapshot-{}", std::process::id()))
    });
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let fb = spec.frame.bytes();
    let gb = (args.frames * fb) as f64 / 1e9;
    if !args.json {
        eprintln!(
            "a ring of {} camera steps ({gb:.1} GB) as the snapshot both rounds start from, in {}…",
            args.frames,
            dir.display()
        );
    }
    let seed = dir.join("seed.bin");
    seed_snapshot(&seed, args.frames, spec.obs_dim, spec.action_dim, fb)?;
    let mut rounds = Vec::new();
    for background in [false, true] {
        if !args.json {
            eprintln!(
                "{} round: {:.0} steps/s for {:.0} s, a snapshot every {:.0} s…",
                if background { "background" } else { "blocking" },
                args.rate,
                args.window_s,
                args.every_s
            );
        }
        rounds.push(round(args, &exp, &info, &dir, &seed, background)?);
    }
    let _ = std::fs::remove_file(&seed);
    let _ = std::fs::remove_dir(&dir);
    let ratio = rounds[0].longest_pause_s / rounds[1].longest_pause_s.max(1e-9);
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "frames": args.frames, "gb": gb, "rounds": rounds, "pause_ratio": ratio })
        );
        return Ok(());
    }
    println!(
        "replay snapshots of {} camera steps ({gb:.1} GB), an actor at {:.0} steps/s:",
        args.frames, args.rate
    );
    println!(
        "| snapshot | longest actor pause | sends > 10 ms | steps given up | snapshot write | replay paused | lost (replay) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for r in &rounds {
        println!(
            "| {} | {:.1} ms | {} of {} | {} | {:.1} s | {:.1} ms | {} |",
            r.mode,
            r.longest_pause_s * 1e3,
            r.sends_over_10ms,
            r.steps_sent,
            r.steps_given_up,
            r.snapshot_write_s,
            r.replay_pause_s * 1e3,
            r.lost_total
        );
    }
    println!("longest pause, blocking / background: {ratio:.0}×");
    Ok(())
}
