//! Replay's write-ahead log: what replay takes in, appended in order to segment files and
//! synced in groups, so that an acknowledgement can wait for the step to be on disk.
//!
//! A position in the log (an LSN) counts the bytes of its records from the log's start,
//! across segments: a segment `<base LSN, 20 digits>.wal` starts with a [`SEGMENT_HEADER`]
//! bytes header (magic, [`FORMAT`], the protocol version, the run's log id, its base LSN,
//! a CRC-32C of them) and holds the records from its base on. A record is `len u32 | kind u8
//! | 0 u8 | 0 u16 | lsn u64 | payload (len bytes) | CRC-32C u32` (little-endian; the CRC over
//! everything before it), its `lsn` its own position, so that bytes of another place or
//! another log never read as a record here.
//!
//! [`Log`] is the appending side: records go into an open group in memory; [`Log::pump`]
//! hands a group that is due (older than [`Commit::interval`] or larger than
//! [`Commit::bytes`]) to the `armrl-log` thread, which appends it, syncs it
//! (`fdatasync`) and says how far the log is durable. A write that fails (a full disk) is
//! cut back and tried again every [`RETRY`] until it succeeds; the log is not durable past
//! it meanwhile. [`Log::roll`] starts a new segment (a snapshot's start), [`Log::forget_below`]
//! deletes the segments a durable snapshot covers.
//!
//! [`read`] is the restoring side: every record from a snapshot's LSN on, checked. Only the
//! last record of the last segment may be torn (a crash during its write: never synced,
//! so never acknowledged), and it is reported to be cut ([`cut`]); anything else that does
//! not check (a bad CRC with records after it, a record at the wrong position, another
//! protocol's or another run's segment, a segment that does not start where the previous
//! ended) is refused naming the file and the offset, never taken as data.

use armrl_proto::PROTOCOL_VERSION;
use std::fs::{File, OpenOptions};
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The log's format (segment header and records).
pub const FORMAT: u32 = 1;

const MAGIC: &[u8; 8] = b"ARMRLWAL";

/// Bytes of a segment's header.
pub const SEGMENT_HEADER: usize = 40;

/// Bytes of a record's header (`len`, `kind`, padding, `lsn`) and of its CRC.
const RECORD_HEAD: usize = 16;
const RECORD_CRC: usize = 4;

/// Bytes a record takes beside its payload.
pub const RECORD_OVERHEAD: usize = RECORD_HEAD + RECORD_CRC;

/// How long a failed write waits before it is tried again.
pub const RETRY: Duration = Duration::from_millis(200);

/// What a record holds (the payload's meaning is its writer's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// Steps as replay took them in.
    Steps = 1,
    /// The rate limiter's counts.
    Counts = 2,
    /// Queue-table fragments the learner was given.
    Taken = 3,
    /// Queue-table fragments dropped as too old.
    Stale = 4,
    /// Queue-table fragments given back (their learner went away).
    GivenBack = 5,
}

impl Kind {
    fn of(byte: u8) -> Option<Self> {
        Some(match byte {
            1 => Self::Steps,
            2 => Self::Counts,
            3 => Self::Taken,
            4 => Self::Stale,
            5 => Self::GivenBack,
            _ => return None,
        })
    }
}

/// Why the log cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// A file operation failed.
    #[error("replay log {path}: {reason}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        reason: String,
    },
    /// Bytes that are not the log's: refused, never taken as data.
    #[error("replay log {path}: {what} at offset {offset}")]
    Corrupt {
        /// The segment.
        path: PathBuf,
        /// Where in it.
        offset: u64,
        /// What does not check.
        what: String,
    },
    /// A segment of another format or protocol version.
    #[error(
        "replay log {path}: written by armrl protocol v{protocol} (log format {format}); this replay speaks v{PROTOCOL_VERSION} (format {FORMAT})"
    )]
    OtherVersion {
        /// The segment.
        path: PathBuf,
        /// Its protocol version.
        protocol: u32,
        /// Its format.
        format: u32,
    },
    /// A segment of another run's log.
    #[error(
        "replay log {path}: a segment of another log (id {theirs:016x}; the snapshot's is {ours:016x})"
    )]
    OtherLog {
        /// The segment.
        path: PathBuf,
        /// Its log id.
        theirs: u64,
        /// The log id expected.
        ours: u64,
    },
    /// The segments do not follow the snapshot or each other.
    #[error("replay log {path}: {what}")]
    Sequence {
        /// The segment (or the directory).
        path: PathBuf,
        /// How they do not follow.
        what: String,
    },
}

