//! Durable acknowledgements: what replay takes in goes to its write-ahead log
//! ([`crate::log`]) as it is taken, and an actor's acknowledgement
//! ([`armrl_proto::ReplayStatus::next_seq_per_actor`]) moves only once the log is synced past
//! the step. A replay killed at any moment comes back from its snapshot and the log with
//! every step it acknowledged.
//!
//! After each pass over the steps service, replay marks the log's position with its
//! per-actor counters; a mark becomes the acknowledgement once the writer says the log is
//! durable up to it. What the status says as received (the counters themselves) goes ahead
//! of it by a group commit (2 ms and a sync, by default).

use crate::log::{Commit, Event, Kind, Log, LogError, Replayed};
use armrl_proto::{MAX_ACTORS, Step};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the log said since the last call, for the caller to report.
#[derive(Debug, Clone, PartialEq)]
pub enum News {
    /// The log cannot be written (a full disk): acknowledgements wait.
    Failing(String),
    /// It is written again after that many seconds.
    Recovered(f64),
    /// Segments could not be created or deleted.
    Segment(String),
}

/// The log in use, and the acknowledgements it has made durable.
pub struct Durable {
    log: Log,
    log_id: u64,
    /// Positions not yet durable, each with the counters that are acknowledged once it is.
    marks: VecDeque<(u64, [u64; MAX_ACTORS])>,
    acked: [u64; MAX_ACTORS],
    /// The position of the last mark.
    marked: u64,
    /// Where the log was last rolled (a snapshot covers what is before).
    rolled_at: u64,
    samples: u64,
    /// Bytes of steps appended over this process.
    pub bytes: u64,
    /// Times the log became durable further over this process (one per group synced, or
    /// fewer: groups that finish between two looks count once).
    pub syncs: u64,
}

impl Durable {
    /// The log in `dir` of id `log_id` going on from position `lsn` (the restore's end),
    /// with every step before it acknowledged as `acked`.
    pub fn open(
        dir: &Path,
        log_id: u64,
        lsn: u64,
        commit: Commit,
        acked: [u64; MAX_ACTORS],
        samples: u64,
    ) -> Result<Self, LogError> {
        Ok(Self {
            log: Log::create(dir, log_id, lsn, commit)?,
            log_id,
            marks: VecDeque::new(),
            acked,
            marked: lsn,
            rolled_at: lsn,
            samples,
            bytes: 0,
            syncs: 0,
        })
    }

    /// The log's id.
    pub fn log_id(&self) -> u64 {
        self.log_id
    }

    /// Appends one sample of the steps service as it came (its header step and payload).
    pub fn steps(&mut self, header: &Step, payload: &[u8]) {
        self.log
            .append_parts(Kind::Steps, &[bytemuck::bytes_of(header), payload]);
        self.bytes += (size_of::<Step>() + payload.len()) as u64;
    }

    /// Appends another record (the queue table's hand-outs and stale drops).
    pub fn record(&mut self, kind: Kind, payload: &[u8]) {
        self.log.append(kind, payload);
    }

    /// Marks the end of a pass: once the log is durable to here, `next_seq` is
    /// acknowledged; the rate limiter's `samples` go into the log when they moved.
    pub fn mark(&mut self, next_seq: &[u64; MAX_ACTORS], samples: u64) {
        if self.log.next_lsn() == self.marked {
            // Nothing taken in since the last mark.
            return;
        }
        if samples != self.samples {
            self.log.append(Kind::Counts, &samples.to_le_bytes());
            self.samples = samples;
        }
        self.marked = self.log.next_lsn();
        self.marks.push_back((self.marked, *next_seq));
    }

    /// Takes the writer's news and hands it the next group when due: whether the
    /// acknowledgements moved, and what to report.
    pub fn pump(&mut self) -> (bool, Vec<News>) {
        let before = self.log.durable_lsn();
        let said = self.log.pump(false);
        let durable = self.log.durable_lsn();
        if durable > before {
            self.syncs += 1;
        }
        let mut moved = false;
        while let Some(&(lsn, next_seq)) = self.marks.front() {
            if lsn > durable {
                break;
            }
            self.acked = next_seq;
            self.marks.pop_front();
            moved = true;
        }
        let news = said
            .into_iter()
            .filter_map(|e| match e {
                Event::Failing { error } => Some(News::Failing(error)),
                Event::Recovered { after_s } => Some(News::Recovered(after_s)),
                Event::Segment { error } => Some(News::Segment(error)),
                Event::Durable { .. } => None,
            })
            .collect();
        (moved, news)
    }

