//! A recording torn by a crash made whole again.
//!
//! The recorder's chunks reach the disk every few seconds, so a recorder killed with its
//! host (or `SIGKILL`ed) leaves a segment that reads up to its last whole chunk but has no
//! index, no footer and perhaps half a chunk at its end: Foxglove then opens it only
//! slowly, with a warning, or not at all. [`recover`] rewrites such a segment as a whole
//! file — every message up to its last whole chunk, re-indexed — beside it, synced, then
//! renamed over it; what the crash tore is named in what it returns.

use ::mcap::read::{MessageStream, Options};
use ::mcap::{Compression, WriteOptions};
use anyhow::{Context as _, Result};
use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom};
use std::path::Path;

/// MCAP's magic, at both ends of a whole file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// What [`recover`] made of a torn recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovered {
    /// Messages kept (every one in a whole chunk).
    pub messages: u64,
    /// The torn file's size, bytes.
    pub torn_bytes: u64,
    /// Why reading stopped: the torn end, as the reader saw it.
    pub stopped_at: String,
}

/// Whether the recording at `path` ends as a whole MCAP file does (its magic after the
/// footer): a file a crash cut short does not.
pub fn is_whole(path: &Path) -> std::io::Result<bool> {
    let mut f = File::open(path)?;
    let len = f.metadata()?.len();
    if len < 2 * MAGIC.len() as u64 {
        return Ok(false);
    }
    f.seek(SeekFrom::End(-(MAGIC.len() as i64)))?;
    let mut end = [0u8; 8];
    f.read_exact(&mut end)?;
    Ok(end == MAGIC)
}

/// Rewrites the torn recording at `path` (see the module's documentation) with the
/// recorder's chunking and compression. The file is read whole into memory.
pub fn recover(path: &Path) -> Result<Recovered> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if !bytes.starts_with(MAGIC) {
        anyhow::bail!(
            "{} is not an MCAP file (no magic at its start)",
            path.display()
        );
    }
    let tmp = path.with_extension("mcap.recovering");
    let out = File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let mut writer = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .compression_level(1)
        .chunk_size(Some(1 << 20))
        .compression_threads(0)
        .create(BufWriter::new(out))
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    let mut messages = 0;
    let mut stopped_at = "its end".to_string();
    let stream = MessageStream::new_with_options(&bytes, Options::IgnoreEndMagic.into())
        .with_context(|| format!("cannot read {}", path.display()))?;
    for message in stream {
        match message {
            Ok(m) => {
                writer
                    .write(&m)
                    .with_context(|| format!("cannot write {}", tmp.display()))?;
                messages += 1;
            }
            Err(e) => {
                stopped_at = e.to_string();
                break;
            }
        }
    }
    writer
        .finish()
        .with_context(|| format!("cannot finish {}", tmp.display()))?;
    let file = writer
        .into_inner()
        .into_inner()
        .map_err(|e| e.into_error())
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    file.sync_all()
        .with_context(|| format!("cannot sync {}", tmp.display()))?;
    drop(file);
    std::fs::rename(&tmp, path)
        .with_context(|| format!("cannot rename {} over {}", tmp.display(), path.display()))?;
    if let Some(dir) = path.parent().and_then(|d| File::open(d).ok()) {
        let _ = dir.sync_all();
    }
    Ok(Recovered {
        messages,
        torn_bytes: bytes.len() as u64,
        stopped_at,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::borrow::Cow;
    use std::collections::BTreeMap;
    use std::sync::Arc;

    fn channel() -> Arc<::mcap::Channel<'static>> {
        Arc::new(::mcap::Channel {
            id: 1,
            topic: "/step".into(),
            schema: Some(Arc::new(::mcap::Schema {
                id: 1,
                name: "step".into(),
                encoding: "jsonschema".into(),
                data: Cow::Owned(b"{}".to_vec()),
            })),
            message_encoding: "json".into(),
            metadata: BTreeMap::new(),
        })
    }

    #[test]
    fn a_recording_cut_short_keeps_its_whole_chunks_and_reads_back_indexed() {
        let dir = std::env::temp_dir().join(format!("armrl-recover-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        // Chunks of ~1 KiB: 200 messages of 100 bytes in many chunks.
        let mut w = WriteOptions::new()
            .compression(None)
            .chunk_size(Some(1024))
            .create(BufWriter::new(File::create(&path).unwrap()))
            .unwrap();
        let ch = channel();
        for i in 0..200u64 {
            w.write(&::mcap::Message {
                channel: ch.clone(),
                sequence: i as u32,
                log_time: i,
                publish_time: i,
                data: Cow::Owned(vec![b'x'; 100]),
            })
            .unwrap();
        }
        w.finish().unwrap();
        drop(w);
        assert!(is_whole(&path).unwrap());
        // A crash: the summary, the footer and half a chunk gone.
        let whole = std::fs::read(&path).unwrap();
        let summary = ::mcap::read::footer(&whole).unwrap().summary_start as usize;
        std::fs::write(&path, &whole[..summary - 700]).unwrap();
        assert!(!is_whole(&path).unwrap());

        let r = recover(&path).unwrap();
        assert!(is_whole(&path).unwrap());
        assert!(r.messages > 100 && r.messages < 200, "{r:?}");
        // The rewritten file has its index and every message kept, in order.
        let back = std::fs::read(&path).unwrap();
        let s = ::mcap::Summary::read(&back).unwrap().expect("a summary");
        assert_eq!(s.stats.unwrap().message_count, r.messages);
        let times: Vec<u64> = MessageStream::new(&back)
            .unwrap()
            .map(|m| m.unwrap().log_time)
            .collect();
        assert_eq!(times, (0..r.messages).collect::<Vec<_>>());
        std::fs::remove_dir_all(dir).unwrap();
    }
}