fn io(path: &Path, e: std::io::Error) -> LogError {
    LogError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// The file of the segment that starts at `base_lsn` in `dir`.
pub fn segment_path(dir: &Path, base_lsn: u64) -> PathBuf {
    dir.join(format!("{base_lsn:020}.wal"))
}

/// A segment's header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SegmentHeader {
    format: u32,
    protocol: u32,
    log_id: u64,
    base_lsn: u64,
}

impl SegmentHeader {
    fn bytes(&self) -> [u8; SEGMENT_HEADER] {
        let mut b = [0u8; SEGMENT_HEADER];
        b[..8].copy_from_slice(MAGIC);
        b[8..12].copy_from_slice(&self.format.to_le_bytes());
        b[12..16].copy_from_slice(&self.protocol.to_le_bytes());
        b[16..24].copy_from_slice(&self.log_id.to_le_bytes());
        b[24..32].copy_from_slice(&self.base_lsn.to_le_bytes());
        let crc = crc32c::crc32c(&b[..32]);
        b[32..36].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// The header at the start of `bytes` (a segment read from `path`), checked.
    fn parse(bytes: &[u8], path: &Path) -> Result<Self, LogError> {
        let corrupt = |what: &str| LogError::Corrupt {
            path: path.to_path_buf(),
            offset: 0,
            what: what.into(),
        };
        if bytes.len() < SEGMENT_HEADER || &bytes[..8] != MAGIC {
            return Err(corrupt("not a segment of a replay log (no header)"));
        }
        if crc32c::crc32c(&bytes[..32]) != u32_at(bytes, 32) || bytes[36..40] != [0; 4] {
            return Err(corrupt("the segment header fails its checksum"));
        }
        let h = Self {
            format: u32_at(bytes, 8),
            protocol: u32_at(bytes, 12),
            log_id: u64_at(bytes, 16),
            base_lsn: u64_at(bytes, 24),
        };
        if h.format != FORMAT || h.protocol != PROTOCOL_VERSION {
            return Err(LogError::OtherVersion {
                path: path.to_path_buf(),
                protocol: h.protocol,
                format: h.format,
            });
        }
        Ok(h)
    }
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

/// Appends the record `kind` of `payload`, at position `lsn`, to `out`.
pub fn encode(out: &mut Vec<u8>, kind: Kind, lsn: u64, payload: &[u8]) {
    encode_parts(out, kind, lsn, &[payload]);
}

/// [`encode`] of a payload that is `parts` one after the other (copied once, into `out`).
pub fn encode_parts(out: &mut Vec<u8>, kind: Kind, lsn: u64, parts: &[&[u8]]) {
    let start = out.len();
    let len: usize = parts.iter().map(|p| p.len()).sum();
    out.extend_from_slice(&(len as u32).to_le_bytes());
    out.extend_from_slice(&[kind as u8, 0, 0, 0]);
    out.extend_from_slice(&lsn.to_le_bytes());
    for p in parts {
        out.extend_from_slice(p);
    }
    let crc = crc32c::crc32c(&out[start..]);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// One record read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    /// What it holds.
    pub kind: Kind,
    /// Its position.
    pub lsn: u64,
    /// Its payload.
    pub payload: Vec<u8>,
}

/// A last record that a crash left half written: never synced, so never acknowledged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TornTail {
    /// The segment.
    pub path: PathBuf,
    /// Where the torn record starts (the segment is cut back to it).
    pub offset: u64,
    /// The torn bytes.
    pub bytes: u64,
}

/// What [`read`] found.
#[derive(Debug, Default)]
pub struct Replayed {
    /// Every record from the snapshot's position on, in order.
    pub records: Vec<Record>,
    /// Where the log ends (the next record's position).
    pub end_lsn: u64,
    /// The torn last record, if the log ended in one.
    pub torn: Option<TornTail>,
    /// Segments that end at or before the snapshot's position (a crash after the snapshot,
    /// before they were deleted): the caller deletes them.
    pub covered: Vec<PathBuf>,
    /// The segments read, oldest first, with their base positions.
    pub segments: Vec<(u64, PathBuf)>,
}

/// The segments in `dir`, by base position (none if `dir` does not exist).
fn segments(dir: &Path) -> Result<Vec<(u64, PathBuf)>, LogError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io(dir, e)),
    };
    let mut found = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| io(dir, e))?.path();
        let base = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix(".wal"))
            .filter(|n| n.len() == 20)
            .and_then(|n| n.parse::<u64>().ok());
        if let Some(base) = base {
            found.push((base, path));
        }
    }
    found.sort();
    Ok(found)
}

