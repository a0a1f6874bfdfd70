//! What a sender of steps keeps of them until replay acknowledges them, so that nothing is
//! lost when the way to replay breaks: an actor host keeps what it forwarded across the link
//! (the gateway), and a local actor what it published (the same store and the same policy
//! for both). After a reconnect, or a replay restart, the kept steps are sent again, and
//! replay's per-actor counters refuse the ones it already has. Replay's acknowledgement is
//! [`crate::ReplayStatus::next_seq_per_actor`]: the step it expects next from an actor,
//! everything before it accounted for.
//!
//! The store is bounded in bytes. When it is full, an actor in simulation mode waits for
//! acknowledgements; one in real-time mode drops its oldest kept step, and the drop is
//! counted (replay then counts it lost, as a gap in the actor's sequence) — never silent.
//! This is the one piece of the steps protocol's sender side beside
//! [`crate::ipc::StepBatch`] that lives here rather than with a role: every sender uses it.

use std::collections::VecDeque;

/// One actor's forwarded, not yet acknowledged steps, oldest first.
///
/// Their bytes are kept one after the other in one buffer (no allocation per step: a local
/// actor keeps tens of thousands of steps a second), the front given up as acknowledgements
/// come and the buffer compacted once that front is most of it.
#[derive(Debug)]
pub struct Unacked {
    max_bytes: usize,
    bytes: usize,
    /// Each kept step: its sequence number, and where its bytes are in `arena`.
    steps: VecDeque<(u64, usize, usize)>,
    arena: Vec<u8>,
    /// The sequence number the actor's next step should have.
    next: Option<u64>,
    acknowledged: u64,
    dropped: u64,
}

/// A step that cannot be kept.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum KeepError {
    /// Keeping it would pass the bound: wait for acknowledgements, or drop the oldest.
    #[error("{bytes} bytes of unacknowledged steps are kept already (at most {max_bytes})")]
    Full {
        /// Bytes kept.
        bytes: usize,
        /// The bound.
        max_bytes: usize,
    },
}

impl Unacked {
    /// An empty store of at most `max_bytes` of steps (at least one step always fits).
    pub fn new(max_bytes: usize) -> Self {
        Self {
            max_bytes,
            bytes: 0,
            steps: VecDeque::new(),
            arena: Vec::new(),
            next: None,
            acknowledged: 0,
            dropped: 0,
        }
    }

    /// Keeps a copy of step `seq` (its bytes as sent). A step before the one expected is
    /// from a restarted actor numbering again from replay's acknowledgement: the kept steps
    /// from `seq` on were its predecessor's, which replay has or will refuse as repeats,
    /// and are let go. A step after the one expected leaves a gap (steps the actor dropped
    /// before this store saw them). A step replay has acknowledged already is not kept.
    pub fn keep(&mut self, seq: u64, step: &[u8]) -> Result<(), KeepError> {
        self.keep_parts(seq, &[step])
    }

    /// [`Self::keep`] of a step whose bytes are `parts` one after the other (its header and
    /// its frame, copied once, straight from shared memory).
    pub fn keep_parts(&mut self, seq: u64, parts: &[&[u8]]) -> Result<(), KeepError> {
        if self.next.is_some_and(|n| seq < n) {
            self.rewind(seq);
        }
        if seq >= self.acknowledged {
            let len: usize = parts.iter().map(|p| p.len()).sum();
            if !self.steps.is_empty() && self.bytes + len > self.max_bytes {
                return Err(KeepError::Full {
                    bytes: self.bytes,
                    max_bytes: self.max_bytes,
                });
            }
            self.bytes += len;
            let at = self.arena.len();
            for p in parts {
                self.arena.extend_from_slice(p);
            }
            self.steps.push_back((seq, at, len));
        }
        self.next = Some(seq + 1);
        Ok(())
    }

    /// The sequence number the actor's next step should have (`None` before its first).
    pub fn next(&self) -> Option<u64> {
        self.next
    }

