//! TensorBoard event files, written as TensorBoard's own reader expects them: a file
//! `events.out.tfevents.<unix seconds>.<host>.<pid>` of records, each its length (u64,
//! little endian), the masked CRC-32C of those 8 bytes, the data, and the data's masked
//! CRC-32C; the data an `Event` protobuf (`tensorflow/core/util/event.proto`): wall time,
//! step, and a `Summary` of tagged scalars. The first record names the format
//! (`brain.Event:2`). Scalars only: that is all a run's curves need.
//!
//! The crates named `tensorboard-rs` last changed in 2022 and pull in a protobuf toolchain
//! for three message types; the format is small enough to write here, and a test reads it
//! back with TensorBoard's own `EventAccumulator` (python/tests).
//!
//! Each session of a run writes its own file in the run's `tb/` directory: TensorBoard reads
//! every file there as one run. A resumed run ([`EventWriter::append`]) first reads what the
//! earlier sessions wrote, cuts a record a crash tore, and writes no tag at a step it
//! already has: a learner resumed from a checkpoint repeats the updates after it, and those
//! steps stay as the first session wrote them, so every curve has one value per step.

use anyhow::{Context, Result};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// An event file being written; buffered, put on disk by [`Self::flush`].
pub struct EventWriter {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    /// Per tag, the newest step written (by this session or, resumed, by earlier ones):
    /// nothing at or before it is written again, so each curve's steps only go forward.
    written: HashMap<String, i64>,
}

/// TensorBoard's CRC mask (`tensorflow/core/lib/hash/crc32c.h`).
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited protobuf field `number` holding `body`.
fn field_bytes(out: &mut Vec<u8>, number: u32, body: &[u8]) {
    varint(out, u64::from(number << 3 | 2));
    varint(out, body.len() as u64);
    out.extend_from_slice(body);
}

/// An `Event` (wall time `wall_s`, `step`) with either the file version or a summary of
/// `scalars` (tag, value).
fn event(wall_s: f64, step: i64, file_version: Option<&str>, scalars: &[(&str, f32)]) -> Vec<u8> {
    let mut e = Vec::new();
    // double wall_time = 1;
    e.push(1 << 3 | 1);
    e.extend_from_slice(&wall_s.to_le_bytes());
    // int64 step = 2;
    varint(&mut e, 2 << 3);
    varint(&mut e, step as u64);
    if let Some(v) = file_version {
        // string file_version = 3;
        field_bytes(&mut e, 3, v.as_bytes());
    } else {
        // Summary summary = 5; Summary { repeated Value value = 1; }
        // Value { string tag = 1; float simple_value = 2; }
        let mut summary = Vec::new();
        for (tag, value) in scalars {
            let mut v = Vec::new();
            field_bytes(&mut v, 1, tag.as_bytes());
            v.push(2 << 3 | 5);
            v.extend_from_slice(&value.to_le_bytes());
            field_bytes(&mut summary, 1, &v);
        }
        field_bytes(&mut e, 5, &summary);
    }
    e
}

fn unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The records of an event file as their data, checking both CRCs; stops at the first that
/// is torn or damaged, and gives the offset where the whole ones end.
pub fn read_records(bytes: &[u8]) -> (Vec<&[u8]>, usize) {
    let mut at = 0;
    let mut out = Vec::new();
    while let Some(len) = bytes.get(at..at + 8) {
        let Some(crc) = bytes.get(at + 8..at + 12) else {
            break;
        };
        if u32::from_le_bytes(crc.try_into().unwrap_or_default()) != masked_crc(len) {
            break;
        }
        let n = u64::from_le_bytes(len.try_into().unwrap_or_default()) as usize;
        let (Some(data), Some(crc)) = (
            bytes.get(at + 12..at + 12 + n),
            bytes.get(at + 12 + n..at + 16 + n),
        ) else {
            break;
        };
        if u32::from_le_bytes(crc.try_into().unwrap_or_default()) != masked_crc(data) {
            break;
        }
        out.push(data);
        at += 16 + n;
    }
    (out, at)
}

fn read_varint(b: &[u8], at: &mut usize) -> Option<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let byte = *b.get(*at)?;
        *at += 1;
        v |= u64::from(byte & 0x7f) << shift;
        if byte < 0x80 {
            return Some(v);
        }
    }
    None
}