/// Every record of the log in `dir` (id `log_id`) from position `from_lsn` (a snapshot's)
/// on, checked (see the module's docs).
pub fn read(dir: &Path, log_id: u64, from_lsn: u64) -> Result<Replayed, LogError> {
    let all = segments(dir)?;
    let mut out = Replayed {
        end_lsn: from_lsn,
        ..Replayed::default()
    };
    let n = all.len();
    let mut expected = from_lsn;
    for (i, (named_base, path)) in all.into_iter().enumerate() {
        let last = i + 1 == n;
        let bytes = std::fs::read(&path).map_err(|e| io(&path, e))?;
        if bytes.len() < SEGMENT_HEADER && last {
            // The newest segment, its header cut by the crash: it holds nothing ([`cut`]
            // deletes it).
            out.torn = Some(TornTail {
                path: path.clone(),
                offset: 0,
                bytes: bytes.len() as u64,
            });
            continue;
        }
        let header = SegmentHeader::parse(&bytes, &path)?;
        if header.log_id != log_id {
            return Err(LogError::OtherLog {
                path,
                theirs: header.log_id,
                ours: log_id,
            });
        }
        if header.base_lsn != named_base {
            return Err(LogError::Sequence {
                path,
                what: format!(
                    "its header starts at position {}, its name at {named_base}",
                    header.base_lsn
                ),
            });
        }
        let end = header.base_lsn + (bytes.len() - SEGMENT_HEADER) as u64;
        if out.segments.is_empty() && end <= from_lsn && !last {
            out.covered.push(path);
            continue;
        }
        // The first segment read may start before the snapshot's position (a roll that
        // failed left the log in one segment): its records before the position are skipped.
        let first = out.segments.is_empty();
        if (first && header.base_lsn > expected) || (!first && header.base_lsn != expected) {
            return Err(LogError::Sequence {
                path,
                what: format!(
                    "starts at position {}, but {} ends at {expected}",
                    header.base_lsn,
                    if out.segments.is_empty() {
                        "what the snapshot covers"
                    } else {
                        "the segment before it"
                    }
                ),
            });
        }
        let before = out.records.len();
        let (records_end, torn) = read_records(&bytes, &header, &path, last, &mut out.records)?;
        let seg_end = header.base_lsn + (records_end - SEGMENT_HEADER) as u64;
        if first && header.base_lsn < from_lsn {
            let covered = out.records[before..]
                .iter()
                .position(|r| r.lsn >= from_lsn)
                .map_or(out.records.len(), |k| before + k);
            let at = out.records.get(covered).map_or(seg_end, |r| r.lsn);
            if at != from_lsn {
                return Err(LogError::Sequence {
                    path,
                    what: format!(
                        "no record starts at position {from_lsn}, where the snapshot ends"
                    ),
                });
            }
            out.records.drain(before..covered);
        }
        out.segments.push((header.base_lsn, path));
        expected = seg_end;
        out.torn = out.torn.or(torn);
    }
    out.end_lsn = expected;
    Ok(out)
}

