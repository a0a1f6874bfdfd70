//! What crosses the link, as bytes: steps travel in batches (one Zenoh message carries
//! many steps of one actor, in sequence), each batch headed by the protocol version, so a
//! host of another version is refused at its first message rather than misread. Keys are
//! the iceoryx2 service names (`armrl/<run-id>/<topic>`, [`armrl_proto::service_name`]), so
//! two runs on one Zenoh network never meet.

use armrl_proto::PROTOCOL_VERSION;

/// A batch of consecutive steps of one actor: `steps[i]` has sequence number
/// `first_seq + i`. Each step is its bytes as the actor published them (a `Step`, and the
/// frames that follow it, if any).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepBatch {
    /// The actor.
    pub actor_id: u32,
    /// The first step's sequence number.
    pub first_seq: u64,
    /// Steps just before the first that the sending host never had (its actor dropped
    /// them, or it dropped them from its full store): replay counts them lost, and a batch
    /// that starts past what replay has is taken when its lead covers the gap.
    pub lead: u32,
    /// The steps, in sequence.
    pub steps: Vec<Vec<u8>>,
}

/// A message that cannot be read.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// It was sent by a host of another protocol version.
    #[error(
        "a message of armrl protocol v{theirs} arrived; this host speaks v{ours}: install one armrl version on every host"
    )]
    OtherVersion {
        /// The sender's.
        theirs: u32,
        /// Ours.
        ours: u32,
    },
    /// It is cut short or its lengths do not add up.
    #[error("a malformed steps message ({0})")]
    Malformed(&'static str),
    /// It is larger than any message of steps an actor host makes.
    #[error(
        "an oversized steps message ({bytes} bytes; an actor host's batches are at most {max})"
    )]
    Oversized {
        /// Its bytes.
        bytes: usize,
        /// The most an actor host sends in one.
        max: usize,
    },
}

/// Header: version u32, actor u32, first seq u64, count u32, lead u32 (little endian).
const HEADER: usize = 24;

impl StepBatch {
    /// The batch as one message.
    pub fn encode(&self) -> Vec<u8> {
        let steps: Vec<&[u8]> = self.steps.iter().map(Vec::as_slice).collect();
        encode_steps(self.actor_id, self.first_seq, self.lead, &steps)
    }

    /// Reads a message made by [`Self::encode`].
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let v = StepsView::parse(bytes)?;
        Ok(Self {
            actor_id: v.actor_id,
            first_seq: v.first_seq,
            lead: v.lead,
            steps: v.steps.iter().map(|s| s.to_vec()).collect(),
        })
    }
}

/// One message of consecutive steps of `actor_id` from `first_seq` (`lead` steps before it
/// never sent: see [`StepBatch::lead`]), written straight from the steps' bytes.
pub fn encode_steps(actor_id: u32, first_seq: u64, lead: u32, steps: &[&[u8]]) -> Vec<u8> {
    let body: usize = steps.iter().map(|s| 4 + s.len()).sum();
    let mut out = Vec::with_capacity(HEADER + body);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&actor_id.to_le_bytes());
    out.extend_from_slice(&first_seq.to_le_bytes());
    out.extend_from_slice(&(steps.len() as u32).to_le_bytes());
    out.extend_from_slice(&lead.to_le_bytes());
    for s in steps {
        out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        out.extend_from_slice(s);
    }
    out
}

/// The actor a message of steps says it is of, read from its header without trusting the
/// rest (`None` if it is too short to say): whose host sent a malformed one.
pub fn claimed_actor(bytes: &[u8]) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(4..8)?.try_into().ok()?))
}

/// The largest message of steps an actor host sends: a batch's steps (each with its
/// length) are cut before `batch_bytes`, and a larger step (its camera frame of
/// `frame_bytes`) goes alone.
pub fn max_steps_message(batch_bytes: usize, frame_bytes: usize) -> usize {
    HEADER + batch_bytes.max(4 + size_of::<armrl_proto::Step>() + frame_bytes)
}

/// What the learner host says to its actor hosts on the run's control key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Control {
    /// Every host: stop your actors, send what you kept, say goodbye.
    Stop,
    /// The host whose liveliness token is `token`: you are disconnected, for `why` (the
    /// learner host refuses whatever comes under your actor ids from now on).
    Expel {
        /// The host's liveliness key.
        token: String,
        /// What it sent.
        why: String,
    },
}