    /// Replay expects step `next` next: every kept step before it is released. An older
    /// acknowledgement than one seen before changes nothing.
    pub fn acknowledge(&mut self, next: u64) -> usize {
        self.acknowledged = self.acknowledged.max(next);
        let mut released = 0;
        while let Some(&(seq, _, len)) = self.steps.front() {
            if seq >= self.acknowledged {
                break;
            }
            self.bytes -= len;
            self.steps.pop_front();
            released += 1;
        }
        self.compact();
        released
    }

    /// Gives the buffer's front back once the steps before the oldest kept one are most of
    /// it.
    fn compact(&mut self) {
        let Some(&(_, head, _)) = self.steps.front() else {
            self.arena.clear();
            return;
        };
        if head > (1 << 16) && head > self.arena.len() / 2 {
            self.arena.drain(..head);
            for s in &mut self.steps {
                s.1 -= head;
            }
        }
    }

    /// The newest acknowledgement.
    pub fn acknowledged(&self) -> u64 {
        self.acknowledged
    }

    fn rewind(&mut self, seq: u64) -> usize {
        let mut let_go = 0;
        while let Some(&(s, at, len)) = self.steps.back() {
            if s < seq {
                break;
            }
            self.bytes -= len;
            self.arena.truncate(at);
            self.steps.pop_back();
            let_go += 1;
        }
        self.compact();
        let_go
    }

    /// Drops the oldest kept step to make room (a real-time actor that cannot wait); its
    /// sequence number, and the drop is counted.
    pub fn drop_oldest(&mut self) -> Option<u64> {
        let (seq, _, len) = self.steps.pop_front()?;
        self.bytes -= len;
        self.dropped += 1;
        self.compact();
        Some(seq)
    }

    /// The bytes of a kept step.
    fn bytes_of(&self, at: usize, len: usize) -> &[u8] {
        &self.arena[at..at + len]
    }

    /// The kept steps, oldest first: what to send again after a reconnect.
    pub fn pending(&self) -> impl Iterator<Item = (u64, &[u8])> {
        self.steps
            .iter()
            .map(|&(seq, at, len)| (seq, self.bytes_of(at, len)))
    }

    /// The kept steps from `seq` on, and the sequence number of the kept step before them
    /// (`None` if there is none): what to send of the steps taken since `seq`.
    pub fn pending_from(&self, seq: u64) -> (Option<u64>, impl Iterator<Item = (u64, &[u8])>) {
        let i = self.steps.partition_point(|&(s, _, _)| s < seq);
        let before = i.checked_sub(1).map(|j| self.steps[j].0);
        (
            before,
            self.steps
                .range(i..)
                .map(|&(seq, at, len)| (seq, self.bytes_of(at, len))),
        )
    }

