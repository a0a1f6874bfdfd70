//! The recorder role: writes a training run's `run.mcap`. It subscribes to the frames the
//! recording actors send (every instant of the episodes the experiment's `record` section
//! names), to every episode's statistics, to the learner's statistics and to replay's
//! status, and writes them with [`Recorder`] until it is told to stop. One thread takes
//! what arrives (it must keep up, or the actors' frames are lost); another writes it at the
//! experiment's `record.priority`, by default only on CPU time training leaves over. What
//! waits for the writer is kept in memory up to `record.memory_mb`, and past that in a spool
//! file beside the recording up to `record.spool_mb` (see [`Spool`]): every recorded
//! episode is written, late if need be (at the latest when the run stops), and only past
//! both are whole episodes skipped.
//!
//! Recorded episodes are placed on the recording's time line at simulated speed: an episode
//! starts when its first frame arrives (or when the same actor's previous recorded episode
//! has played out, if that is later) and its steps follow at the control period, so
//! Foxglove plays them back as the robot moved. Statistics are at wall-clock time.

use crate::mcap::{Image, Recorder, now_ns};
use anyhow::{Context, Result};
use armrl_actor::RecordConfig;
use armrl_actor::RecordPriority as Priority;
use armrl_actor::env::scene::{Record, RecordDecoder};
use armrl_proto::ipc;
use armrl_proto::{FrameHeader, LearnerStats, ReplayStatus, RunContext, role_kind};
use iceoryx2::node::Node;
use iceoryx2::port::subscriber::Subscriber;
use serde::Serialize;
use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, mpsc};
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
    /// Recorded episodes not written because the writer was so far behind when they began
    /// that its memory and spool were half full (`record.memory_mb`, `record.spool_mb`).
    pub episodes_skipped: u64,
    /// Recorded instants not written: those of skipped episodes, of episodes cut short by
    /// a full memory and spool, and those lost with a spool that could not be written or
    /// read (`spool_error`).
    pub frames_skipped: u64,
    /// The most bytes of recorded instants that waited for the writer in memory.
    pub backlog_peak_bytes: u64,
    /// Bytes of recorded instants that waited for the writer in the spool file, in all.
    pub spooled_bytes: u64,
    /// The most bytes that waited in the spool file at once.
    pub spool_peak_bytes: u64,
    /// Why the spool stopped being used (it could not be written or read: a full disk).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spool_error: Option<String>,
    /// CPU seconds of the receiving thread until the stop.
    pub receiver_cpu_s: f64,
    /// CPU seconds of the recorder's whole process (its threads and the live view's).
    pub process_cpu_s: f64,
    /// The live view's counts (`armrl train --live`), if it served one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<crate::live::LiveCounts>,
    /// CPU seconds of the writer thread until the stop (what it wrote while training ran).
    pub writer_cpu_s: f64,
}

/// CPU seconds `clock` has counted: `CLOCK_THREAD_CPUTIME_ID`, the calling thread's;
/// `CLOCK_PROCESS_CPUTIME_ID`, every thread of this process (the live view's too).
fn cpu_s(clock: libc::clockid_t) -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime(2) with a valid clock id and out-parameter.
    if unsafe { libc::clock_gettime(clock, &mut t) } != 0 {
        return 0.0;
    }
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// CPU seconds of this whole process so far.
fn process_cpu_s() -> f64 {
    cpu_s(libc::CLOCK_PROCESS_CPUTIME_ID)
}