/// The records of one segment into `records`; where they end, and the torn tail if this
/// (`last`) segment ends in one.
///
/// A record that does not read whole (short, reaching past the end, failing its CRC, at the
/// wrong position, of an unknown kind) ends the log if the segment is the last and no whole
/// record follows it anywhere after (a write the crash cut: never synced, so never
/// acknowledged); otherwise it is refused.
fn read_records(
    bytes: &[u8],
    header: &SegmentHeader,
    path: &Path,
    last: bool,
    records: &mut Vec<Record>,
) -> Result<(usize, Option<TornTail>), LogError> {
    let mut at = SEGMENT_HEADER;
    while at < bytes.len() {
        let record = match record_at(bytes, header.base_lsn, at) {
            Ok(r) => r,
            Err(_) if last && !whole_record_after(bytes, header.base_lsn, at) => {
                let torn = TornTail {
                    path: path.to_path_buf(),
                    offset: at as u64,
                    bytes: (bytes.len() - at) as u64,
                };
                return Ok((at, Some(torn)));
            }
            Err(what) => {
                return Err(LogError::Corrupt {
                    path: path.to_path_buf(),
                    offset: at as u64,
                    what,
                });
            }
        };
        at += RECORD_OVERHEAD + record.payload.len();
        records.push(record);
    }
    Ok((at, None))
}

/// The whole record at byte `at` of a segment of base position `base`, or what is wrong
/// with it.
fn record_at(bytes: &[u8], base: u64, at: usize) -> Result<Record, String> {
    let left = bytes.len() - at;
    if left < RECORD_OVERHEAD {
        return Err(format!(
            "{left} bytes where a record needs at least {RECORD_OVERHEAD}"
        ));
    }
    let len = u32_at(bytes, at) as usize;
    let size = RECORD_OVERHEAD.saturating_add(len);
    if size > left {
        return Err(format!(
            "a record of {size} bytes where the segment has {left} left"
        ));
    }
    let body = &bytes[at..at + RECORD_HEAD + len];
    if crc32c::crc32c(body) != u32_at(bytes, at + RECORD_HEAD + len) {
        return Err("a record that fails its checksum".into());
    }
    let lsn = u64_at(bytes, at + 8);
    let position = base + (at - SEGMENT_HEADER) as u64;
    if lsn != position {
        return Err(format!("a record of position {lsn} at position {position}"));
    }
    let kind = Kind::of(bytes[at + 4])
        .ok_or_else(|| format!("a record of unknown kind {}", bytes[at + 4]))?;
    Ok(Record {
        kind,
        lsn,
        payload: bytes[at + RECORD_HEAD..at + RECORD_HEAD + len].to_vec(),
    })
}

/// Whether a whole record of its own position starts anywhere after byte `at`: then the
/// bytes at `at` are damage inside the log, not its torn end.
fn whole_record_after(bytes: &[u8], base: u64, at: usize) -> bool {
    let end = bytes.len().saturating_sub(RECORD_OVERHEAD);
    (at + 1..=end).any(|off| {
        // Its own position first: a cheap test that almost every offset fails.
        u64_at(bytes, off + 8) == base + (off - SEGMENT_HEADER) as u64
            && record_at(bytes, base, off).is_ok()
    })
}

/// Cuts a torn tail off its segment (synced); a segment torn within its header is deleted.
pub fn cut(torn: &TornTail) -> Result<(), LogError> {
    if torn.offset < SEGMENT_HEADER as u64 {
        std::fs::remove_file(&torn.path).map_err(|e| io(&torn.path, e))?;
        let dir = torn.path.parent().unwrap_or(Path::new("."));
        return sync_dir(dir);
    }
    let f = OpenOptions::new()
        .write(true)
        .open(&torn.path)
        .map_err(|e| io(&torn.path, e))?;
    f.set_len(torn.offset).map_err(|e| io(&torn.path, e))?;
    f.sync_all().map_err(|e| io(&torn.path, e))
}

/// When a group of records is handed to the writer: when it is older than `interval` or
/// holds more than `bytes`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Commit {
    /// The oldest record's longest wait.
    pub interval: Duration,
    /// The largest group.
    pub bytes: usize,
}

impl Default for Commit {
    fn default() -> Self {
        Self {
            interval: Duration::from_millis(20),
            bytes: 1 << 20,
        }
    }
}

/// What the writer thread is asked, in order.
enum Job {
    /// Append these records (ending at `end_lsn`) and sync them.
    Write { bytes: Vec<u8>, end_lsn: u64 },
    /// Start a new segment at `base_lsn`.
    Roll { base_lsn: u64 },
    /// Delete the segments that end at or before `below`.
    Forget { below: u64 },
}

