//! Replay snapshots: the ring with its transition index, the rate limiter's counts and
//! each actor's step accounting, in one file written atomically (a temporary file, then a
//! rename), so a replay process that dies is restarted from the newest snapshot and a
//! stopped run resumes from the one written at its stop.
//!
//! Steps inserted after the newest snapshot are in replay's write-ahead log ([`crate::log`]),
//! which the snapshot names (its id and the position it covers up to): a restarted replay
//! reads the snapshot, then the log from that position. Without the log (`durability:
//! none`) steps inserted after the snapshot are lost with the process that held them, and
//! the actors' step counters ([`armrl_proto::Step::seq`]) let the restarted replay count them
//! (`lost_total`).

use crate::buffer::StepRing;
use crate::codec::{get_u64, put_u64};
use crate::queue::FragmentQueue;
use armrl_proto::{MAX_ACTORS, PROTOCOL_VERSION};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

const MAGIC: &[u8; 8] = b"ARMRLRPL";
/// Layout of the file; bump on any change. Every number is little-endian ([`crate::codec`]).
const FORMAT: u32 = 5;

/// Replay's counts, beside the ring.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Counts {
    /// Steps inserted (the rate limiter's).
    pub inserts: u64,
    /// Transitions sampled (the rate limiter's).
    pub samples: u64,
    /// Steps refused.
    pub rejected: u64,
    /// Steps lost (gaps in the actors' counters).
    pub lost: u64,
    /// Steps refused as repeats of one already accounted for.
    pub duplicates: u64,
    /// Steps received per actor id.
    pub per_actor: [u64; MAX_ACTORS],
    /// The step counter expected next per actor id.
    pub next_seq: [u64; MAX_ACTORS],
    /// Steps lost per actor id.
    pub lost_per_actor: [u64; MAX_ACTORS],
    /// The id of the write-ahead log that goes on from this snapshot (0: none).
    pub log_id: u64,
    /// The log's position the snapshot covers: its records before it are in the snapshot.
    pub log_lsn: u64,
}

impl Default for Counts {
    fn default() -> Self {
        Self {
            inserts: 0,
            samples: 0,
            rejected: 0,
            lost: 0,
            duplicates: 0,
            per_actor: [0; MAX_ACTORS],
            next_seq: [0; MAX_ACTORS],
            lost_per_actor: [0; MAX_ACTORS],
            log_id: 0,
            log_lsn: 0,
        }
    }
}

/// Writes `ring`, PPO's `queue` (if the run has one) and `counts` to `path` atomically.
pub fn write(
    path: &Path,
    ring: &StepRing,
    queue: Option<&FragmentQueue>,
    counts: &Counts,
) -> Result<(), String> {
    let err = |e: std::io::Error| format!("cannot write replay snapshot {}: {e}", path.display());
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(err)?;
    }
    let tmp = path.with_extension("tmp");
    let written = write_to(&tmp, ring, queue, counts)
        .and_then(|()| std::fs::rename(&tmp, path))
        .and_then(|()| sync_parent(path))
        .map_err(err);
    if written.is_err() {
        // A full disk: nothing half-written stays behind, the previous snapshot is intact.
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Syncs the directory of `path`, so that a rename into it survives a crash of the host.
fn sync_parent(path: &Path) -> std::io::Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    std::fs::File::open(dir.unwrap_or(Path::new(".")))?.sync_all()
}

fn write_to(
    tmp: &Path,
    ring: &StepRing,
    queue: Option<&FragmentQueue>,
    counts: &Counts,
) -> std::io::Result<()> {
    let mut w = BufWriter::with_capacity(1 << 20, std::fs::File::create(tmp)?);
    w.write_all(MAGIC)?;
    w.write_all(&FORMAT.to_le_bytes())?;
    w.write_all(&PROTOCOL_VERSION.to_le_bytes())?;
    for v in [
        counts.inserts,
        counts.samples,
        counts.rejected,
        counts.lost,
        counts.duplicates,
        counts.log_id,
        counts.log_lsn,
    ] {
        put_u64(&mut w, v)?;
    }
    for v in counts
        .per_actor
        .iter()
        .chain(&counts.next_seq)
        .chain(&counts.lost_per_actor)
    {
        put_u64(&mut w, *v)?;
    }
    ring.write_to(&mut w)?;
    put_u64(&mut w, u64::from(queue.is_some()))?;
    if let Some(q) = queue {
        q.write_to(&mut w)?;
    }
    w.write_all(MAGIC)?;
    // On the disk before the rename makes it the snapshot.
    w.into_inner().map_err(|e| e.into_error())?.sync_all()
}

