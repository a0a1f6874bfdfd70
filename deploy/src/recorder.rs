//! The recorder role: writes a training run's `run.mcap`. It subscribes to the frames the
//! recording actors send (every instant of the episodes the experiment's `record` section
//! names), to every episode's statistics, to the learner's statistics and to replay's
//! status, and writes them with [`Recorder`] until it is told to stop. One thread takes
//! what arrives (it must keep up, or the actors' frames are lost); another writes it at the
//! experiment's `record.priority`, by default only on CPU time training leaves over, with
//! at most [`BACKLOG_BYTES`] waiting between them.
//!
//! Recorded episodes are placed on the recording's time line at simulated speed: an episode
//! starts when its first frame arrives (or when the same actor's previous recorded episode
//! has played out, if that is later) and its steps follow at the control period, so
//! Foxglove plays them back as the robot moved. Statistics are at wall-clock time.

use crate::record::{Image, Recorder, now_ns};
use anyhow::{Context, Result};
use armrl_actor::RecordPriority as Priority;
use armrl_actor::env::scene::Record;
use armrl_proto::ipc;
use armrl_proto::{FrameHeader, LearnerStats, ReplayStatus, RunContext, role_kind};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Duration;

/// What the recorder wrote, in `roles/recorder.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecorderSummary {
    /// The recording.
    pub path: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Recorded instants written.
    pub frames: u64,
    /// Recorded instants refused (a payload that does not decode); the first reason is
    /// logged.
    pub frames_rejected: u64,
    /// Episodes recorded in full (their first instant seen).
    pub episodes_recorded: u64,
    /// Episode statistics written.
    pub episodes: u64,
    /// Learner statistics written.
    pub learner_stats: u64,
    /// Why the recording stopped before the run's end (its file could not be written: a full
    /// disk); the file keeps what was written before, and the run went on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub write_error: Option<String>,
    /// Recorded instants received after the recording stopped, not written.
    pub frames_dropped: u64,
    /// Recorded episodes not written because the writer was behind when they began (see
    /// [`BACKLOG_BYTES`]).
    pub episodes_skipped: u64,
    /// Recorded instants not written: those of skipped episodes, and of episodes cut short
    /// by a full backlog.
    pub frames_skipped: u64,
    /// The most bytes of recorded instants that waited for the writer.
    pub backlog_peak_bytes: u64,
}

/// Where one actor's recorded episodes go on the time line.
#[derive(Debug, Default, Clone, Copy)]
struct Timeline {
    /// The episode being placed and its start, ns since the epoch.
    current: Option<(u64, u64)>,
    /// The earliest start of the actor's next episode.
    next_free_ns: u64,
}

/// Gap on the time line between two recorded episodes of one actor.
const EPISODE_GAP_NS: u64 = 1_000_000_000;

impl Timeline {
    /// The recording time of an instant of `episode_id` `sim_time_ns` after its reset.
    fn place(&mut self, episode_id: u64, sim_time_ns: u64, now_ns: u64) -> u64 {
        let start = match self.current {
            Some((e, start)) if e == episode_id => start,
            _ => {
                // An episode whose first frames were lost starts as if they had arrived.
                let start = now_ns.saturating_sub(sim_time_ns).max(self.next_free_ns);
                self.current = Some((episode_id, start));
                start
            }
        };
        let t = start + sim_time_ns;
        self.next_free_ns = self.next_free_ns.max(t + EPISODE_GAP_NS);
        t
    }
}

/// Splits a frames payload into the scene record and the image.
fn decode<'a>(h: &FrameHeader, payload: &'a [u8]) -> Result<(Record, Option<Image<'a>>)> {
    let scene = h.scene_bytes as usize;
    let image = h.image_bytes();
    if payload.len() != scene + image {
        anyhow::bail!(
            "actor {} episode {} step {}: payload of {} bytes, the header says {scene} of scene and {image} of image",
            h.actor_id,
            h.episode_id,
            h.t,
            payload.len()
        );
    }
    let record = Record::decode(&payload[..scene]).map_err(|e| {
        anyhow::anyhow!(
            "actor {} episode {} step {}: the scene does not decode ({e})",
            h.actor_id,
            h.episode_id,
            h.t
        )
    })?;
    let image = (image > 0).then(|| Image {
        rgb: &payload[scene..],
        width: h.image_width,
        height: h.image_height,
    });
    Ok((record, image))
}