/// What the writer thread says.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The log is durable up to `lsn`.
    Durable {
        /// The position.
        lsn: u64,
    },
    /// A write failed and waits to be tried again (said once per failure).
    Failing {
        /// Why.
        error: String,
    },
    /// A write that had failed went through after `after_s` seconds.
    Recovered {
        /// Seconds since the first failure.
        after_s: f64,
    },
    /// Segments could not be created or deleted (the log goes on in the current one).
    Segment {
        /// Why.
        error: String,
    },
}

/// The appending side of the log (see the module's docs).
pub struct Log {
    dir: PathBuf,
    commit: Commit,
    jobs: Option<Sender<Job>>,
    events: Receiver<Event>,
    thread: Option<JoinHandle<()>>,
    /// Records not handed to the writer yet, and when the oldest of them came.
    group: Vec<u8>,
    group_since: Option<Instant>,
    /// The next record's position, and how far the writer said the log is durable.
    next_lsn: u64,
    durable_lsn: u64,
    /// Groups handed to the writer and not yet durable.
    in_flight: usize,
    /// Set when the log is dropped: a write that keeps failing is given up then.
    closing: Arc<AtomicBool>,
}

impl Log {
    /// A log in `dir` (created if missing) going on from position `base_lsn` (a restored
    /// snapshot's, after its records were read) with id `log_id`: a new segment at
    /// `base_lsn`, its header and the directory synced, and the writer thread.
    pub fn create(
        dir: &Path,
        log_id: u64,
        base_lsn: u64,
        commit: Commit,
    ) -> Result<Self, LogError> {
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        // The segments before it (read by the restore) are forgotten like its own.
        let mut bases: Vec<u64> = segments(dir)?
            .into_iter()
            .map(|(base, _)| base)
            .filter(|&base| base < base_lsn)
            .collect();
        bases.push(base_lsn);
        let file = new_segment(dir, log_id, base_lsn)?;
        let (jobs, job_rx) = mpsc::channel();
        let (event_tx, events) = mpsc::channel();
        let closing = Arc::new(AtomicBool::new(false));
        let writer = Writer {
            closing: closing.clone(),
            dir: dir.to_path_buf(),
            log_id,
            file,
            path: segment_path(dir, base_lsn),
            segments: bases,
            events: event_tx,
        };
        let thread = std::thread::Builder::new()
            .name("armrl-log".into())
            .spawn(move || writer.run(job_rx))
            .map_err(|e| io(dir, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            commit,
            jobs: Some(jobs),
            events,
            thread: Some(thread),
            group: Vec::new(),
            group_since: None,
            next_lsn: base_lsn,
            durable_lsn: base_lsn,
            in_flight: 0,
            closing,
        })
    }

    /// The log's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Appends a record of `kind` to the open group: its position.
    pub fn append(&mut self, kind: Kind, payload: &[u8]) -> u64 {
        self.append_parts(kind, &[payload])
    }

    /// [`Self::append`] of a payload that is `parts` one after the other.
    pub fn append_parts(&mut self, kind: Kind, parts: &[&[u8]]) -> u64 {
        let lsn = self.next_lsn;
        encode_parts(&mut self.group, kind, lsn, parts);
        let len: usize = parts.iter().map(|p| p.len()).sum();
        self.next_lsn += (RECORD_OVERHEAD + len) as u64;
        self.group_since.get_or_insert_with(Instant::now);
        lsn
    }

    /// The next record's position.
    pub fn next_lsn(&self) -> u64 {
        self.next_lsn
    }

    /// How far the log is durable: every record before this position is synced.
    pub fn durable_lsn(&self) -> u64 {
        self.durable_lsn
    }

    /// Bytes appended and not yet durable.
    pub fn pending_bytes(&self) -> u64 {
        self.next_lsn - self.durable_lsn
    }