    /// Steps kept.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Nothing kept?
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Bytes kept.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// Steps dropped to make room since the start.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// How many steps just before `first` the sender will never send (the `lead` of the
/// gateway's wire batches): those after the kept step `before`, or, with none
/// kept before it, those from replay's acknowledgement `acknowledged` on.
pub fn lead(first: u64, before: Option<u64>, acknowledged: u64) -> u32 {
    let from = before.map_or(acknowledged, |b| b + 1);
    first.saturating_sub(from).min(u64::from(u32::MAX)) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(seq: u64) -> Vec<u8> {
        vec![seq as u8; 10]
    }

    #[test]
    fn kept_steps_are_released_by_replays_acknowledgement_and_the_rest_sent_again() {
        let mut u = Unacked::new(1000);
        for seq in 0..5 {
            u.keep(seq, &step(seq)).unwrap();
        }
        assert_eq!((u.len(), u.bytes()), (5, 50));
        // Replay has 0, 1 and 2: they go; 3 and 4 are what a reconnect sends again.
        assert_eq!(u.acknowledge(3), 3);
        let pending: Vec<u64> = u.pending().map(|(s, _)| s).collect();
        assert_eq!(pending, [3, 4]);
        assert_eq!(u.pending().next().unwrap().1, step(3).as_slice());
        // An older acknowledgement (one that crossed a newer on the link) changes nothing.
        assert_eq!(u.acknowledge(1), 0);
        assert_eq!(u.len(), 2);
        assert_eq!(u.acknowledge(5), 2);
        assert!(u.is_empty() && u.bytes() == 0);
        // A step replay already acknowledged (sent again by a restarted actor) is not kept.
        u.keep(5, &step(5)).unwrap();
        assert_eq!(u.acknowledge(9), 1);
        u.keep(6, &step(6)).unwrap();
        assert!(u.is_empty());
    }

    #[test]
    fn kept_steps_read_back_whole_across_the_buffers_compaction() {
        let mut u = Unacked::new(1 << 30);
        let big = |seq: u64| vec![seq as u8; 1000];
        for seq in 0..500 {
            u.keep(seq, &big(seq)).unwrap();
            if seq % 7 == 6 {
                // Most of the front released now and then: the buffer is compacted.
                u.acknowledge(seq - 2);
            }
        }
        assert_eq!(u.bytes(), u.len() * 1000);
        for (seq, bytes) in u.pending() {
            assert_eq!(bytes, big(seq).as_slice(), "step {seq}");
        }
        // A rewind and a drop keep the rest whole too.
        let first = u.pending().next().unwrap().0;
        u.keep(first + 3, &big(first + 3)).unwrap();
        assert_eq!(u.drop_oldest(), Some(first));
        let kept: Vec<(u64, Vec<u8>)> = u.pending().map(|(s, b)| (s, b.to_vec())).collect();
        assert_eq!(kept.len(), 3);
        for (seq, bytes) in kept {
            assert_eq!(bytes, big(seq));
        }
    }

    #[test]
    fn the_bound_holds_and_making_room_is_counted() {
        let mut u = Unacked::new(25);
        u.keep(0, &step(0)).unwrap();
        u.keep(1, &step(1)).unwrap();
        assert_eq!(
            u.keep(2, &step(2)),
            Err(KeepError::Full {
                bytes: 20,
                max_bytes: 25
            })
        );
        // A real-time actor makes room; a simulation actor would wait for an acknowledgement.
        assert_eq!(u.drop_oldest(), Some(0));
        u.keep(2, &step(2)).unwrap();
        assert_eq!((u.dropped(), u.len(), u.bytes()), (1, 2, 20));
        // One step larger than the bound still fits alone, so nothing ever sticks.
        let mut tiny = Unacked::new(4);
        tiny.keep(0, &step(0)).unwrap();
        assert_eq!(tiny.len(), 1);
    }

    #[test]
    fn a_restarted_actor_numbering_again_lets_its_predecessor_s_steps_go() {
        let mut u = Unacked::new(1000);
        for seq in 0..6 {
            u.keep(seq, &step(seq)).unwrap();
        }
        u.acknowledge(2);
        // The successor starts at 2 (replay's acknowledgement when it started).
        u.keep(2, &step(2)).unwrap();
        assert_eq!(u.pending().map(|(s, _)| s).collect::<Vec<_>>(), [2]);
        assert_eq!(u.next(), Some(3));
    }

    #[test]
    fn a_gap_in_the_actor_s_numbering_is_kept_as_a_lead() {
        let mut u = Unacked::new(1000);
        u.keep(3, &step(3)).unwrap();
        u.keep(4, &step(4)).unwrap();
        // The actor dropped 5 and 6.
        u.keep(7, &step(7)).unwrap();
        let (before, from) = u.pending_from(7);
        assert_eq!(before, Some(4));
        assert_eq!(from.map(|(s, _)| s).collect::<Vec<_>>(), [7]);
        assert_eq!(lead(7, before, 0), 2);
        // Nothing kept before: everything from replay's acknowledgement on is gone.
        assert_eq!(lead(9, None, 6), 3);
        assert_eq!(lead(6, None, 6), 0);
    }
}