fn learner_json(
    l: &LearnerStats,
    replay: Option<&ReplayStatus>,
    lag: Option<u64>,
) -> serde_json::Value {
    let mut v = serde_json::json!({
        "updates": l.updates,
        "samples_total": l.samples_total,
        "weights_version": l.weights_version,
        "critic_loss": l.critic_loss,
        "actor_loss": l.actor_loss,
        "alpha_loss": l.alpha_loss,
        "alpha": l.alpha,
        "q_mean": l.q_mean,
        "log_pi_mean": l.log_pi_mean,
        "updates_per_s": l.updates_per_s,
        "policy_lag": lag,
    });
    if let Some(r) = replay {
        v["replay_size"] = r.size.into();
        v["replay_inserts"] = r.inserts_total.into();
        v["replay_rejected"] = r.rejected_total.into();
    }
    v
}

/// Keeps the first error of a write.
fn failed(error: &mut Option<String>, r: Result<()>) {
    if let Err(e) = r {
        error.get_or_insert(format!("{e:#}"));
    }
}

/// Bytes of recorded instants the recorder keeps waiting for its writer, at most. A writer
/// that falls behind (it runs only on CPU time training leaves over, see
/// [`Priority::Idle`]) makes the recorder skip whole episodes until it has caught up to
/// half of this; an episode already being recorded is cut only past the whole of it.
pub const BACKLOG_BYTES: usize = 64 << 20;

/// What the writer thread is given, in arrival order.
enum Item {
    /// A recorded instant at its place on the time line.
    Frame {
        t_ns: u64,
        header: FrameHeader,
        payload: Vec<u8>,
    },
    /// A finished episode's statistics, at its arrival.
    Episode { t_ns: u64, stats: serde_json::Value },
    /// The learner's and replay's statistics, at their arrival.
    Learner { t_ns: u64, stats: serde_json::Value },
}

/// Which recorded episodes the recorder takes, per actor.
#[derive(Debug, Default, Clone, Copy)]
struct Admission {
    /// The actor's episode last seen and whether it is being recorded.
    current: Option<(u64, bool)>,
}

/// What [`Admission::admit`] says of an instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    /// Write it.
    Take,
    /// Its episode is skipped (the writer was behind when it began): drop it.
    Skip,
    /// Its episode was being recorded but the backlog is full: drop it (the episode is cut).
    Cut,
}

impl Admission {
    /// Whether an instant of `episode_id` is taken with `backlog` bytes waiting; the first
    /// instant seen of an episode decides for the whole of it.
    fn admit(&mut self, episode_id: u64, backlog: usize, limit: usize) -> (Verdict, bool) {
        let (taken, new) = match self.current {
            Some((e, taken)) if e == episode_id => (taken, false),
            _ => {
                let taken = backlog <= limit / 2;
                self.current = Some((episode_id, taken));
                (taken, true)
            }
        };
        let verdict = if !taken {
            Verdict::Skip
        } else if backlog > limit {
            Verdict::Cut
        } else {
            Verdict::Take
        };
        (verdict, new)
    }
}

/// What the writer counted.
#[derive(Debug, Default)]
struct Written {
    frames: u64,
    frames_rejected: u64,
    episodes_recorded: u64,
    episodes: u64,
    learner_stats: u64,
    /// Instants it was given after its file failed.
    frames_dropped: u64,
    error: Option<String>,
}

/// Whether the writer's file failed (the writer logs why), for the receiving thread to
/// report in its heartbeat and to stop taking frames.
type Failure = AtomicBool;

/// The calling thread's id, for [`restore_priority`] (0 where there is none).
fn thread_id() -> i32 {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: gettid(2) has no preconditions.
        unsafe { libc::gettid() }
    }
    #[cfg(not(target_os = "linux"))]
    {
        0
    }
}