/// The fields of a protobuf message `b` as (number, wire type, varint or the bytes).
fn fields(b: &[u8]) -> Vec<(u32, u8, u64, &[u8])> {
    let mut at = 0;
    let mut out = Vec::new();
    while at < b.len() {
        let Some(key) = read_varint(b, &mut at) else {
            break;
        };
        let (number, wire) = ((key >> 3) as u32, (key & 7) as u8);
        let (v, body) = match wire {
            0 => match read_varint(b, &mut at) {
                Some(v) => (v, &b[..0]),
                None => break,
            },
            1 | 5 => {
                let n = if wire == 1 { 8 } else { 4 };
                let Some(body) = b.get(at..at + n) else {
                    break;
                };
                at += n;
                (0, body)
            }
            2 => {
                let Some(n) = read_varint(b, &mut at) else {
                    break;
                };
                let Some(body) = b.get(at..at + n as usize) else {
                    break;
                };
                at += n as usize;
                (0, body)
            }
            _ => break,
        };
        out.push((number, wire, v, body));
    }
    out
}

/// An event's step and its scalars' tags and values.
pub fn event_scalars(event: &[u8]) -> (i64, Vec<(String, f32)>) {
    let mut step = 0;
    let mut scalars = Vec::new();
    for (number, _, v, body) in fields(event) {
        match number {
            2 => step = v as i64,
            5 => {
                for (n, _, _, value) in fields(body) {
                    if n != 1 {
                        continue;
                    }
                    let (mut tag, mut x) = (None, None);
                    for (n, wire, _, b) in fields(value) {
                        match (n, wire) {
                            (1, 2) => tag = Some(String::from_utf8_lossy(b).into_owned()),
                            (2, 5) => x = b.try_into().ok().map(f32::from_le_bytes),
                            _ => {}
                        }
                    }
                    if let (Some(t), Some(x)) = (tag, x) {
                        scalars.push((t, x));
                    }
                }
            }
            _ => {}
        }
    }
    (step, scalars)
}

/// Per tag, the newest step the event files in `dir` hold; a file's torn last record (a
/// crash) is cut, and said.
fn newest_steps(dir: &Path) -> Result<HashMap<String, i64>> {
    let mut newest = HashMap::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(newest);
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if !path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with("events.out.tfevents."))
        {
            continue;
        }
        let bytes =
            std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let (records, whole) = read_records(&bytes);
        for r in records {
            let (step, scalars) = event_scalars(r);
            for (tag, _) in scalars {
                let s = newest.entry(tag).or_insert(step);
                *s = (*s).max(step);
            }
        }
        if whole < bytes.len() {
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(&path)
                .and_then(|f| f.set_len(whole as u64).map(|()| f))
                .and_then(|f| f.sync_all());
            match f {
                Ok(()) => armrl_proto::log_line!(
                    "armrl: {}: a torn last record at offset {whole} ({} bytes, cut by a crash) was removed",
                    path.display(),
                    bytes.len() - whole
                ),
                Err(e) => armrl_proto::log_line!(
                    "armrl: {}: torn at offset {whole}, left as it is: {e}",
                    path.display()
                ),
            }
        }
    }
    Ok(newest)
}

impl EventWriter {
    /// A new event file of a resumed run in `dir`: what earlier sessions wrote there stays,
    /// and no tag is written again at a step they hold (see the module's text).
    pub fn append(dir: &Path) -> Result<Self> {
        let written = newest_steps(dir)?;
        let mut w = Self::create(dir)?;
        w.written = written;
        Ok(w)
    }