    /// The acknowledgements: every step before these counters is durable.
    pub fn acked(&self) -> [u64; MAX_ACTORS] {
        self.acked
    }

    /// Starts a new segment for a snapshot taken now: the position it covers up to.
    pub fn roll(&mut self) -> u64 {
        self.rolled_at = self.log.roll();
        self.rolled_at
    }

    /// Bytes appended since the last roll (the last snapshot's start).
    pub fn since_roll(&self) -> u64 {
        self.log.next_lsn() - self.rolled_at
    }

    /// Deletes the segments a durable snapshot covering up to `lsn` made needless.
    pub fn forget_below(&mut self, lsn: u64) {
        self.log.forget_below(lsn);
    }

    /// Waits (up to 10 s) for everything appended to be durable: at the stop, so that the
    /// last acknowledgements go out.
    pub fn sync(&mut self) -> bool {
        let synced = self.log.sync(std::time::Duration::from_secs(10));
        let _ = self.pump();
        synced
    }
}

/// A fresh log id: no two runs' (or one run's two logs') segments mix.
pub fn new_log_id() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    // SplitMix64's finaliser over the time and the pid: distinct ids, never 0.
    let mut z = t ^ (u64::from(std::process::id()) << 32);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    (z ^ (z >> 31)).max(1)
}

/// The log read back for a restore, its torn tail cut and its covered segments deleted,
/// every segment synced (what the dead process wrote may not have been): the records to
/// apply, and what to say about it.
pub fn recover(
    dir: &Path,
    log_id: u64,
    from_lsn: u64,
) -> Result<(Replayed, Vec<String>), LogError> {
    let t0 = Instant::now();
    let replayed = crate::log::read(dir, log_id, from_lsn)?;
    let mut said = Vec::new();
    if let Some(torn) = &replayed.torn {
        crate::log::cut(torn)?;
        said.push(format!(
            "{}: a torn last record at offset {} ({} bytes, never acknowledged) was cut",
            torn.path.display(),
            torn.offset,
            torn.bytes
        ));
    }
    for path in &replayed.covered {
        // A crash after a snapshot, before its segments were deleted.
        if let Err(e) = std::fs::remove_file(path) {
            said.push(format!("{}: cannot delete ({e})", path.display()));
        }
    }
    for (_, path) in &replayed.segments {
        sync_file(path)?;
    }
    said.push(format!(
        "{} records of the log read in {:.2} s from position {from_lsn} ({} segments)",
        replayed.records.len(),
        t0.elapsed().as_secs_f64(),
        replayed.segments.len()
    ));
    Ok((replayed, said))
}

fn sync_file(path: &PathBuf) -> Result<(), LogError> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(|e| LogError::Io {
            path: path.clone(),
            reason: e.to_string(),
        })
}

/// The header step and payload of a logged sample of the steps service.
pub fn sample_of(payload: &[u8]) -> Option<(Step, &[u8])> {
    let n = size_of::<Step>();
    (payload.len() >= n).then(|| (bytemuck::pod_read_unaligned(&payload[..n]), &payload[n..]))
}

/// The rate limiter's samples in a [`Kind::Counts`] record.
pub fn samples_of(payload: &[u8]) -> Option<u64> {
    Some(u64::from_le_bytes(payload.try_into().ok()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acknowledgements_move_only_once_the_log_is_durable_past_them() {
        let dir = std::env::temp_dir().join(format!("armrl-durable-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let commit = Commit {
            interval: std::time::Duration::from_millis(1),
            bytes: 1 << 20,
        };
        let mut d = Durable::open(&dir, 9, 0, commit, [0; MAX_ACTORS], 0).unwrap();
        let mut s = Step::zeroed();
        let mut next = [0u64; MAX_ACTORS];
        for i in 0..5u32 {
            s.seq = i;
            d.steps(&s, &[]);
            next[0] = u64::from(i) + 1;
            d.mark(&next, 0);
            // Nothing is acknowledged before the writer said so.
            assert!(d.acked()[0] <= u64::from(i));
        }
        let t0 = Instant::now();
        while d.acked()[0] < 5 && t0.elapsed().as_secs() < 10 {
            let _ = d.pump();
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert_eq!(d.acked()[0], 5);
        drop(d);
        // What was acknowledged reads back, in order.
        let (back, _) = recover(&dir, 9, 0).unwrap();
        let seqs: Vec<u32> = back
            .records
            .iter()
            .filter(|r| r.kind == Kind::Steps)
            .map(|r| sample_of(&r.payload).unwrap().0.seq)
            .collect();
        assert_eq!(seqs, [0, 1, 2, 3, 4]);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