impl Control {
    /// The message, sealed.
    pub fn encode(&self) -> Vec<u8> {
        match self {
            Self::Stop => seal(&[b"stop"]),
            Self::Expel { token, why } => {
                seal(&[b"expel\n", token.as_bytes(), b"\n", why.as_bytes()])
            }
        }
    }

    /// Reads a message made by [`Self::encode`] (`None`: not one).
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        let body = open(bytes).ok()?;
        if body == b"stop" {
            return Some(Self::Stop);
        }
        let text = std::str::from_utf8(body.strip_prefix(b"expel\n")?).ok()?;
        let (token, why) = text.split_once('\n')?;
        Some(Self::Expel {
            token: token.to_owned(),
            why: why.to_owned(),
        })
    }
}

/// A message of steps read in place: the steps are slices of the message.
#[derive(Debug)]
pub struct StepsView<'a> {
    /// The actor.
    pub actor_id: u32,
    /// The first step's sequence number.
    pub first_seq: u64,
    /// [`StepBatch::lead`].
    pub lead: u32,
    /// The steps, in sequence.
    pub steps: Vec<&'a [u8]>,
}

impl<'a> StepsView<'a> {
    /// Reads a message made by [`encode_steps`] (or [`StepBatch::encode`]).
    pub fn parse(bytes: &'a [u8]) -> Result<Self, WireError> {
        let mut at = 0;
        let mut take = |n: usize| -> Result<&'a [u8], WireError> {
            let part = bytes
                .get(at..at + n)
                .ok_or(WireError::Malformed("cut short"))?;
            at += n;
            Ok(part)
        };
        let u32_of = |b: &[u8]| u32::from_le_bytes(b.try_into().expect("4 bytes"));
        let theirs = u32_of(take(4)?);
        if theirs != PROTOCOL_VERSION {
            return Err(WireError::OtherVersion {
                theirs,
                ours: PROTOCOL_VERSION,
            });
        }
        let actor_id = u32_of(take(4)?);
        let first_seq = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
        let count = u32_of(take(4)?) as usize;
        let lead = u32_of(take(4)?);
        // Every step needs at least its length: a count larger than that is a lie.
        if count > bytes.len() / 4 {
            return Err(WireError::Malformed("more steps than bytes"));
        }
        let mut steps = Vec::with_capacity(count);
        for _ in 0..count {
            let len = u32_of(take(4)?) as usize;
            steps.push(take(len)?);
        }
        if at != bytes.len() {
            return Err(WireError::Malformed("bytes after the last step"));
        }
        Ok(Self {
            actor_id,
            first_seq,
            lead,
            steps,
        })
    }
}

/// Bytes of the envelope [`seal`] puts before a message other than steps.
const ENVELOPE: usize = 8;

/// A message other than steps (an episode's statistics, a heartbeat, weights, replay's
/// status, a frame) as it crosses: the protocol version and a reserved word, then the
/// message's bytes.
pub fn seal(parts: &[&[u8]]) -> Vec<u8> {
    let len: usize = parts.iter().map(|p| p.len()).sum();
    let mut out = Vec::with_capacity(ENVELOPE + len);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    for p in parts {
        out.extend_from_slice(p);
    }
    out
}

/// The message inside an envelope made by [`seal`].
pub fn open(bytes: &[u8]) -> Result<&[u8], WireError> {
    let version = bytes
        .get(..4)
        .ok_or(WireError::Malformed("cut short"))?
        .try_into()
        .expect("4 bytes");
    let theirs = u32::from_le_bytes(version);
    if theirs != PROTOCOL_VERSION {
        return Err(WireError::OtherVersion {
            theirs,
            ours: PROTOCOL_VERSION,
        });
    }
    bytes
        .get(ENVELOPE..)
        .ok_or(WireError::Malformed("cut short"))
}

/// A plain-data message (`T` a protocol type) inside an envelope made by [`seal`]; refused
/// unless its length is `T`'s.
pub fn open_pod<T: bytemuck::Pod>(bytes: &[u8]) -> Result<T, WireError> {
    let body = open(bytes)?;
    if body.len() != size_of::<T>() {
        return Err(WireError::Malformed("not the length of its type"));
    }
    Ok(bytemuck::pod_read_unaligned(body))
}