/// Puts thread `tid` (of [`thread_id`]) back at training's priority where the system
/// allows it (Linux asks for CAP_SYS_NICE to leave `SCHED_IDLE`; root has it): the writer
/// then finishes what it is doing at the stop without waiting for CPU time others leave.
fn restore_priority(tid: i32) {
    #[cfg(target_os = "linux")]
    if tid > 0 {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: sched_setscheduler(2) on a thread of this process with a valid
        // parameter; a refusal changes nothing (it is ignored: the writer then finishes at
        // idle priority).
        let _ = unsafe { libc::sched_setscheduler(tid, libc::SCHED_OTHER, &param) };
    }
    #[cfg(not(target_os = "linux"))]
    let _ = tid;
}

/// Puts the calling thread at the CPU priority `priority` says; a system that refuses
/// (or has no such class) leaves it as it is, and says so.
fn lower_priority(priority: Priority) {
    if priority != Priority::Idle {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: sched_setscheduler(2) on the calling thread (pid 0) with a valid
        // parameter; lowering one's own priority needs no privilege.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } != 0 {
            armrl_proto::log_line!(
                "armrl recorder: cannot lower the writer's priority ({}); it competes with training",
                std::io::Error::last_os_error()
            );
        }
    }
    #[cfg(not(target_os = "linux"))]
    armrl_proto::log_line!(
        "armrl recorder: idle CPU priority is Linux's (SCHED_IDLE); here the writer competes with training"
    );
}

/// The writing: decodes what it is given, writes it to the recording, and counts.
struct Writer {
    rec: Recorder,
    /// Until the file cannot be written.
    recording: bool,
    first_error: bool,
    error: Option<String>,
    written: Written,
}

impl Writer {
    fn new(rec: Recorder) -> Self {
        Self {
            rec,
            recording: true,
            first_error: true,
            error: None,
            written: Written::default(),
        }
    }

    fn handle(&mut self, item: Item, backlog: &AtomicUsize, failure: &Failure) {
        let w = &mut self.written;
        match item {
            Item::Frame {
                t_ns,
                header: h,
                payload,
            } => {
                backlog.fetch_sub(payload.len(), Ordering::Relaxed);
                if !self.recording {
                    w.frames_dropped += 1;
                    return;
                }
                match decode(&h, &payload) {
                    Ok((record, image)) => {
                        if h.t == 0 {
                            w.episodes_recorded += 1;
                        }
                        let r =
                            self.rec
                                .step(h.actor_id, t_ns, &record.scene, image, &record.stats);
                        failed(&mut self.error, r);
                        w.frames += 1;
                    }
                    Err(e) => {
                        w.frames_rejected += 1;
                        if self.first_error {
                            armrl_proto::log_line!("armrl recorder: frame refused: {e:#}");
                            self.first_error = false;
                        }
                    }
                }
            }
            Item::Episode { .. } | Item::Learner { .. } if !self.recording => {}
            Item::Episode { t_ns, stats } => {
                failed(&mut self.error, self.rec.episode(t_ns, &stats));
                w.episodes += 1;
            }
            Item::Learner { t_ns, stats } => {
                failed(&mut self.error, self.rec.learner(t_ns, &stats));
                w.learner_stats += 1;
            }
        }
        self.check(failure);
    }

    /// Puts what it has on disk if it is due (an idle recorder's too).
    fn tick(&mut self, failure: &Failure) {
        if self.recording {
            failed(&mut self.error, self.rec.flush_if_due());
            self.check(failure);
        }
    }

    fn check(&mut self, failure: &Failure) {
        if self.recording
            && let Some(why) = self.rec.failure().or(self.error.take())
        {
            // A full disk: the file keeps its whole chunks; the run goes on unrecorded.
            armrl_proto::log_line!(
                "armrl recorder: {why}; recording stopped, the run goes on (the file keeps what was written before)"
            );
            self.rec.stop();
            self.recording = false;
            failure.store(true, Ordering::Release);
            self.written.error = Some(why);
        }
    }