/// CPU seconds the calling thread has run.
pub fn thread_cpu_s() -> f64 {
    cpu_s(libc::CLOCK_THREAD_CPUTIME_ID)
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

/// Splits a frames payload into the scene record (decoded by the actor's `decoder`) and
/// the image.
fn decode<'a, 'd>(
    h: &FrameHeader,
    payload: &'a [u8],
    decoder: &'d mut RecordDecoder,
) -> Result<(&'d Record, Option<Image<'a>>)> {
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
    let record = decoder.decode(&payload[..scene]).map_err(|e| {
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
    // Each algorithm's statistics under its own names, as its learner.csv has them.
    let mut v = serde_json::json!({
        "updates": l.updates,
        "samples_total": l.samples_total,
        "weights_version": l.weights_version,
        "policy_lag": lag,
    });
    for (name, value) in l.named() {
        v[name] = value.into();
    }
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

/// Bytes of recorded instants waiting for the writer: in memory, and in the spool file
/// (counted from when they are appended until the writer has read them).
#[derive(Debug, Default)]
struct Waiting {
    memory: AtomicUsize,
    spooled: AtomicUsize,
}

/// What the writer thread is given, in arrival order.
enum Item {
    /// A recorded instant at its place on the time line.
    Frame {
        t_ns: u64,
        header: FrameHeader,
        payload: Vec<u8>,
    },
    /// `frames` recorded instants in the spool: `len` bytes at `offset` of `file` (see
    /// [`Spool`]).
    Spooled {
        file: Arc<File>,
        offset: u64,
        len: usize,
        frames: u64,
    },
    /// A finished episode's statistics, at its arrival.
    Episode { t_ns: u64, stats: serde_json::Value },
    /// The learner's and replay's statistics, at their arrival.
    Learner {
        t_ns: u64,
        stats: serde_json::Value,
        /// The algorithm's statistics message (`LearnerStats::message_name`) and its fields.
        message: (&'static str, [&'static str; 6]),
    },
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

/// Recorded instants the writer is too far behind to keep in memory wait in a spool file
/// beside the recording (`<recording>.spool`) until it reads them: the receiving thread
/// appends them in blocks of about [`Spool::BLOCK`] bytes and hands the writer each block's
/// place, in order with what it hands over in memory. The file is emptied whenever the
/// writer has read all of it, and removed at the end.
struct Spool {
    path: PathBuf,
    file: Option<Arc<File>>,
    /// Instants not yet in the file.
    block: Vec<u8>,
    frames: u64,
    /// End of what is in the file.
    end: u64,
    /// Bytes put in the file, in all.
    total: u64,
    /// Bytes it may hold unread, at most.
    limit: usize,
    /// Whether instants go here (from when the memory backlog is full until it is down to
    /// half).
    active: bool,
    /// Why it cannot be used (a write failed: a full disk).
    broken: Option<String>,
}

impl Spool {
    /// Bytes appended to the file at once.
    const BLOCK: usize = 1 << 20;

    fn new(recording: &Path, limit_bytes: usize) -> Self {
        let mut name = recording.as_os_str().to_owned();
        name.push(".spool");
        Self {
            path: PathBuf::from(name),
            file: None,
            block: Vec::new(),
            frames: 0,
            end: 0,
            total: 0,
            limit: limit_bytes,
            active: false,
            broken: None,
        }
    }

    /// Bytes it may hold unread (none once broken, or with `record.spool_mb: 0`).
    fn room(&self) -> usize {
        if self.broken.is_some() { 0 } else { self.limit }
    }

    /// Appends an instant; `unread` counts its bytes until the writer has read them.
    fn push(&mut self, t_ns: u64, h: &FrameHeader, payload: &[u8], unread: &AtomicUsize) {
        let start = self.block.len();
        encode_spooled(&mut self.block, t_ns, h, payload);
        unread.fetch_add(self.block.len() - start, Ordering::Relaxed);
        self.frames += 1;
    }

    /// Puts the instants not yet in the file into it and hands the writer their place;
    /// when it cannot (the disk is full) they are lost, counted in `lost`, and the spool is
    /// not used again.
    fn flush(&mut self, give: &impl Fn(Item), unread: &AtomicUsize, lost: &mut u64) {
        if self.block.is_empty() {
            return;
        }
        let len = self.block.len();
        match self.write() {
            Ok(file) => {
                give(Item::Spooled {
                    file,
                    offset: self.end,
                    len,
                    frames: self.frames,
                });
                self.end += len as u64;
                self.total += len as u64;
            }
            Err(e) => {
                let why = format!("cannot write {}: {e}", self.path.display());
                tracing::warn!(
                    "armrl recorder: {why}; {} recorded instants lost, episodes are skipped from now on when the writer is behind",
                    self.frames
                );
                unread.fetch_sub(len, Ordering::Relaxed);
                *lost += self.frames;
                self.broken = Some(why);
                self.active = false;
            }
        }
        self.block.clear();
        self.frames = 0;
    }

    fn write(&mut self) -> std::io::Result<Arc<File>> {
        use std::os::unix::fs::FileExt;
        let file = match &self.file {
            Some(f) => f.clone(),
            None => {
                let f = Arc::new(
                    std::fs::OpenOptions::new()
                        .read(true)
                        .write(true)
                        .create(true)
                        .truncate(true)
                        .open(&self.path)?,
                );
                self.file = Some(f.clone());
                f
            }
        };
        file.write_all_at(&self.block, self.end)?;
        Ok(file)
    }

    /// Empties the file once the writer has read all of it.
    fn recycle(&mut self, unread: &AtomicUsize) {
        if self.end > 0
            && self.block.is_empty()
            && unread.load(Ordering::Acquire) == 0
            && let Some(f) = &self.file
        {
            // What the writer was handed it has read (its bytes are no longer unread).
            if f.set_len(0).is_ok() {
                self.end = 0;
            }
        }
    }

    /// Removes the file (at the end: the writer has read it all, or the run is over).
    fn remove(self) {
        if self.file.is_some() {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Removes what a recorder of the run killed before its end left in spool files beside
/// `recording` (the instants in them were never written: they are lost with it).
pub fn remove_stale_spools(recording: &Path) {
    let dir = match recording.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        if e.file_name().to_string_lossy().ends_with(".mcap.spool") {
            armrl_proto::log_line!(
                "armrl: removing {} (what a recorder that did not finish had not written)",
                e.path().display()
            );
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Bytes of a spooled instant before its payload: its length, its place on the time line
/// and its header.
const SPOOLED_HEAD: usize = 4 + 8 + size_of::<FrameHeader>();

/// Appends a spooled instant to `out`.
fn encode_spooled(out: &mut Vec<u8>, t_ns: u64, h: &FrameHeader, payload: &[u8]) {
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&t_ns.to_le_bytes());
    out.extend_from_slice(bytemuck::bytes_of(h));
    out.extend_from_slice(payload);
}

/// The spooled instants of a block, in order; `None` past its end, an error for a block that
/// does not parse (a spool file changed under the recorder).
fn next_spooled<'a>(block: &mut &'a [u8]) -> Option<Result<(u64, FrameHeader, &'a [u8])>> {
    if block.is_empty() {
        return None;
    }
    let b = *block;
    if b.len() < SPOOLED_HEAD {
        return Some(Err(anyhow::anyhow!(
            "spooled instant cut short: {} bytes",
            b.len()
        )));
    }
    let len = u32::from_le_bytes(b[..4].try_into().unwrap()) as usize;
    let t_ns = u64::from_le_bytes(b[4..12].try_into().unwrap());
    let h: FrameHeader = bytemuck::pod_read_unaligned(&b[12..SPOOLED_HEAD]);
    let Some(payload) = b.get(SPOOLED_HEAD..SPOOLED_HEAD + len) else {
        return Some(Err(anyhow::anyhow!(
            "spooled instant of {len} bytes cut short at {}",
            b.len() - SPOOLED_HEAD
        )));
    };
    *block = &b[SPOOLED_HEAD + len..];
    Some(Ok((t_ns, h, payload)))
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
    /// Spooled instants it could not read back, and why.
    frames_lost: u64,
    spool_error: Option<String>,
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
            tracing::warn!(
                "armrl recorder: cannot lower the writer's priority ({}); it competes with training",
                std::io::Error::last_os_error()
            );
        }
    }
    #[cfg(not(target_os = "linux"))]
    tracing::warn!(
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
    /// The spool block being written, kept from one to the next.
    block: Vec<u8>,
    /// Each actor's instants' decoder.
    decoders: HashMap<u32, RecordDecoder>,
}

impl Writer {
    fn new(rec: Recorder) -> Self {
        Self {
            rec,
            recording: true,
            first_error: true,
            error: None,
            written: Written::default(),
            block: Vec::new(),
            decoders: HashMap::new(),
        }
    }

    fn handle(&mut self, item: Item, waiting: &Waiting, failure: &Failure) {
        match item {
            Item::Frame {
                t_ns,
                header,
                payload,
            } => {
                waiting.memory.fetch_sub(payload.len(), Ordering::Relaxed);
                self.frame(t_ns, &header, &payload);
            }
            Item::Spooled {
                file,
                offset,
                len,
                frames,
            } => {
                self.spooled(&file, offset, len, frames);
                waiting.spooled.fetch_sub(len, Ordering::Release);
            }
            Item::Episode { .. } | Item::Learner { .. } if !self.recording => {}
            Item::Episode { t_ns, stats } => {
                failed(&mut self.error, self.rec.episode(t_ns, &stats));
                self.written.episodes += 1;
            }
            Item::Learner {
                t_ns,
                stats,
                message,
            } => {
                failed(&mut self.error, self.rec.learner(t_ns, message, &stats));
                self.written.learner_stats += 1;
            }
        }
        self.check(failure);
    }

    /// Writes a recorded instant placed at `t_ns` on the time line.
    fn frame(&mut self, t_ns: u64, h: &FrameHeader, payload: &[u8]) {
        let w = &mut self.written;
        if !self.recording {
            w.frames_dropped += 1;
            return;
        }
        let decoder = self.decoders.entry(h.actor_id).or_default();
        match decode(h, payload, decoder) {
            Ok((record, image)) => {
                if h.t == 0 {
                    w.episodes_recorded += 1;
                }
                let r = self
                    .rec
                    .step(h.actor_id, t_ns, &record.scene, image, &record.stats);
                failed(&mut self.error, r);
                w.frames += 1;
            }
            Err(e) => {
                w.frames_rejected += 1;
                if self.first_error {
                    tracing::warn!("armrl recorder: frame refused: {e:#}");
                    self.first_error = false;
                }
            }
        }
    }

    /// Reads a block of `frames` spooled instants back and writes them.
    fn spooled(&mut self, file: &File, offset: u64, len: usize, frames: u64) {
        use std::os::unix::fs::FileExt;
        let mut block = std::mem::take(&mut self.block);
        block.resize(len, 0);
        let mut done = 0;
        let why = match file.read_exact_at(&mut block, offset) {
            Ok(()) => {
                let mut rest = &block[..];
                loop {
                    match next_spooled(&mut rest) {
                        None => break None,
                        Some(Ok((t_ns, h, payload))) => {
                            self.frame(t_ns, &h, payload);
                            done += 1;
                        }
                        Some(Err(e)) => break Some(format!("{e:#}")),
                    }
                }
            }
            Err(e) => Some(format!("cannot read the spool file: {e}")),
        };
        if let Some(why) = why {
            let lost = frames.saturating_sub(done);
            if self.written.spool_error.is_none() {
                tracing::warn!("armrl recorder: {why}; {lost} recorded instants lost");
                self.written.spool_error = Some(why);
            }
            self.written.frames_lost += lost;
        }
        self.block = block;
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
            tracing::warn!(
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
            tracing::error!("armrl recorder: {e:#}; the file keeps its whole chunks");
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
    waiting: &Waiting,
    failure: &Failure,
    handover: &AtomicBool,
    priority: Priority,
    tid: &std::sync::atomic::AtomicI32,
) -> (Writer, mpsc::Receiver<Item>, f64) {
    tid.store(thread_id(), Ordering::Release);
    lower_priority(priority);
    while !handover.load(Ordering::Acquire) {
        match items.recv_timeout(Duration::from_millis(100)) {
            Ok(item) => writer.handle(item, waiting, failure),
            Err(mpsc::RecvTimeoutError::Timeout) => writer.tick(failure),
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    (writer, items, thread_cpu_s())
}

/// The recorder's ports: what the roles send, and its heartbeat.
struct Ports {
    episodes: Subscriber<ipc::Ipc, armrl_proto::EpisodeStats, ()>,
    learner: Subscriber<ipc::Ipc, LearnerStats, ()>,
    status: Subscriber<ipc::Ipc, ReplayStatus, ()>,
    frames: Subscriber<ipc::Ipc, [u8], FrameHeader>,
    heart: ipc::Heart,
    // Last: the ports above are dropped before their node.
    _node: Node<ipc::Ipc>,
}

impl Ports {
    fn open(ctx: &RunContext) -> Result<Self> {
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
        let heart = ipc::Heart::new(&node, &ctx.run_id, &ctx.shape, role_kind::RECORDER, 0)?;
        Ok(Self {
            episodes,
            learner,
            status,
            frames,
            heart,
            _node: node,
        })
    }
}

/// What the receiving thread keeps: the summary it fills, each actor's timeline and
/// admission, the newest replay status and learner version (for the statistics' lag), and
/// what it has said already.
struct Intake {
    summary: RecorderSummary,
    timelines: HashMap<u32, Timeline>,
    admissions: HashMap<u32, Admission>,
    replay: Option<ReplayStatus>,
    learner_version: u64,
    last_lag: Option<u64>,
    memory_limit: usize,
    /// A write failure was told to the supervisor; frames are dropped from then on.
    reported: bool,
    spool_reported: bool,
    bad_sample_logged: bool,
    /// The live view's `/episode` and `/learner`, published as they come (the learner's made
    /// at its first message, which names the algorithm's statistics).
    live_episode: Option<crate::live::Direct>,
    live_learner: Option<crate::live::Direct>,
}

impl Intake {
    /// Tells the supervisor (once each) that the writer or the spool could not write.
    fn report_failures(&mut self, heart: &mut ipc::Heart, failure: &Failure, spool: &Spool) {
        if !self.reported && failure.load(Ordering::Acquire) {
            heart.write_failed();
            self.reported = true;
        }
        if !self.spool_reported && spool.broken.is_some() {
            // A spool that cannot be written (a full disk) is a file not written too.
            heart.write_failed();
            self.spool_reported = true;
        }
    }

    /// Takes the recorded actor's frames: into memory for the writer, to the spool past the
    /// memory's limit, or skipped whole episodes at a time; whether any came.
    fn take_frames(
        &mut self,
        ports: &Ports,
        spool: &mut Spool,
        waiting: &Waiting,
        give: &impl Fn(Item),
    ) -> Result<bool> {
        let mut busy = false;
        while let Some(f) = ports
            .frames
            .receive()
            .map_err(|e| anyhow::anyhow!("receive frame: {e:?}"))?
        {
            busy = true;
            let instants = match armrl_proto::frames_of(f.user_header(), f.payload()) {
                Ok(i) => i,
                Err(e) => {
                    self.summary.frames_rejected += 1;
                    if !self.bad_sample_logged {
                        tracing::warn!("armrl recorder: frames refused: {e}");
                        self.bad_sample_logged = true;
                    }
                    continue;
                }
            };
            for (h, payload) in instants {
                if self.reported {
                    self.summary.frames_dropped += 1;
                    continue;
                }
                let in_memory = waiting.memory.load(Ordering::Relaxed);
                let spooled = waiting.spooled.load(Ordering::Relaxed);
                let (verdict, new) = self.admissions.entry(h.actor_id).or_default().admit(
                    h.episode_id,
                    in_memory + spooled,
                    self.memory_limit.saturating_add(spool.room()),
                );
                match verdict {
                    Verdict::Take => {}
                    Verdict::Skip => {
                        self.summary.episodes_skipped += u64::from(new);
                        self.summary.frames_skipped += 1;
                        continue;
                    }
                    Verdict::Cut => {
                        self.summary.frames_skipped += 1;
                        continue;
                    }
                }
                let t_ns = self.timelines.entry(h.actor_id).or_default().place(
                    h.episode_id,
                    h.sim_time_ns,
                    now_ns(),
                );
                // Past the memory's limit instants go to the spool, until the memory is
                // down to half (the writer reads what is in memory first: the spool's
                // blocks follow in order).
                if in_memory <= self.memory_limit / 2 {
                    spool.active = false;
                }
                if spool.room() > 0
                    && (spool.active || in_memory + payload.len() > self.memory_limit)
                {
                    spool.active = true;
                    spool.push(t_ns, &h, payload, &waiting.spooled);
                    if spool.block.len() >= Spool::BLOCK {
                        spool.flush(&give, &waiting.spooled, &mut self.summary.frames_skipped);
                    }
                    self.summary.spool_peak_bytes = self
                        .summary
                        .spool_peak_bytes
                        .max(waiting.spooled.load(Ordering::Relaxed) as u64);
                    continue;
                }
                spool.flush(&give, &waiting.spooled, &mut self.summary.frames_skipped);
                let payload = payload.to_vec();
                waiting.memory.fetch_add(payload.len(), Ordering::Relaxed);
                self.summary.backlog_peak_bytes = self
                    .summary
                    .backlog_peak_bytes
                    .max((in_memory + payload.len()) as u64);
                give(Item::Frame {
                    t_ns,
                    header: h,
                    payload,
                });
            }
        }
        Ok(busy)
    }

    /// Takes replay's status, the learner's statistics and the episodes; whether any of the
    /// last two came.
    fn take_scalars(
        &mut self,
        ports: &Ports,
        give: &impl Fn(Item),
        live: Option<&crate::live::Live>,
    ) -> Result<bool> {
        let mut busy = false;
        while let Some(s) = ports
            .status
            .receive()
            .map_err(|e| anyhow::anyhow!("receive status: {e:?}"))?
        {
            self.replay = Some(*s);
        }
        while let Some(l) = ports
            .learner
            .receive()
            .map_err(|e| anyhow::anyhow!("receive learner stats: {e:?}"))?
        {
            busy = true;
            let l = *l;
            self.learner_version = l.weights_version;
            let (t_ns, stats) = (
                now_ns(),
                learner_json(&l, self.replay.as_ref(), self.last_lag),
            );
            if let Some(live) = live {
                let direct = self.live_learner.get_or_insert_with(|| {
                    let schema = crate::mcap::learner_schema(l.message_name(), l.names());
                    live.direct(crate::mcap::LEARNER_TOPIC, l.message_name(), &schema)
                });
                direct.publish(t_ns, &serde_json::to_vec(&stats).unwrap_or_default());
            }
            give(Item::Learner {
                t_ns,
                stats,
                message: (l.message_name(), l.names()),
            });
        }
        while let Some(e) = ports
            .episodes
            .receive()
            .map_err(|e| anyhow::anyhow!("receive episode: {e:?}"))?
        {
            busy = true;
            let e = *e;
            let lag = self
                .learner_version
                .saturating_sub(u64::from(e.weights_version));
            self.last_lag = Some(lag);
            let (t_ns, stats) = (now_ns(), episode_json(&e, lag));
            if let Some(direct) = &self.live_episode {
                direct.publish(t_ns, &serde_json::to_vec(&stats).unwrap_or_default());
            }
            give(Item::Episode { t_ns, stats });
        }
        Ok(busy)
    }
}

/// After the stop: what the writer has not written yet, this thread writes (at training's
/// priority: a writer left at idle priority could starve on a machine kept busy by others),
/// its heart beating meanwhile.
#[allow(clippy::too_many_arguments)]
fn hand_over(
    thread: std::thread::ScopedJoinHandle<'_, (Writer, mpsc::Receiver<Item>, f64)>,
    send: mpsc::Sender<Item>,
    handover: &AtomicBool,
    priority: Priority,
    writer_tid: &std::sync::atomic::AtomicI32,
    waiting: &Waiting,
    failure: &Failure,
    summary: &mut RecorderSummary,
    heart: &mut ipc::Heart,
) -> Result<Written> {
    handover.store(true, Ordering::Release);
    if priority == Priority::Idle {
        restore_priority(writer_tid.load(Ordering::Acquire));
    }
    drop(send);
    while !thread.is_finished() {
        heart.beat();
        std::thread::sleep(Duration::from_millis(5));
    }
    let (mut writer, items, writer_cpu_s) = thread
        .join()
        .map_err(|_| anyhow::anyhow!("the recorder's writer thread panicked"))?;
    summary.writer_cpu_s = writer_cpu_s;
    let left = waiting.memory.load(Ordering::Relaxed) + waiting.spooled.load(Ordering::Relaxed);
    if left > 1 << 20 {
        tracing::info!(
            "armrl recorder: writing the last {:.1} MB of recorded episodes",
            left as f64 / 1e6
        );
    }
    for (i, item) in items.try_iter().enumerate() {
        writer.handle(item, waiting, failure);
        if i % 256 == 0 {
            heart.beat();
        }
    }
    Ok(writer.finish())
}

/// Records the run `ctx` to `path` until `shutdown` is set. This thread takes what the
/// roles send as it comes (it must keep up, or the actors' frames are lost); a writer
/// thread at `config.priority` encodes and writes it, and after `shutdown` writes what is
/// left. With `live`, the recording is served on that address too ([`crate::live`]); an
/// address that cannot be bound (the supervisor checked it before the run) is said, and
/// the recording goes on without it. Actor `first_actor` is drawn on the plain topics (an
/// actor host's first actor; 0 on the learner host).
pub fn run(
    ctx: &RunContext,
    path: &Path,
    config: &RecordConfig,
    live: Option<std::net::SocketAddr>,
    first_actor: u32,
    shutdown: &AtomicBool,
) -> Result<RecorderSummary> {
    let priority = config.priority;
    let mb = |n: u64| usize::try_from(n.saturating_mul(1 << 20)).unwrap_or(usize::MAX);
    remove_stale_spools(path);
    let mut spool = Spool::new(path, mb(config.spool_mb));
    let mut rec = Recorder::create(path)?;
    rec.set_first_actor(first_actor);
    let live = live.and_then(|addr| {
        let served = crate::live::bind(addr).and_then(|l| {
            crate::live::Live::serve(l, &format!("armrl {}", ctx.run_id), &ctx.run_id)
        });
        match served {
            Ok(live) => {
                // The run's own channels go out from the receiving thread, as they come.
                live.reserve_direct(&[crate::mcap::EPISODE_CHANNEL.0, crate::mcap::LEARNER_TOPIC]);
                rec.serve_live(&live);
                tracing::info!("armrl recorder: serving the live view on ws://{addr}");
                Some(live)
            }
            Err(e) => {
                tracing::warn!("armrl recorder: {e:#}; recording without the live view");
                None
            }
        }
    });
    let mut ports = Ports::open(ctx)?;
    let mut intake = Intake {
        summary: RecorderSummary {
            path: path.to_path_buf(),
            ..Default::default()
        },
        timelines: HashMap::new(),
        admissions: HashMap::new(),
        replay: None,
        learner_version: 0,
        last_lag: None,
        memory_limit: mb(config.memory_mb),
        reported: false,
        spool_reported: false,
        bad_sample_logged: false,
        live_episode: live.as_ref().map(|l| {
            let (topic, name) = crate::mcap::EPISODE_CHANNEL;
            l.direct(topic, name, crate::mcap::OPEN_SCHEMA)
        }),
        live_learner: None,
    };
    let waiting = Waiting::default();
    let failure = Failure::default();
    let handover = AtomicBool::new(false);
    let writer_tid = std::sync::atomic::AtomicI32::new(0);
    let written = std::thread::scope(|s| -> Result<Written> {
        let (send, items) = mpsc::channel();
        let writer = Writer::new(rec);
        let thread = std::thread::Builder::new()
            .name("armrl-recorder-writer".into())
            .spawn_scoped(s, || {
                write_until(
                    writer,
                    items,
                    &waiting,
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
            ports.heart.beat();
            intake.report_failures(&mut ports.heart, &failure, &spool);
            // Read the flag first: what was sent before it was set is still drained below.
            let stopping = shutdown.load(Ordering::Relaxed);
            let mut busy = intake.take_frames(&ports, &mut spool, &waiting, &give)?;
            busy |= intake.take_scalars(&ports, &give, live.as_ref())?;
            if stopping {
                break;
            }
            if !busy {
                spool.flush(&give, &waiting.spooled, &mut intake.summary.frames_skipped);
                spool.recycle(&waiting.spooled);
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        spool.flush(&give, &waiting.spooled, &mut intake.summary.frames_skipped);
        intake.summary.receiver_cpu_s = thread_cpu_s();
        hand_over(
            thread,
            send,
            &handover,
            priority,
            &writer_tid,
            &waiting,
            &failure,
            &mut intake.summary,
            &mut ports.heart,
        )
    })?;
    let mut summary = intake.summary;
    summary.spooled_bytes = spool.total;
    summary.spool_error = spool.broken.take().or(written.spool_error);
    spool.remove();
    if written.error.is_some() && !intake.reported {
        ports.heart.write_failed();
    }
    summary.frames = written.frames;
    summary.frames_rejected += written.frames_rejected;
    summary.episodes_recorded = written.episodes_recorded;
    summary.episodes = written.episodes;
    summary.learner_stats = written.learner_stats;
    summary.frames_dropped += written.frames_dropped;
    summary.frames_skipped += written.frames_lost;
    summary.write_error = written.error;
    summary.bytes = std::fs::metadata(path).map_or(0, |m| m.len());
    summary.live = live.map(|l| l.counts());
    summary.process_cpu_s = process_cpu_s();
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
        let err = decode(&h, b"{}", &mut RecordDecoder::default())
            .err()
            .expect("short")
            .to_string();
        assert!(
            err.contains("actor 3 episode 7 step 2") && err.contains("3 of image"),
            "{err}"
        );
        let err = decode(&h, b"\xff\xffabc", &mut RecordDecoder::default())
            .err()
            .expect("bad scene");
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
        let mut decoder = RecordDecoder::default();
        let (r, img) = decode(&h, &payload, &mut decoder).unwrap();
        assert_eq!(r, &record, "integers stay integers, floats floats");
        assert_eq!(img.map(|i| i.rgb.to_vec()), Some(vec![1, 2, 3]));
    }

    /// A scratch directory of its own for a test.
    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("armrl-recorder-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn spooled_instants_come_back_in_order_and_the_file_is_emptied_once_read() {
        use std::os::unix::fs::FileExt;
        let dir = scratch("spool");
        let mut spool = Spool::new(&dir.join("run.mcap"), 1 << 30);
        let unread = AtomicUsize::new(0);
        let items = std::cell::RefCell::new(Vec::new());
        let give = |i: Item| items.borrow_mut().push(i);
        let mut lost = 0;
        let header = |t: u32| FrameHeader {
            episode_id: 3,
            actor_id: 1,
            t,
            scene_bytes: t,
            ..Default::default()
        };
        for t in 0..5u32 {
            spool.push(
                100 + u64::from(t),
                &header(t),
                &vec![t as u8; t as usize],
                &unread,
            );
        }
        spool.flush(&give, &unread, &mut lost);
        spool.push(200, &header(9), &[9; 9], &unread);
        spool.flush(&give, &unread, &mut lost);
        assert_eq!(lost, 0);
        assert!(
            spool.path.ends_with("run.mcap.spool"),
            "{}",
            spool.path.display()
        );
        let mut seen = Vec::new();
        let mut frames = 0;
        for item in items.borrow_mut().drain(..) {
            let Item::Spooled {
                file,
                offset,
                len,
                frames: n,
            } = item
            else {
                panic!("only spool blocks were given");
            };
            frames += n;
            let mut block = vec![0; len];
            file.read_exact_at(&mut block, offset).unwrap();
            let mut rest = &block[..];
            while let Some(r) = next_spooled(&mut rest) {
                let (t_ns, h, payload) = r.unwrap();
                assert_eq!(payload, vec![h.t as u8; h.t as usize]);
                seen.push((t_ns, h.t, h.episode_id, h.actor_id));
            }
            // The writer has read the block.
            unread.fetch_sub(len, Ordering::Release);
        }
        assert_eq!(frames, 6);
        assert_eq!(
            seen,
            [(100, 0), (101, 1), (102, 2), (103, 3), (104, 4), (200, 9)].map(|(a, t)| (a, t, 3, 1))
        );
        assert_eq!(unread.load(Ordering::Relaxed), 0);
        assert!(spool.total > 0 && spool.end == spool.total);
        spool.recycle(&unread);
        assert_eq!(
            (spool.end, std::fs::metadata(&spool.path).unwrap().len()),
            (0, 0)
        );
        // A block cut short is an error, not a panic.
        let mut block = Vec::new();
        encode_spooled(&mut block, 1, &header(4), &[4; 4]);
        let mut cut = &block[..block.len() - 1];
        assert!(next_spooled(&mut cut).unwrap().is_err());
        let path = spool.path.clone();
        spool.remove();
        assert!(!path.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_spool_that_cannot_be_written_counts_its_instants_lost_and_is_not_used_again() {
        let dir = scratch("spool-broken");
        // A directory where the spool file should be: it cannot be opened as a file.
        std::fs::create_dir_all(dir.join("run.mcap.spool")).unwrap();
        let mut spool = Spool::new(&dir.join("run.mcap"), 1 << 30);
        let unread = AtomicUsize::new(0);
        let mut lost = 0;
        let h = FrameHeader::default();
        spool.active = true;
        spool.push(1, &h, &[1; 10], &unread);
        spool.push(2, &h, &[2; 10], &unread);
        spool.flush(&|_| panic!("nothing is handed over"), &unread, &mut lost);
        assert_eq!((lost, unread.load(Ordering::Relaxed)), (2, 0));
        assert_eq!(spool.room(), 0);
        assert!(!spool.active);
        assert!(spool.broken.as_deref().unwrap().contains("run.mcap.spool"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn stale_spools_beside_the_recording_are_removed() {
        let dir = scratch("stale");
        std::fs::write(dir.join("run.mcap.spool"), b"old").unwrap();
        std::fs::write(dir.join("run.mcap"), b"kept").unwrap();
        remove_stale_spools(&dir.join("run-1.mcap"));
        assert!(!dir.join("run.mcap.spool").exists());
        assert!(dir.join("run.mcap").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