    /// A new event file in `dir` (made if missing), its first record the file version.
    pub fn create(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_owned())
            .unwrap_or_else(|_| "localhost".into());
        let now = unix_s();
        let name = format!(
            "events.out.tfevents.{}.{host}.{}",
            now as u64,
            std::process::id()
        );
        // Never over an earlier file (TensorBoard reads any name holding "tfevents").
        let mut path = dir.join(&name);
        let mut n = 0;
        let file = loop {
            match std::fs::File::create_new(&path) {
                Ok(f) => break f,
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 1000 => {
                    n += 1;
                    path = dir.join(format!("{name}.{n}"));
                }
                Err(e) => {
                    return Err(e).with_context(|| format!("cannot create {}", path.display()));
                }
            }
        };
        let mut w = Self {
            path,
            out: std::io::BufWriter::new(file),
            written: HashMap::new(),
        };
        w.record(&event(now, 0, Some("brain.Event:2"), &[]))?;
        Ok(w)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn record(&mut self, data: &[u8]) -> Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        let mut r = Vec::with_capacity(data.len() + 16);
        r.extend_from_slice(&len);
        r.extend_from_slice(&masked_crc(&len).to_le_bytes());
        r.extend_from_slice(data);
        r.extend_from_slice(&masked_crc(data).to_le_bytes());
        self.out
            .write_all(&r)
            .with_context(|| format!("cannot write {}", self.path.display()))
    }

    /// Scalars `(tag, value)` at `step`, stamped with the wall clock now; a tag already
    /// written at `step` or later is left out (the first value at a step stays).
    pub fn scalars(&mut self, step: u64, scalars: &[(&str, f32)]) -> Result<()> {
        let step = step as i64;
        let mut new = Vec::with_capacity(scalars.len());
        for &(tag, value) in scalars {
            match self.written.get_mut(tag) {
                Some(newest) if step <= *newest => continue,
                Some(newest) => *newest = step,
                None => {
                    self.written.insert(tag.to_owned(), step);
                }
            }
            new.push((tag, value));
        }
        if new.is_empty() {
            return Ok(());
        }
        self.record(&event(unix_s(), step, None, &new))
    }

    /// Puts what is buffered into the file.
    pub fn flush(&mut self) -> Result<()> {
        self.out
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_carry_their_lengths_and_crcs_and_events_their_fields() {
        // TensorFlow's own masked CRC of an empty string and of "a".
        assert_eq!(masked_crc(b""), 0xa282_ead8);
        let dir = std::env::temp_dir().join(format!("armrl-tb-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalars(300, &[("episode/return", -1.5)]).unwrap();
        w.flush().unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        let (r, whole) = read_records(&bytes);
        assert_eq!((r.len(), whole), (2, bytes.len()));
        assert!(r[0].windows(13).any(|w| w == b"brain.Event:2"));
        let e = &r[1];
        // wall_time (field 1, 64-bit), step 300 (field 2, varint 0xac 0x02), the summary.
        assert_eq!(e[0], 0x09);
        assert_eq!(&e[9..12], &[0x10, 0xac, 0x02]);
        assert!(e.windows(14).any(|w| w == b"episode/return"));
        assert!(e.windows(4).any(|w| w == (-1.5f32).to_le_bytes()));
        assert_eq!(
            event_scalars(e),
            (300, vec![("episode/return".into(), -1.5)])
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_resumed_run_cuts_a_torn_record_and_writes_no_step_twice() {
        let dir = std::env::temp_dir().join(format!("armrl-tb-resume-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalars(10, &[("a", 1.0), ("b", 2.0)]).unwrap();
        w.scalars(20, &[("a", 3.0)]).unwrap();
        w.flush().unwrap();
        let first = w.path().to_path_buf();
        drop(w);
        // A crash tore the file's last record.
        let whole = std::fs::read(&first).unwrap().len();
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&first)
            .unwrap();
        f.write_all(&[7; 11]).unwrap();
        drop(f);
        let mut w = EventWriter::append(&dir).unwrap();
        assert_eq!(std::fs::read(&first).unwrap().len(), whole);
        // `a` is at step 20 already, `b` at 10: only b@20, a@30 and b@30 are new.
        w.scalars(20, &[("a", 9.0), ("b", 4.0)]).unwrap();
        w.scalars(30, &[("a", 5.0), ("b", 6.0)]).unwrap();
        w.flush().unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        let (r, _) = read_records(&bytes);
        let events: Vec<_> = r[1..].iter().map(|e| event_scalars(e)).collect();
        assert_eq!(
            events,
            vec![
                (20, vec![("b".into(), 4.0)]),
                (30, vec![("a".into(), 5.0), ("b".into(), 6.0)])
            ]
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