    /// Takes the writer's news (durable positions move on), then hands the open group to
    /// the writer if it is due and none is in flight, or if `now`: what the writer said
    /// since the last call, beside the positions (failures, for the caller to report).
    pub fn pump(&mut self, now: bool) -> Vec<Event> {
        let mut said = Vec::new();
        while let Ok(event) = self.events.try_recv() {
            match event {
                Event::Durable { lsn } => {
                    self.durable_lsn = self.durable_lsn.max(lsn);
                    self.in_flight = self.in_flight.saturating_sub(1);
                }
                other => said.push(other),
            }
        }
        let due = self
            .group_since
            .is_some_and(|t| t.elapsed() >= self.commit.interval)
            || self.group.len() >= self.commit.bytes;
        if !self.group.is_empty() && (now || (due && self.in_flight == 0)) {
            self.hand_off();
        }
        said
    }

    fn hand_off(&mut self) {
        // The next group starts with room for one as large (it grows by doubling else).
        let room = self.group.len();
        let bytes = std::mem::replace(&mut self.group, Vec::with_capacity(room));
        self.group_since = None;
        self.in_flight += 1;
        self.send(Job::Write {
            bytes,
            end_lsn: self.next_lsn,
        });
    }

    fn send(&self, job: Job) {
        if let Some(jobs) = &self.jobs {
            // The writer ends only when `jobs` is dropped.
            let _ = jobs.send(job);
        }
    }

    /// Hands off the open group and starts a new segment at the next position, which it
    /// returns: a snapshot taken now covers the log up to it.
    pub fn roll(&mut self) -> u64 {
        if !self.group.is_empty() {
            self.hand_off();
        }
        self.send(Job::Roll {
            base_lsn: self.next_lsn,
        });
        self.next_lsn
    }

    /// Deletes the segments that end at or before `lsn` (a durable snapshot covers them).
    pub fn forget_below(&mut self, lsn: u64) {
        self.send(Job::Forget { below: lsn });
    }

