//! What an actor host keeps of the steps it has forwarded until replay on the learner host
//! acknowledges them, so that nothing is lost when the link drops: after a reconnect the
//! kept steps are sent again, and replay's per-actor counters refuse the ones it already
//! has. Replay's acknowledgement is [`armrl_proto::ReplayStatus::next_seq_per_actor`]: the
//! step it expects next from an actor, everything before it accounted for.
//!
//! The store is bounded in bytes. When it is full, an actor in simulation mode waits for
//! acknowledgements; one in real-time mode drops its oldest kept step, and the drop is
//! counted (replay then counts it lost, as a gap in the actor's sequence) — never silent.

use std::collections::VecDeque;

/// One actor's forwarded, not yet acknowledged steps, oldest first.
#[derive(Debug)]
pub struct Unacked {
    max_bytes: usize,
    bytes: usize,
    steps: VecDeque<(u64, Vec<u8>)>,
    acknowledged: u64,
    dropped: u64,
}

/// A step that cannot be kept.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum KeepError {
    /// Its sequence number does not follow the last kept one.
    #[error("step {seq} does not follow step {last} of this actor")]
    OutOfOrder {
        /// The step's.
        seq: u64,
        /// The last kept.
        last: u64,
    },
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
            acknowledged: 0,
            dropped: 0,
        }
    }

    /// Keeps step `seq` (its bytes as sent). Steps come in sequence; a step that replay has
    /// acknowledged already is not kept.
    pub fn keep(&mut self, seq: u64, step: Vec<u8>) -> Result<(), KeepError> {
        if let Some(&(last, _)) = self.steps.back()
            && seq != last + 1
        {
            return Err(KeepError::OutOfOrder { seq, last });
        }
        if seq < self.acknowledged {
            return Ok(());
        }
        if !self.steps.is_empty() && self.bytes + step.len() > self.max_bytes {
            return Err(KeepError::Full {
                bytes: self.bytes,
                max_bytes: self.max_bytes,
            });
        }
        self.bytes += step.len();
        self.steps.push_back((seq, step));
        Ok(())
    }

    /// Replay expects step `next` next: every kept step before it is released. An older
    /// acknowledgement than one seen before changes nothing.
    pub fn acknowledge(&mut self, next: u64) -> usize {
        self.acknowledged = self.acknowledged.max(next);
        let mut released = 0;
        while let Some((seq, step)) = self.steps.front() {
            if *seq >= self.acknowledged {
                break;
            }
            self.bytes -= step.len();
            self.steps.pop_front();
            released += 1;
        }
        released
    }

    /// The actor's process was restarted and numbers its steps again from `seq` (replay's
    /// acknowledgement when it started): the kept steps from `seq` on were its
    /// predecessor's, which replay has, or will refuse as repeats; they are let go.
    pub fn rewind(&mut self, seq: u64) -> usize {
        let mut let_go = 0;
        while let Some((s, step)) = self.steps.back() {
            if *s < seq {
                break;
            }
            self.bytes -= step.len();
            self.steps.pop_back();
            let_go += 1;
        }
        let_go
    }

    /// Drops the oldest kept step to make room (a real-time actor that cannot wait); its
    /// sequence number, and the drop is counted.
    pub fn drop_oldest(&mut self) -> Option<u64> {
        let (seq, step) = self.steps.pop_front()?;
        self.bytes -= step.len();
        self.dropped += 1;
        Some(seq)
    }

    /// The kept steps, oldest first: what to send again after a reconnect.
    pub fn pending(&self) -> impl Iterator<Item = (u64, &[u8])> {
        self.steps.iter().map(|(seq, step)| (*seq, step.as_slice()))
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
            u.keep(seq, step(seq)).unwrap();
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
        u.keep(5, step(5)).unwrap();
        assert_eq!(u.acknowledge(9), 1);
        u.keep(6, step(6)).unwrap();
        assert!(u.is_empty());
    }

    #[test]
    fn the_bound_holds_and_making_room_is_counted() {
        let mut u = Unacked::new(25);
        u.keep(0, step(0)).unwrap();
        u.keep(1, step(1)).unwrap();
        assert_eq!(
            u.keep(2, step(2)),
            Err(KeepError::Full {
                bytes: 20,
                max_bytes: 25
            })
        );
        // A real-time actor makes room; a simulation actor would wait for an acknowledgement.
        assert_eq!(u.drop_oldest(), Some(0));
        u.keep(2, step(2)).unwrap();
        assert_eq!((u.dropped(), u.len(), u.bytes()), (1, 2, 20));
        // One step larger than the bound still fits alone, so nothing ever sticks.
        let mut tiny = Unacked::new(4);
        tiny.keep(0, step(0)).unwrap();
        assert_eq!(tiny.len(), 1);
    }

    #[test]
    fn a_restarted_actor_numbering_again_lets_its_predecessor_s_steps_go() {
        let mut u = Unacked::new(1000);
        for seq in 0..6 {
            u.keep(seq, step(seq)).unwrap();
        }
        u.acknowledge(2);
        // The successor starts at 2 (replay's acknowledgement when it started).
        assert_eq!(u.rewind(2), 4);
        assert!(u.is_empty() && u.bytes() == 0);
        u.keep(2, step(2)).unwrap();
        assert_eq!(u.pending().map(|(s, _)| s).collect::<Vec<_>>(), [2]);
    }

    #[test]
    fn steps_out_of_sequence_are_refused() {
        let mut u = Unacked::new(1000);
        u.keep(7, step(7)).unwrap();
        assert_eq!(
            u.keep(9, step(9)),
            Err(KeepError::OutOfOrder { seq: 9, last: 7 })
        );
        assert_eq!(
            u.keep(7, step(7)),
            Err(KeepError::OutOfOrder { seq: 7, last: 7 })
        );
    }
}
