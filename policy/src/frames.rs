//! The stack of camera frames a visual policy reads.

use crate::network::PolicyShape;

/// The last K frames of an episode, oldest first, as the policy reads them — the same
/// stack replay gathers for the step (an episode's first frame repeated until K exist).
#[derive(Debug)]
pub struct FrameStack {
    bytes: Vec<u8>,
    frame: usize,
}

impl FrameStack {
    /// Room for `k` frames of `frame_bytes` (0: a task without frames).
    pub fn new(frame_bytes: usize, k: usize) -> Self {
        Self {
            bytes: vec![0; frame_bytes * k],
            frame: frame_bytes,
        }
    }

    /// The stack `shape`'s policy reads: empty unless it has an image encoder (a state
    /// policy of a task that renders anyway ignores the frames).
    pub fn for_policy(shape: &PolicyShape) -> Self {
        let frame = if shape.conv.is_some() {
            shape.frame.bytes()
        } else {
            0
        };
        Self::new(frame, shape.frame_stack)
    }

    /// Starts an episode: every slot holds its first frame.
    pub fn reset(&mut self, first: &[u8]) {
        if self.frame > 0 {
            for slot in self.bytes.chunks_exact_mut(self.frame) {
                slot.copy_from_slice(first);
            }
        }
    }

    /// The newest frame in, the oldest out.
    pub fn push(&mut self, frame: &[u8]) {
        let n = self.bytes.len();
        if self.frame > 0 {
            self.bytes.copy_within(self.frame.., 0);
            self.bytes[n - self.frame..].copy_from_slice(frame);
        }
    }

    /// The stack, oldest frame first.
    pub fn as_slice(&self) -> &[u8] {
        &self.bytes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frame_stack_repeats_the_first_frame_then_slides_oldest_first() {
        let mut s = FrameStack::new(2, 3);
        s.reset(&[1, 1]);
        assert_eq!(s.as_slice(), [1, 1, 1, 1, 1, 1]);
        s.push(&[2, 2]);
        assert_eq!(s.as_slice(), [1, 1, 1, 1, 2, 2]);
        s.push(&[3, 3]);
        s.push(&[4, 4]);
        assert_eq!(s.as_slice(), [2, 2, 3, 3, 4, 4]);
        // Without frames it holds nothing.
        let mut none = FrameStack::new(0, 3);
        none.reset(&[]);
        none.push(&[]);
        assert!(none.as_slice().is_empty());
    }
}