/// A message with a plain-data header (`H` a protocol type) and a payload of bytes after
/// it, inside an envelope made by [`seal`].
pub fn open_headed<H: bytemuck::Pod>(bytes: &[u8]) -> Result<(H, &[u8]), WireError> {
    let body = open(bytes)?;
    if body.len() < size_of::<H>() {
        return Err(WireError::Malformed("shorter than its header"));
    }
    let (head, rest) = body.split_at(size_of::<H>());
    Ok((bytemuck::pod_read_unaligned(head), rest))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelopes_carry_the_version_and_their_type_s_length() {
        let beat = armrl_proto::Heartbeat {
            seq: 7,
            kind: 3,
            id: 2,
            pid: 99,
            write_failures: 0,
        };
        let sealed = seal(&[bytemuck::bytes_of(&beat)]);
        let back: armrl_proto::Heartbeat = open_pod(&sealed).unwrap();
        assert_eq!((back.seq, back.id, back.pid), (7, 2, 99));
        assert_eq!(
            open_pod::<armrl_proto::EpisodeStats>(&sealed).err(),
            Some(WireError::Malformed("not the length of its type"))
        );
        let headed = seal(&[bytemuck::bytes_of(&beat), b"abc"]);
        let (h, rest) = open_headed::<armrl_proto::Heartbeat>(&headed).unwrap();
        assert_eq!((h.seq, rest), (7, &b"abc"[..]));
        let mut other = sealed.clone();
        other[..4].copy_from_slice(&(PROTOCOL_VERSION + 1).to_le_bytes());
        assert!(matches!(open(&other), Err(WireError::OtherVersion { .. })));
        assert_eq!(
            open(&sealed[..3]).err(),
            Some(WireError::Malformed("cut short"))
        );
    }

    #[test]
    fn control_messages_read_back_and_strangers_do_not() {
        for c in [
            Control::Stop,
            Control::Expel {
                token: "armrl/r1/hosts/lab-2-4".into(),
                why: "a malformed steps message (cut short)".into(),
            },
        ] {
            assert_eq!(Control::decode(&c.encode()), Some(c));
        }
        assert_eq!(Control::decode(&seal(&[b"expel\nno-reason"])), None);
        assert_eq!(Control::decode(&seal(&[b"halt"])), None);
        assert_eq!(Control::decode(b"stop"), None);
    }

    #[test]
    fn the_claimed_actor_is_read_from_any_message_long_enough() {
        let m = batch().encode();
        assert_eq!(claimed_actor(&m), Some(3));
        assert_eq!(claimed_actor(&m[..8]), Some(3));
        assert_eq!(claimed_actor(&m[..7]), None);
        assert_eq!(max_steps_message(60 << 10, 0), 24 + (60 << 10));
        assert_eq!(
            max_steps_message(60 << 10, 43_200 * 3),
            24 + 4 + 272 + 129_600
        );
    }

    fn batch() -> StepBatch {
        StepBatch {
            actor_id: 3,
            first_seq: (1 << 33) + 5,
            lead: 2,
            steps: vec![vec![1; 272], vec![], vec![9; 272 + 14400]],
        }
    }

    #[test]
    fn a_batch_reads_back_as_it_was_sent() {
        let b = batch();
        assert_eq!(StepBatch::decode(&b.encode()), Ok(b));
        let empty = StepBatch {
            steps: vec![],
            ..batch()
        };
        assert_eq!(StepBatch::decode(&empty.encode()), Ok(empty));
    }

    #[test]
    fn another_version_and_damaged_messages_are_refused() {
        let mut m = batch().encode();
        m[..4].copy_from_slice(&(PROTOCOL_VERSION + 1).to_le_bytes());
        let e = StepBatch::decode(&m).unwrap_err();
        assert_eq!(
            e,
            WireError::OtherVersion {
                theirs: PROTOCOL_VERSION + 1,
                ours: PROTOCOL_VERSION
            }
        );
        assert!(
            e.to_string()
                .contains(&format!("v{}", PROTOCOL_VERSION + 1))
        );
        let m = batch().encode();
        assert_eq!(
            StepBatch::decode(&m[..m.len() - 1]),
            Err(WireError::Malformed("cut short"))
        );
        let mut longer = m.clone();
        longer.push(0);
        assert_eq!(
            StepBatch::decode(&longer),
            Err(WireError::Malformed("bytes after the last step"))
        );
        let mut lying = m.clone();
        lying[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(
            StepBatch::decode(&lying),
            Err(WireError::Malformed("more steps than bytes"))
        );
        assert_eq!(
            StepBatch::decode(&m[..10]),
            Err(WireError::Malformed("cut short"))
        );
    }
}