/// Reads a snapshot for a ring of the given shape, and into `queue` (empty, of the run's
/// shape) the queue table it holds: a snapshot with a queue for a run without one, or the
/// other way round, is refused.
pub fn read(
    path: &Path,
    capacity: usize,
    obs_dim: usize,
    action_dim: usize,
    frame_bytes: usize,
    queue: Option<&mut FragmentQueue>,
) -> Result<(StepRing, Counts), String> {
    let bad = |why: String| format!("replay snapshot {}: {why}", path.display());
    let io = |e: std::io::Error| bad(format!("truncated or unreadable ({e})"));
    let mut r = BufReader::with_capacity(
        1 << 20,
        std::fs::File::open(path).map_err(|e| bad(format!("cannot open ({e})")))?,
    );
    let mut magic = [0; 8];
    r.read_exact(&mut magic).map_err(io)?;
    if &magic != MAGIC {
        return Err(bad("not a replay snapshot".into()));
    }
    let mut b = [0; 4];
    r.read_exact(&mut b).map_err(io)?;
    let format = u32::from_le_bytes(b);
    r.read_exact(&mut b).map_err(io)?;
    let protocol = u32::from_le_bytes(b);
    if format != FORMAT || protocol != PROTOCOL_VERSION {
        return Err(bad(format!(
            "format {format} of protocol v{protocol}; this build reads format {FORMAT} of v{PROTOCOL_VERSION}"
        )));
    }
    let mut counts = Counts::default();
    for v in [
        &mut counts.inserts,
        &mut counts.samples,
        &mut counts.rejected,
        &mut counts.lost,
        &mut counts.duplicates,
        &mut counts.log_id,
        &mut counts.log_lsn,
    ] {
        *v = get_u64(&mut r).map_err(io)?;
    }
    for v in counts
        .per_actor
        .iter_mut()
        .chain(counts.next_seq.iter_mut())
        .chain(counts.lost_per_actor.iter_mut())
    {
        *v = get_u64(&mut r).map_err(io)?;
    }
    let ring =
        StepRing::read_from(&mut r, capacity, obs_dim, action_dim, frame_bytes).map_err(bad)?;
    let has_queue = get_u64(&mut r).map_err(io)? != 0;
    match queue {
        Some(q) if has_queue => q.read_from(&mut r).map_err(bad)?,
        None if !has_queue => {}
        Some(_) => {
            return Err(bad(
                "it has no queue table, and this run (PPO) needs one".into()
            ));
        }
        None => {
            return Err(bad(
                "it holds a queue table (PPO's), and this run has none".into()
            ));
        }
    }
    r.read_exact(&mut magic).map_err(io)?;
    if &magic != MAGIC {
        return Err(bad("the end marker is missing".into()));
    }
    Ok((ring, counts))
}

#[cfg(test)]
mod tests {
    use super::*;
    use armrl_proto::{Step, step_flags};

    fn step(actor: u32, episode: u64, t: u32, x: f32) -> Step {
        let mut s = Step::zeroed();
        s.actor_id = actor;
        s.episode_id = episode;
        s.t = t;
        s.flags = if t == 0 { step_flags::FIRST } else { 0 };
        s.obs_dim = 2;
        s.action_dim = 1;
        s.observation[..2].copy_from_slice(&[x, -x]);
        s.action[0] = x / 10.0;
        s.reward = x;
        s.discount = 1.0;
        s
    }

    #[test]
    fn a_snapshot_reads_back_the_same_ring_and_counts_and_refuses_damage() {
        let dir = std::env::temp_dir().join(format!("armrl-snapshot-{}", std::process::id()));
        let path = dir.join("snapshot.bin");
        // A ring that has wrapped, with two actors' episodes interleaved.
        let mut ring = StepRing::with_frames(8, 2, 1, 3);
        for i in 0..11u32 {
            let s = step(i % 2, 0, i / 2, i as f32);
            ring.insert_with_frame(&s, &[i as u8; 3]).unwrap();
        }
        let mut counts = Counts {
            inserts: 11,
            samples: 40,
            lost: 2,
            log_id: 0xfeed,
            log_lsn: 1234,
            ..Default::default()
        };
        counts.next_seq[1] = 6;
        counts.lost_per_actor[1] = 2;
        write(&path, &ring, None, &counts).unwrap();
        let (back, c) = read(&path, 8, 2, 1, 3, None).unwrap();
        assert_eq!(c, counts);
        let mut a = Vec::new();
        let mut b = Vec::new();
        ring.write_to(&mut a).unwrap();
        back.write_to(&mut b).unwrap();
        assert_eq!(a, b);
        assert_eq!(back.num_transitions(), ring.num_transitions());
        // The observation statistics count the 3 evicted steps too.
        assert_eq!(back.inserted(), ring.inserted());
        assert_eq!(back.inserted().count(), 11);

        // A ring not yet full writes only its steps, and reads back the same.
        let mut part = StepRing::with_frames(1000, 2, 1, 3);
        for i in 0..5u32 {
            part.insert_with_frame(&step(0, 0, i, i as f32), &[i as u8; 3])
                .unwrap();
        }
        let part_path = dir.join("part.bin");
        write(&part_path, &part, None, &Counts::default()).unwrap();
        assert!(std::fs::metadata(&part_path).unwrap().len() < 4096);
        let (back, _) = read(&part_path, 1000, 2, 1, 3, None).unwrap();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        part.write_to(&mut a).unwrap();
        back.write_to(&mut b).unwrap();
        assert_eq!(a, b);
        assert_eq!(back.num_transitions(), 4);

        // Another shape, a truncated file and a foreign file are refused with the path.
        let err = read(&path, 16, 2, 1, 3, None).err().unwrap();
        assert!(err.contains("snapshot.bin") && err.contains("16"), "{err}");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 20]).unwrap();
        let err = read(&path, 8, 2, 1, 3, None).err().unwrap();
        assert!(err.contains("truncated"), "{err}");
        std::fs::write(&path, b"hello").unwrap();
        assert!(read(&path, 8, 2, 1, 3, None).is_err());
        std::fs::write(&path, [MAGIC.as_slice(), &[0; 64]].concat()).unwrap();
        let err = read(&path, 8, 2, 1, 3, None).err().unwrap();
        assert!(err.contains("format 0"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