    /// Writes the file's index and footer.
    fn finish(self) -> Written {
        let mut w = self.written;
        if self.recording
            && let Err(e) = self.rec.finish()
        {
            armrl_proto::log_line!("armrl recorder: {e:#}; the file keeps its whole chunks");
            w.error = Some(format!("{e:#}"));
        }
        w
    }
}

/// The writer thread: writes what it is given at `priority` until `handover` is set (or
/// every sender is gone), and hands the writing and what is left back.
fn write_until(
    mut writer: Writer,
    items: mpsc::Receiver<Item>,
    backlog: &AtomicUsize,
    failure: &Failure,
    handover: &AtomicBool,
    priority: Priority,
    tid: &std::sync::atomic::AtomicI32,
) -> (Writer, mpsc::Receiver<Item>) {
    tid.store(thread_id(), Ordering::Release);
    lower_priority(priority);
    while !handover.load(Ordering::Acquire) {
        match items.recv_timeout(Duration::from_millis(100)) {
            Ok(item) => writer.handle(item, backlog, failure),
            Err(mpsc::RecvTimeoutError::Timeout) => writer.tick(failure),
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    (writer, items)
}

/// Records the run `ctx` to `path` until `shutdown` is set. This thread takes what the
/// roles send as it comes (it must keep up, or the actors' frames are lost); a writer
/// thread at `priority` encodes and writes it, and after `shutdown` writes what is left.
pub fn run(
    ctx: &RunContext,
    path: &Path,
    priority: Priority,
    shutdown: &AtomicBool,
) -> Result<RecorderSummary> {
    let rec = Recorder::create(path)?;
    let node = ipc::node(&format!("armrl-recorder-{}", ctx.run_id))?;
    let sub_err = |what: &'static str| {
        move |e: &dyn std::fmt::Debug| anyhow::anyhow!("{what} subscriber: {e:?}")
    };
    let episodes = ipc::episodes_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| sub_err("episodes")(&e))?;
    let learner = ipc::learner_stats_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| sub_err("learner-stats")(&e))?;
    let status = ipc::replay_status_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| sub_err("replay-status")(&e))?;
    // Last: the supervisor starts the actors once this subscriber exists, so every other
    // subscription is in place by then too.
    let frames = ipc::frames_service(&node, &ctx.run_id, &ctx.shape)?
        .subscriber_builder()
        .create()
        .map_err(|e| sub_err("frames")(&e))?;

    let mut summary = RecorderSummary {
        path: path.to_path_buf(),
        ..Default::default()
    };
    let mut timelines: HashMap<u32, Timeline> = HashMap::new();
    let mut admissions: HashMap<u32, Admission> = HashMap::new();
    let mut replay: Option<ReplayStatus> = None;
    let mut learner_version = 0u64;
    let mut last_lag: Option<u64> = None;
    let mut heart = ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::RECORDER, 0)?;
    let backlog = AtomicUsize::new(0);
    let failure = Failure::default();
    let handover = AtomicBool::new(false);
    let writer_tid = std::sync::atomic::AtomicI32::new(0);
    let mut reported = false;
    let written = std::thread::scope(|s| -> Result<Written> {
        let (send, items) = mpsc::channel();
        let writer = Writer::new(rec);
        let thread = std::thread::Builder::new()
            .name("armrl-recorder-writer".into())
            .spawn_scoped(s, || {
                write_until(
                    writer,
                    items,
                    &backlog,
                    &failure,
                    &handover,
                    priority,
                    &writer_tid,
                )
            })
            .context("cannot start the recorder's writer thread")?;
        let give = |item: Item| {
            // The writer only ends after this sender is gone.
            let _ = send.send(item);
        };
        loop {
            heart.beat();
            if !reported && failure.load(Ordering::Acquire) {
                heart.write_failed();
                reported = true;
            }
            // Read the flag first: what was sent before it was set is still drained below.
            let stopping = shutdown.load(Ordering::Relaxed);
            let mut busy = false;
            while let Some(f) = frames
                .receive()
                .map_err(|e| anyhow::anyhow!("receive frame: {e:?}"))?
            {
                busy = true;
                let h = *f.user_header();
                if reported {
                    summary.frames_dropped += 1;
                    continue;
                }
                let waiting = backlog.load(Ordering::Relaxed);
                let (verdict, new) = admissions.entry(h.actor_id).or_default().admit(
                    h.episode_id,
                    waiting,
                    BACKLOG_BYTES,
                );
                match verdict {
                    Verdict::Take => {}
                    Verdict::Skip => {
                        summary.episodes_skipped += u64::from(new);
                        summary.frames_skipped += 1;
                        continue;
                    }
                    Verdict::Cut => {
                        summary.frames_skipped += 1;
                        continue;
                    }
                }
                let t_ns = timelines.entry(h.actor_id).or_default().place(
                    h.episode_id,
                    h.sim_time_ns,
                    now_ns(),
                );
                let payload = f.payload().to_vec();
                backlog.fetch_add(payload.len(), Ordering::Relaxed);
                summary.backlog_peak_bytes = summary
                    .backlog_peak_bytes
                    .max((waiting + payload.len()) as u64);
                give(Item::Frame {
                    t_ns,
                    header: h,
                    payload,
                });
            }
            while let Some(s) = status
                .receive()
                .map_err(|e| anyhow::anyhow!("receive status: {e:?}"))?
            {
                replay = Some(*s);
            }
            while let Some(l) = learner
                .receive()
                .map_err(|e| anyhow::anyhow!("receive learner stats: {e:?}"))?
            {
                busy = true;
                let l = *l;
                learner_version = l.weights_version;
                give(Item::Learner {
                    t_ns: now_ns(),
                    stats: learner_json(&l, replay.as_ref(), last_lag),
                });
            }
            while let Some(e) = episodes
                .receive()
                .map_err(|e| anyhow::anyhow!("receive episode: {e:?}"))?
            {
                busy = true;
                let e = *e;
                let lag = learner_version.saturating_sub(u64::from(e.weights_version));
                last_lag = Some(lag);
                give(Item::Episode {
                    t_ns: now_ns(),
                    stats: episode_json(&e, lag),
                });
            }
            if stopping {
                break;
            }
            if !busy {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        // What the writer has not written yet, this thread writes (at training's priority:
        // a writer left at idle priority could starve on a machine kept busy by others),
        // its heart beating meanwhile.
        handover.store(true, Ordering::Release);
        if priority == Priority::Idle {
            restore_priority(writer_tid.load(Ordering::Acquire));
        }
        drop(send);
        while !thread.is_finished() {
            heart.beat();
            std::thread::sleep(Duration::from_millis(5));
        }
        let (mut writer, items) = thread
            .join()
            .map_err(|_| anyhow::anyhow!("the recorder's writer thread panicked"))?;
        let left = backlog.load(Ordering::Relaxed);
        if left > 1 << 20 {
            armrl_proto::log_line!(
                "armrl recorder: writing the last {:.1} MB of recorded episodes",
                left as f64 / 1e6
            );
        }
        for (i, item) in items.try_iter().enumerate() {
            writer.handle(item, &backlog, &failure);
            if i % 256 == 0 {
                heart.beat();
            }
        }
        Ok(writer.finish())
    })?;
    if written.error.is_some() && !reported {
        heart.write_failed();
    }
    summary.frames = written.frames;
    summary.frames_rejected = written.frames_rejected;
    summary.episodes_recorded = written.episodes_recorded;
    summary.episodes = written.episodes;
    summary.learner_stats = written.learner_stats;
    summary.frames_dropped += written.frames_dropped;
    summary.write_error = written.error;
    summary.bytes = std::fs::metadata(path).map_or(0, |m| m.len());
    Ok(summary)
}

fn episode_json(e: &armrl_proto::EpisodeStats, lag: u64) -> serde_json::Value {
    serde_json::json!({
        "actor_id": e.actor_id,
        "episode_id": e.episode_id,
        "actor_env_steps": e.actor_steps_total,
        "length": e.length,
        "return": e.episode_return,
        "final_distance_m": e.final_distance_m,
        "weights_version": e.weights_version,
        "policy_lag": lag,
        "random_steps": e.random_steps,
        "cycle_time_mean_us": e.cycle_time_mean_us,
        "cycle_time_max_us": e.cycle_time_max_us,
        "box_exits": e.box_exits,
        "joint_limit_steps": e.joint_limit_steps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_play_at_simulated_speed_and_never_overlap() {
        let mut t = Timeline::default();
        let s = 1_000_000_000;
        // Episode 0's first frame arrives at 100 s; its steps follow at simulated time.
        assert_eq!(t.place(0, 0, 100 * s), 100 * s);
        assert_eq!(t.place(0, 2 * s, 100 * s + 1), 102 * s);
        // Episode 1 arrives before episode 0 has played out: it starts after it, and a gap.
        assert_eq!(t.place(1, 0, 101 * s), 103 * s);
        assert_eq!(t.place(1, s / 2, 101 * s), 103 * s + s / 2);
        // Episode 2 arrives late: at its arrival.
        assert_eq!(t.place(2, 0, 200 * s), 200 * s);
        // An episode whose first frames were lost starts as if they had come: its instant
        // 3 s in is placed at its arrival, and the next one a second later.
        assert_eq!(t.place(3, 3 * s, 300 * s), 300 * s);
        assert_eq!(t.place(3, 4 * s, 300 * s + 5), 301 * s);
    }

    #[test]
    fn an_episode_is_taken_whole_or_skipped_whole_and_cut_only_past_the_limit() {
        let mut a = Admission::default();
        // Episode 0 begins with little waiting: taken, even as the backlog grows to the limit.
        assert_eq!(a.admit(0, 10, 100), (Verdict::Take, true));
        assert_eq!(a.admit(0, 90, 100), (Verdict::Take, false));
        assert_eq!(a.admit(0, 100, 100), (Verdict::Take, false));
        // Past it, its instants are dropped (the episode is cut) until there is room again.
        assert_eq!(a.admit(0, 101, 100), (Verdict::Cut, false));
        assert_eq!(a.admit(0, 99, 100), (Verdict::Take, false));
        // Episode 1 begins with more than half the limit waiting: skipped whole, even once
        // the writer has caught up.
        assert_eq!(a.admit(1, 51, 100), (Verdict::Skip, true));
        assert_eq!(a.admit(1, 0, 100), (Verdict::Skip, false));
        // Episode 2 begins at half: taken.
        assert_eq!(a.admit(2, 50, 100), (Verdict::Take, true));
    }

    #[test]
    fn a_payload_of_the_wrong_size_or_a_bad_scene_is_refused_with_its_origin() {
        let h = FrameHeader {
            actor_id: 3,
            episode_id: 7,
            t: 2,
            scene_bytes: 2,
            image_width: 1,
            image_height: 1,
            ..Default::default()
        };
        let err = decode(&h, b"{}").err().expect("short").to_string();
        assert!(
            err.contains("actor 3 episode 7 step 2") && err.contains("3 of image"),
            "{err}"
        );
        let err = decode(&h, b"\xff\xffabc").err().expect("bad scene");
        assert!(format!("{err:#}").contains("does not decode"), "{err:#}");
        let mut record = Record::default();
        record.scene.frames.push(armrl_actor::env::scene::Frame {
            name: "tool".into(),
            position: [0.1, 0.2, 0.3],
            rotation: [0.0, 0.0, 0.0, 1.0],
        });
        record.stats.insert("episode".into(), 7.into());
        record.stats.insert("reward".into(), (-0.25f32).into());
        // A NaN distance (a Gymnasium env's) is JSON's null.
        record.stats.insert("distance_m".into(), f32::NAN.into());
        let mut scene = Vec::new();
        record.encode(&mut scene).unwrap();
        let h = FrameHeader {
            scene_bytes: scene.len() as u32,
            ..h
        };
        let payload = [scene.as_slice(), &[1, 2, 3]].concat();
        let (r, img) = decode(&h, &payload).unwrap();
        assert_eq!(r, record, "integers stay integers, floats floats");
        assert_eq!(img.map(|i| i.rgb.to_vec()), Some(vec![1, 2, 3]));
    }
}