    /// Waits until every record appended is durable, or `timeout` passes: whether it is.
    pub fn sync(&mut self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let _ = self.pump(true);
        while self.durable_lsn < self.next_lsn && Instant::now() < deadline {
            match self.events.recv_timeout(Duration::from_millis(10)) {
                Ok(Event::Durable { lsn }) => {
                    self.durable_lsn = self.durable_lsn.max(lsn);
                    self.in_flight = self.in_flight.saturating_sub(1);
                }
                Ok(_) | Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        self.durable_lsn >= self.next_lsn
    }
}

impl Drop for Log {
    fn drop(&mut self) {
        if !self.group.is_empty() {
            self.hand_off();
        }
        // The writer writes what it was given (a write that fails is given up), then ends.
        self.closing.store(true, Ordering::Relaxed);
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Creates the segment at `base_lsn` in `dir`, its header synced and the directory too.
fn new_segment(dir: &Path, log_id: u64, base_lsn: u64) -> Result<File, LogError> {
    let path = segment_path(dir, base_lsn);
    let mut file = OpenOptions::new()
        .create(true)
        .truncate(true)
        .write(true)
        .open(&path)
        .map_err(|e| io(&path, e))?;
    let header = SegmentHeader {
        format: FORMAT,
        protocol: PROTOCOL_VERSION,
        log_id,
        base_lsn,
    };
    file.write_all(&header.bytes()).map_err(|e| io(&path, e))?;
    file.sync_all().map_err(|e| io(&path, e))?;
    sync_dir(dir)?;
    Ok(file)
}

/// Syncs a directory (a file created or deleted in it survives a crash).
fn sync_dir(dir: &Path) -> Result<(), LogError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| io(dir, e))
}

/// The writer thread's state: the open segment and the bases of every segment it knows.
struct Writer {
    dir: PathBuf,
    log_id: u64,
    file: File,
    path: PathBuf,
    /// Base positions of the segments in the directory, oldest first (the last is open).
    segments: Vec<u64>,
    events: Sender<Event>,
    closing: Arc<AtomicBool>,
}

impl Writer {
    fn run(mut self, jobs: Receiver<Job>) {
        while let Ok(job) = jobs.recv() {
            match job {
                Job::Write { bytes, end_lsn } => self.write(&bytes, end_lsn),
                Job::Roll { base_lsn } => match new_segment(&self.dir, self.log_id, base_lsn) {
                    Ok(file) => {
                        self.file = file;
                        self.path = segment_path(&self.dir, base_lsn);
                        self.segments.push(base_lsn);
                    }
                    Err(e) => {
                        let _ = self.events.send(Event::Segment {
                            error: e.to_string(),
                        });
                    }
                },
                Job::Forget { below } => self.forget(below),
            }
        }
    }

    /// Appends and syncs `bytes`, trying again every [`RETRY`] until it goes through.
    fn write(&mut self, bytes: &[u8], end_lsn: u64) {
        let mut failing: Option<Instant> = None;
        loop {
            match self.try_write(bytes) {
                Ok(()) => break,
                Err(_) if self.closing.load(Ordering::Relaxed) => return,
                Err(e) => {
                    if failing.is_none() {
                        let _ = self.events.send(Event::Failing {
                            error: e.to_string(),
                        });
                    }
                    failing.get_or_insert_with(Instant::now);
                    std::thread::sleep(RETRY);
                }
            }
        }
        if let Some(t) = failing {
            let _ = self.events.send(Event::Recovered {
                after_s: t.elapsed().as_secs_f64(),
            });
        }
        let _ = self.events.send(Event::Durable { lsn: end_lsn });
    }

    /// One attempt: a failed write is cut back to where it started, so that the segment
    /// holds whole records only.
    fn try_write(&mut self, bytes: &[u8]) -> Result<(), LogError> {
        let start = self
            .file
            .seek(SeekFrom::End(0))
            .map_err(|e| io(&self.path, e))?;
        let written = self
            .file
            .write_all(bytes)
            .and_then(|()| self.file.sync_data());
        if let Err(e) = written {
            let _ = self.file.set_len(start);
            return Err(io(&self.path, e));
        }
        Ok(())
    }

    /// Deletes the segments that end at or before `below` (never the open one).
    fn forget(&mut self, below: u64) {
        let mut kept = Vec::with_capacity(self.segments.len());
        let n = self.segments.len();
        for i in 0..n {
            let base = self.segments[i];
            let ends = self.segments.get(i + 1).copied();
            match ends {
                Some(end) if end <= below => {
                    let path = segment_path(&self.dir, base);
                    if let Err(e) = std::fs::remove_file(&path) {
                        let _ = self.events.send(Event::Segment {
                            error: io(&path, e).to_string(),
                        });
                        kept.push(base);
                    }
                }
                _ => kept.push(base),
            }
        }
        self.segments = kept;
        if let Err(e) = sync_dir(&self.dir) {
            let _ = self.events.send(Event::Segment {
                error: e.to_string(),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("armrl-log-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// A log of `n` records of growing payloads, synced and closed: the records.
    fn written(dir: &Path, n: usize) -> Vec<Record> {
        let mut log = Log::create(dir, 7, 0, Commit::default()).unwrap();
        let mut records = Vec::new();
        for i in 0..n {
            let payload: Vec<u8> = (0..(i * 7 % 50) as u8).collect();
            let kind = [Kind::Steps, Kind::Counts, Kind::Taken][i % 3];
            let lsn = log.append(kind, &payload);
            records.push(Record { kind, lsn, payload });
            let _ = log.pump(i % 4 == 0);
        }
        assert!(log.sync(Duration::from_secs(10)));
        records
    }

    #[test]
    fn records_come_back_in_order_from_any_snapshot_position() {
        let dir = scratch("roundtrip");
        let records = written(&dir, 40);
        let back = read(&dir, 7, 0).unwrap();
        assert_eq!(back.records, records);
        assert_eq!(back.torn, None);
        let last = records.last().unwrap();
        assert_eq!(
            back.end_lsn,
            last.lsn + (RECORD_OVERHEAD + last.payload.len()) as u64
        );
        // From a position inside the one segment (a snapshot whose roll failed): the
        // records from it on; a position between records' starts is refused.
        for k in [1, 17, 39] {
            let from = read(&dir, 7, records[k].lsn).unwrap();
            assert_eq!(from.records, records[k..]);
            assert_eq!(from.end_lsn, back.end_lsn);
        }
        let end = read(&dir, 7, back.end_lsn).unwrap();
        assert!(end.records.is_empty());
        let err = read(&dir, 7, records[5].lsn + 1).unwrap_err().to_string();
        assert!(err.contains("no record starts at position"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_flipped_bit_before_the_last_record_is_refused_naming_the_offset() {
        let dir = scratch("flip");
        let records = written(&dir, 6);
        let path = segment_path(&dir, 0);
        let clean = std::fs::read(&path).unwrap();
        let last_start = SEGMENT_HEADER + records.last().unwrap().lsn as usize;
        for byte in 0..last_start {
            for bit in 0..8 {
                let mut bytes = clean.clone();
                bytes[byte] ^= 1 << bit;
                std::fs::write(&path, &bytes).unwrap();
                match read(&dir, 7, 0) {
                    Err(e @ (LogError::Corrupt { .. } | LogError::OtherVersion { .. })) => {
                        assert!(e.to_string().contains(&path.display().to_string()), "{e}");
                    }
                    // Damage before the last record is never a torn tail: whole records
                    // follow it.
                    other => panic!("byte {byte} bit {bit}: {other:?}"),
                }
            }
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_last_record_cut_at_any_byte_is_a_torn_tail_and_the_rest_reads() {
        let dir = scratch("torn");
        let records = written(&dir, 5);
        let path = segment_path(&dir, 0);
        let clean = std::fs::read(&path).unwrap();
        let last_start = SEGMENT_HEADER + records.last().unwrap().lsn as usize;
        for cut_at in last_start + 1..clean.len() {
            std::fs::write(&path, &clean[..cut_at]).unwrap();
            let back = read(&dir, 7, 0).unwrap();
            assert_eq!(back.records, records[..4], "cut at {cut_at}");
            let torn = back.torn.clone().expect("a torn tail");
            assert_eq!(
                (torn.offset, torn.bytes),
                (last_start as u64, (cut_at - last_start) as u64)
            );
            if cut_at == clean.len() - 1 {
                cut(&torn).unwrap();
                let again = read(&dir, 7, 0).unwrap();
                assert_eq!((again.records.len(), again.torn), (4, None));
            }
        }
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn another_run_protocol_or_position_is_refused() {
        let dir = scratch("other");
        written(&dir, 3);
        let e = read(&dir, 8, 0).unwrap_err();
        assert!(
            matches!(
                e,
                LogError::OtherLog {
                    theirs: 7,
                    ours: 8,
                    ..
                }
            ),
            "{e}"
        );
        // The snapshot says the log goes on from a position no segment starts at.
        let e = read(&dir, 7, 5).unwrap_err();
        assert!(matches!(e, LogError::Sequence { .. }), "{e}");
        // A segment of another protocol.
        let path = segment_path(&dir, 0);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[12..16].copy_from_slice(&(PROTOCOL_VERSION + 1).to_le_bytes());
        let crc = crc32c::crc32c(&bytes[..32]);
        bytes[32..36].copy_from_slice(&crc.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let e = read(&dir, 7, 0).unwrap_err();
        assert!(
            matches!(e, LogError::OtherVersion { .. })
                && e.to_string()
                    .contains(&format!("v{}", PROTOCOL_VERSION + 1)),
            "{e}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_roll_starts_a_segment_that_a_snapshot_reads_from_and_forget_deletes_the_old() {
        let dir = scratch("roll");
        let mut log = Log::create(&dir, 7, 0, Commit::default()).unwrap();
        log.append(Kind::Steps, b"before the snapshot");
        let at = log.roll();
        log.append(Kind::Steps, b"after it");
        assert!(log.sync(Duration::from_secs(10)));
        // From the snapshot's position: the records after it; the older segment is covered.
        let back = read(&dir, 7, at).unwrap();
        assert_eq!(back.records.len(), 1);
        assert_eq!(back.records[0].payload, b"after it");
        assert_eq!(back.covered, [segment_path(&dir, 0)]);
        // From the start: both, across the segments.
        assert_eq!(read(&dir, 7, 0).unwrap().records.len(), 2);
        log.forget_below(at);
        assert!(log.sync(Duration::from_secs(10)));
        drop(log);
        assert!(!segment_path(&dir, 0).exists());
        assert_eq!(read(&dir, 7, at).unwrap().records.len(), 1);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
