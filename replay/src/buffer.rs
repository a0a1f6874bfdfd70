//! The step ring: a preallocated FIFO that stores each env step once and rebuilds
//! transitions (s, a, r, discount, s') from consecutive steps of one episode.
//!
//! Steps of several actors arrive interleaved, so two steps of one episode are rarely
//! neighbours in the ring. Each slot therefore remembers the slot of its predecessor in the
//! same episode. A *transition* is named by the slot of its later step `j`: `s` is the
//! observation of `prev[j]`, and `a`, `r`, `discount`, `s'` are those of `j`. The set of valid
//! transitions is kept dense (`items`, with each slot's position in it), so that uniform
//! sampling is exact and insertion and FIFO removal are O(1).
//!
//! Visual tasks add one camera frame per step, kept in a byte ring beside the steps: each
//! frame is stored once, and a stack of the last K frames of an observation is gathered by
//! following the predecessor links when a batch is written (an index gather, no copies at
//! insertion). A stack that reaches back past the start of its episode, or past the oldest
//! step still stored, repeats the earliest frame it has.

use armrl_proto::{MAX_ACTORS, Step};

/// Marks "no slot".
const NONE: u32 = u32::MAX;

/// n-step returns: a sampled transition sums the rewards of up to `steps` consecutive steps
/// of its episode, discounted by `gamma` (the learner's), and bootstraps from the state
/// after the last of them. For SAC the entropy terms of the intermediate steps are left
/// out, as n-step SAC implementations commonly do (the bias of using behaviour steps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NStep {
    /// Steps summed, at least 1 (1: the plain transition).
    pub steps: usize,
    /// Discount γ between them.
    pub gamma: f32,
}

impl NStep {
    /// One step: (s, a, r, discount, s') as stored.
    pub const ONE: Self = Self {
        steps: 1,
        gamma: 1.0,
    };
}

/// Why a step was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InsertError {
    /// The step's shape is not the buffer's.
    #[error(
        "step from actor {actor_id} has obs_dim {obs_dim} / action_dim {action_dim}, replay expects {expected_obs} / {expected_action}"
    )]
    Shape {
        /// Sender.
        actor_id: u32,
        /// The step's observation length.
        obs_dim: usize,
        /// The step's action length.
        action_dim: usize,
        /// Replay's observation length.
        expected_obs: usize,
        /// Replay's action length.
        expected_action: usize,
    },
    /// The step holds a NaN or infinite value.
    #[error("step {t} of episode {episode_id} from actor {actor_id} holds a non-finite {field}")]
    NonFinite {
        /// Sender.
        actor_id: u32,
        /// Episode of the step.
        episode_id: u64,
        /// Index of the step.
        t: u32,
        /// Which field: "observation", "action", "reward", "discount" or "log_prob".
        field: &'static str,
    },
    /// The actor id is outside 0..MAX_ACTORS.
    #[error("actor id {actor_id} is outside 0..{MAX_ACTORS}")]
    ActorId {
        /// Sender.
        actor_id: u32,
    },
    /// The step's frame has the wrong size.
    #[error("step from actor {actor_id} carries a frame of {got} bytes, replay expects {expected}")]
    Frame {
        /// Sender.
        actor_id: u32,
        /// Bytes received.
        got: usize,
        /// Bytes of the run's frame shape.
        expected: usize,
    },
}

/// Checks a step against a table's shape: the actor id, the observation and action
/// lengths, and finite values (the action, reward and discount of every step but an
/// episode's first).
pub fn validate_step(step: &Step, obs_dim: usize, action_dim: usize) -> Result<(), InsertError> {
    if step.actor_id as usize >= MAX_ACTORS {
        return Err(InsertError::ActorId {
            actor_id: step.actor_id,
        });
    }
    if step.obs_dim as usize != obs_dim || step.action_dim as usize != action_dim {
        return Err(InsertError::Shape {
            actor_id: step.actor_id,
            obs_dim: step.obs_dim as usize,
            action_dim: step.action_dim as usize,
            expected_obs: obs_dim,
            expected_action: action_dim,
        });
    }
    if !step.observation().iter().all(|x| x.is_finite()) {
        return Err(non_finite(step, "observation"));
    }
    if !step.is_first() {
        if !step.action().iter().all(|x| x.is_finite()) {
            return Err(non_finite(step, "action"));
        }
        if !step.reward.is_finite() {
            return Err(non_finite(step, "reward"));
        }
        if !step.discount.is_finite() {
            return Err(non_finite(step, "discount"));
        }
    }
    Ok(())
}

/// The refusal of `step` for a non-finite `field`.
pub fn non_finite(step: &Step, field: &'static str) -> InsertError {
    InsertError::NonFinite {
        actor_id: step.actor_id,
        episode_id: step.episode_id,
        t: step.t,
        field,
    }
}

/// Slots per segment of the frame store. A segment is what a write copies while a snapshot
/// still holds it: 64 frames of 160×90 RGB are 2.8 MB, well under a millisecond.
const SEGMENT_SLOTS: usize = 64;

/// The frames of a ring, in segments of [`SEGMENT_SLOTS`] slots shared copy-on-write: a
/// clone (a snapshot's copy) shares every segment, and the ring copies a segment only when
/// it writes into one the clone still holds.
#[derive(Clone, Default)]
struct Frames {
    frame_bytes: usize,
    segments: Vec<std::sync::Arc<Vec<u8>>>,
}

impl Frames {
    fn new(capacity: usize, frame_bytes: usize) -> Self {
        let segments = match frame_bytes {
            0 => Vec::new(),
            f => (0..capacity.div_ceil(SEGMENT_SLOTS))
                .map(|i| {
                    let slots = SEGMENT_SLOTS.min(capacity - i * SEGMENT_SLOTS);
                    std::sync::Arc::new(vec![0; slots * f])
                })
                .collect(),
        };
        Self {
            frame_bytes,
            segments,
        }
    }

    fn bytes(&self) -> usize {
        self.segments.iter().map(|s| s.len()).sum()
    }

    fn get(&self, slot: usize) -> &[u8] {
        let f = self.frame_bytes;
        let at = (slot % SEGMENT_SLOTS) * f;
        &self.segments[slot / SEGMENT_SLOTS][at..at + f]
    }

    /// The frame of `slot` to write, its segment copied first if a snapshot holds it.
    fn get_mut(&mut self, slot: usize) -> &mut [u8] {
        let f = self.frame_bytes;
        let at = (slot % SEGMENT_SLOTS) * f;
        &mut std::sync::Arc::make_mut(&mut self.segments[slot / SEGMENT_SLOTS])[at..at + f]
    }

    /// The frames of slots `0..n`, as segments' byte runs in slot order.
    fn runs(&self, n: usize) -> impl Iterator<Item = &[u8]> {
        let f = self.frame_bytes;
        self.segments
            .iter()
            .enumerate()
            .take_while(move |(i, _)| f > 0 && i * SEGMENT_SLOTS < n)
            .map(move |(i, s)| &s[..(n - i * SEGMENT_SLOTS).min(SEGMENT_SLOTS) * f])
    }
}

/// The ring of steps and the index of the transitions it holds.
///
/// A clone is what a snapshot writes from while the ring goes on: the steps and the index
/// are copied (tens of MB at most), the frames shared copy-on-write (see [`Frames`]), so a
/// 4 GB ring of camera steps clones in milliseconds.
#[derive(Clone)]
pub struct StepRing {
    capacity: usize,
    obs_dim: usize,
    action_dim: usize,
    frame_bytes: usize,
    /// One frame per slot (none for state-only tasks).
    frames: Frames,
    /// Next slot to write; also the oldest slot once the ring is full.
    head: usize,
    len: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    discount: Vec<f32>,
    /// Slot of the predecessor in the same episode, or NONE.
    prev: Vec<u32>,
    /// Slot of the successor in the same episode, or NONE.
    next: Vec<u32>,
    /// Position of the slot in `items` (as a transition end), or NONE.
    item_pos: Vec<u32>,
    /// Slots that end a valid transition.
    items: Vec<u32>,
    /// Per actor: slot of its newest step if that step may still be followed, or NONE.
    open_tail: Vec<u32>,
    /// Per actor: (episode id, t) of that newest step.
    open_tail_key: Vec<(u64, u32)>,
    /// The statistics of every observation inserted, evicted ones included.
    inserted: InsertedStats,
}

/// The running mean and spread of every observation inserted into a ring, each counted once
/// (Welford's update, in f64): what an observation normaliser wants, where the rows of
/// uniformly drawn batches weigh a step inserted at i about ln(T / i) times by step T, so
/// that the first, random steps outweigh the policy's latest ones.
#[derive(Debug, Clone, PartialEq)]
pub struct InsertedStats {
    n: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl InsertedStats {
    /// None yet, of `dim` features.
    pub fn new(dim: usize) -> Self {
        Self {
            n: 0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    /// Observations counted.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// Counts one observation.
    pub fn add(&mut self, x: &[f32]) {
        self.n += 1;
        let n = self.n as f64;
        for ((m, m2), &x) in self.mean.iter_mut().zip(&mut self.m2).zip(x) {
            let x = f64::from(x);
            let delta = x - *m;
            *m += delta / n;
            *m2 += delta * (x - *m);
        }
    }

    /// Writes the mean and the (population) standard deviation per feature; zeros before
    /// the first observation.
    pub fn write(&self, mean: &mut [f32], std: &mut [f32]) {
        let n = self.n.max(1) as f64;
        for (((out_m, out_s), m), m2) in mean.iter_mut().zip(std).zip(&self.mean).zip(&self.m2) {
            *out_m = *m as f32;
            *out_s = (m2 / n).max(0.0).sqrt() as f32;
        }
    }
}

impl StepRing {
    /// A ring of `capacity` steps of the given shape without frames; all memory is
    /// allocated here.
    pub fn new(capacity: usize, obs_dim: usize, action_dim: usize) -> Self {
        Self::with_frames(capacity, obs_dim, action_dim, 0)
    }

    /// A ring of `capacity` steps that each carry a frame of `frame_bytes` bytes.
    pub fn with_frames(
        capacity: usize,
        obs_dim: usize,
        action_dim: usize,
        frame_bytes: usize,
    ) -> Self {
        assert!(
            capacity >= 2 && capacity < NONE as usize,
            "capacity {capacity} out of range"
        );
        Self {
            capacity,
            obs_dim,
            action_dim,
            frame_bytes,
            frames: Frames::new(capacity, frame_bytes),
            head: 0,
            len: 0,
            obs: vec![0.0; capacity * obs_dim],
            action: vec![0.0; capacity * action_dim],
            reward: vec![0.0; capacity],
            discount: vec![0.0; capacity],
            prev: vec![NONE; capacity],
            next: vec![NONE; capacity],
            item_pos: vec![NONE; capacity],
            items: Vec::with_capacity(capacity),
            open_tail: vec![NONE; MAX_ACTORS],
            open_tail_key: vec![(0, 0); MAX_ACTORS],
            inserted: InsertedStats::new(obs_dim),
        }
    }

    /// Steps stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Is the ring empty?
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Steps it can hold.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Valid transitions stored (what the sampler draws from).
    pub fn num_transitions(&self) -> usize {
        self.items.len()
    }

    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action length.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Bytes of one frame (0 without frames).
    pub fn frame_bytes(&self) -> usize {
        self.frame_bytes
    }

    /// The statistics of every observation inserted so far.
    pub fn inserted(&self) -> &InsertedStats {
        &self.inserted
    }

    /// Bytes of memory the ring holds (its preallocated arrays).
    pub fn memory_bytes(&self) -> usize {
        let f32s = self.obs.len() + self.action.len() + self.reward.len() + self.discount.len();
        let u32s = self.prev.len() + self.next.len() + self.item_pos.len() + self.items.capacity();
        self.frames.bytes() + 4 * (f32s + u32s) + self.open_tail.len() * (4 + 16)
    }

    /// Checks a step without storing it.
    pub fn validate(&self, step: &Step) -> Result<(), InsertError> {
        validate_step(step, self.obs_dim, self.action_dim)
    }

    /// Stores a step without a frame (state-only rings), evicting the oldest one if the
    /// ring is full (FIFO removal).
    pub fn insert(&mut self, step: &Step) -> Result<(), InsertError> {
        self.insert_with_frame(step, &[])
    }

    /// Stores a step and its frame, evicting the oldest step if the ring is full.
    pub fn insert_with_frame(&mut self, step: &Step, frame: &[u8]) -> Result<(), InsertError> {
        self.validate(step)?;
        if frame.len() != self.frame_bytes {
            return Err(InsertError::Frame {
                actor_id: step.actor_id,
                got: frame.len(),
                expected: self.frame_bytes,
            });
        }
        if self.len == self.capacity {
            self.evict_oldest();
        }
        let j = self.head;
        if !frame.is_empty() {
            self.frames.get_mut(j).copy_from_slice(frame);
        }
        let actor = step.actor_id as usize;
        let (o, a) = (self.obs_dim, self.action_dim);
        self.obs[j * o..(j + 1) * o].copy_from_slice(step.observation());
        self.inserted.add(step.observation());
        self.action[j * a..(j + 1) * a].copy_from_slice(step.action());
        self.reward[j] = step.reward;
        self.discount[j] = step.discount;
        self.prev[j] = NONE;
        self.next[j] = NONE;

        // Link to the predecessor only if it is this episode's previous step and still here.
        let tail = self.open_tail[actor];
        if !step.is_first()
            && tail != NONE
            && self.open_tail_key[actor] == (step.episode_id, step.t.wrapping_sub(1))
        {
            self.prev[j] = tail;
            self.next[tail as usize] = j as u32;
            self.item_pos[j] = self.items.len() as u32;
            self.items.push(j as u32);
        }
        if step.is_last() {
            self.open_tail[actor] = NONE;
        } else {
            self.open_tail[actor] = j as u32;
            self.open_tail_key[actor] = (step.episode_id, step.t);
        }

        self.head = (self.head + 1) % self.capacity;
        self.len += 1;
        Ok(())
    }

    fn oldest(&self) -> usize {
        (self.head + self.capacity - self.len) % self.capacity
    }

    fn evict_oldest(&mut self) {
        let i = self.oldest();
        // The oldest slot can end a transition only if its predecessor is even older, which
        // is impossible; but its successor's transition needs it as s.
        self.remove_item(i);
        let succ = self.next[i];
        if succ != NONE {
            self.remove_item(succ as usize);
            self.prev[succ as usize] = NONE;
        }
        for tail in &mut self.open_tail {
            if *tail == i as u32 {
                *tail = NONE;
            }
        }
        self.next[i] = NONE;
        self.prev[i] = NONE;
        self.len -= 1;
    }

    fn remove_item(&mut self, slot: usize) {
        let pos = self.item_pos[slot];
        if pos == NONE {
            return;
        }
        let last = *self.items.last().expect("item_pos points into items");
        self.items.swap_remove(pos as usize);
        if last as usize != slot {
            self.item_pos[last as usize] = pos;
        }
        self.item_pos[slot] = NONE;
    }

    /// Writes the ring's steps, frames and transition index to `w`, as [`Self::read_from`]
    /// reads them back (a ring not yet full writes only its filled slots).
    pub fn write_to(&self, w: &mut impl std::io::Write) -> std::io::Result<()> {
        use crate::codec::{put_f32s, put_u32s, put_u64};
        for v in [
            self.capacity,
            self.obs_dim,
            self.action_dim,
            self.frame_bytes,
            self.head,
            self.len,
            self.items.len(),
        ] {
            put_u64(w, v as u64)?;
        }
        // Until the ring is full its steps are slots 0..len (the head is at len): only those
        // are written.
        let n = self.len;
        let (o, a) = (self.obs_dim, self.action_dim);
        for run in self.frames.runs(n) {
            w.write_all(run)?;
        }
        for v in [
            &self.obs[..n * o],
            &self.action[..n * a],
            &self.reward[..n],
            &self.discount[..n],
        ] {
            put_f32s(w, v)?;
        }
        for v in [
            &self.prev[..n],
            &self.next[..n],
            &self.item_pos[..n],
            &self.items[..],
            &self.open_tail[..],
        ] {
            put_u32s(w, v)?;
        }
        for &(episode, t) in &self.open_tail_key {
            put_u64(w, episode)?;
            put_u32s(w, &[t])?;
        }
        put_u64(w, self.inserted.n)?;
        for v in self.inserted.mean.iter().chain(&self.inserted.m2) {
            put_u64(w, v.to_bits())?;
        }
        Ok(())
    }

    /// Reads a ring written by [`Self::write_to`], refusing one of another shape than
    /// (`capacity`, `obs_dim`, `action_dim`, `frame_bytes`) or whose index is not
    /// consistent.
    pub fn read_from(
        r: &mut impl std::io::Read,
        capacity: usize,
        obs_dim: usize,
        action_dim: usize,
        frame_bytes: usize,
    ) -> Result<Self, String> {
        use crate::codec::{get_f32s, get_u32s, get_u64};
        let io = |e: std::io::Error| format!("truncated or unreadable ({e})");
        let mut head = [0usize; 7];
        for h in head.iter_mut() {
            *h = get_u64(r).map_err(io)? as usize;
        }
        let [cap, o, a, f, head, len, n_items] = head;
        if (cap, o, a, f) != (capacity, obs_dim, action_dim, frame_bytes) {
            return Err(format!(
                "it holds a ring of {cap} steps of obs {o} / action {a} / frame {f} bytes, the run has {capacity} / {obs_dim} / {action_dim} / {frame_bytes}"
            ));
        }
        if head >= cap || len > cap || n_items > len || (len < cap && head != len) {
            return Err(format!(
                "inconsistent ring (head {head}, {len} steps, {n_items} transitions)"
            ));
        }
        let mut ring = Self::with_frames(capacity, obs_dim, action_dim, frame_bytes);
        let n = len;
        let (o, a) = (obs_dim, action_dim);
        if frame_bytes > 0 {
            for slot in (0..n).step_by(SEGMENT_SLOTS) {
                // A segment at a time, as [`Frames::runs`] wrote them.
                let k = (n - slot).min(SEGMENT_SLOTS);
                let seg = std::sync::Arc::make_mut(&mut ring.frames.segments[slot / SEGMENT_SLOTS]);
                r.read_exact(&mut seg[..k * frame_bytes]).map_err(io)?;
            }
        }
        for v in [
            &mut ring.obs[..n * o],
            &mut ring.action[..n * a],
            &mut ring.reward[..n],
            &mut ring.discount[..n],
        ] {
            get_f32s(r, v).map_err(io)?;
        }
        ring.items = vec![0; n_items];
        for v in [
            &mut ring.prev[..n],
            &mut ring.next[..n],
            &mut ring.item_pos[..n],
            &mut ring.items[..],
            &mut ring.open_tail[..],
        ] {
            get_u32s(r, v).map_err(io)?;
        }
        for key in ring.open_tail_key.iter_mut() {
            let episode = get_u64(r).map_err(io)?;
            let mut t = [0u32];
            get_u32s(r, &mut t).map_err(io)?;
            *key = (episode, t[0]);
        }
        ring.inserted.n = get_u64(r).map_err(io)?;
        for v in ring.inserted.mean.iter_mut().chain(&mut ring.inserted.m2) {
            *v = f64::from_bits(get_u64(r).map_err(io)?);
        }
        if !ring
            .inserted
            .mean
            .iter()
            .chain(&ring.inserted.m2)
            .all(|v| v.is_finite())
        {
            return Err("non-finite observation statistics".into());
        }
        ring.head = head;
        ring.len = len;
        // Every link points at a slot or nowhere, and the index agrees with itself.
        let slot_ok = |v: u32| v == NONE || (v as usize) < cap;
        let links_ok = ring
            .prev
            .iter()
            .chain(&ring.next)
            .chain(&ring.open_tail)
            .all(|&v| slot_ok(v));
        let index_ok =
            ring.items.iter().enumerate().all(|(k, &slot)| {
                (slot as usize) < cap && ring.item_pos[slot as usize] as usize == k
            }) && ring
                .item_pos
                .iter()
                .all(|&p| p == NONE || (p as usize) < n_items);
        if !(links_ok && index_ok) {
            return Err("inconsistent transition index".into());
        }
        Ok(ring)
    }

    /// The slot that ends the `k`-th valid transition, `k < num_transitions()`.
    pub fn transition_end(&self, k: usize) -> usize {
        self.items[k] as usize
    }

    /// Writes transition `k` into row `row` of a batch laid out as
    /// [`armrl_proto::BatchLayout`].
    pub fn write_transition(&self, k: usize, row: usize, batch: &mut BatchView<'_>) {
        self.write_transition_n(k, row, batch, NStep::ONE);
    }

    /// Writes transition `k` as an n-step transition (see [`NStep`]) into row `row`.
    pub fn write_transition_n(&self, k: usize, row: usize, batch: &mut BatchView<'_>, n: NStep) {
        let j = self.items[k] as usize;
        let i = self.prev[j] as usize;
        let (o, a) = (self.obs_dim, self.action_dim);
        batch.obs[row * o..(row + 1) * o].copy_from_slice(&self.obs[i * o..(i + 1) * o]);
        batch.action[row * a..(row + 1) * a].copy_from_slice(&self.action[j * a..(j + 1) * a]);
        // r = Σ_{k<m} γ^k d_0…d_{k−1} r_k, discount = γ^{m−1} d_0…d_{m−1}: the learner's γ
        // times it discounts V(s') by γ^m. The sum stops early at a terminal step (d = 0),
        // at the episode's last step, and at a step still to arrive.
        let (mut last, mut reward, mut scale) = (j, self.reward[j], 1.0f32);
        for _ in 1..n.steps {
            let next = self.next[last];
            if next == NONE || self.discount[last] == 0.0 {
                break;
            }
            scale *= n.gamma * self.discount[last];
            last = next as usize;
            reward += scale * self.reward[last];
        }
        batch.reward[row] = reward;
        batch.discount[row] = scale * self.discount[last];
        batch.next_obs[row * o..(row + 1) * o].copy_from_slice(&self.obs[last * o..(last + 1) * o]);
        if self.frame_bytes > 0 {
            self.write_stack(i, row, batch.obs_frames, batch.frame_stack);
            self.write_stack(last, row, batch.next_frames, batch.frame_stack);
        }
    }

    /// Writes the `k` frames ending at `slot` (oldest first) into row `row` of `out`.
    fn write_stack(&self, slot: usize, row: usize, out: &mut [u8], k: usize) {
        let f = self.frame_bytes;
        let base = row * k * f;
        let mut s = slot;
        for pos in (0..k).rev() {
            out[base + pos * f..base + (pos + 1) * f].copy_from_slice(self.frames.get(s));
            let p = self.prev[s];
            if p != NONE {
                s = p as usize;
            }
        }
    }
}

/// Mutable views of the blocks of a batch.
pub struct BatchView<'a> {
    /// Stacked frames of s, B×K×F bytes (empty without frames).
    pub obs_frames: &'a mut [u8],
    /// Stacked frames of s', B×K×F bytes.
    pub next_frames: &'a mut [u8],
    /// Frames K per stack.
    pub frame_stack: usize,
    /// s, B×O.
    pub obs: &'a mut [f32],
    /// a, B×A.
    pub action: &'a mut [f32],
    /// r, B.
    pub reward: &'a mut [f32],
    /// discount, B.
    pub discount: &'a mut [f32],
    /// s', B×O.
    pub next_obs: &'a mut [f32],
}

impl<'a> BatchView<'a> {
    /// Splits a flat payload into its blocks.
    pub fn split(payload: &'a mut [f32], layout: &armrl_proto::BatchLayout) -> Self {
        let [r_obs, r_act, r_rew, r_disc, r_next] = layout.ranges();
        let (state, frames) = payload[..layout.len()].split_at_mut(layout.state_len());
        let frames = bytemuck::cast_slice_mut::<f32, u8>(frames);
        let block = layout.frames_block_bytes();
        let (obs_frames, rest) = frames.split_at_mut(block);
        let next_frames = &mut rest[..block];
        let (obs, rest) = state.split_at_mut(r_obs.end);
        let (action, rest) = rest.split_at_mut(r_act.len());
        let (reward, rest) = rest.split_at_mut(r_rew.len());
        let (discount, rest) = rest.split_at_mut(r_disc.len());
        // The behaviour's columns and the statistics, if any, follow s'.
        let next_obs = &mut rest[..r_next.len()];
        Self {
            obs_frames,
            next_frames,
            frame_stack: layout.frame_stack,
            obs,
            action,
            reward,
            discount,
            next_obs,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use armrl_proto::{BatchLayout, step_flags};

    /// A step whose observation is `[tag; 2]` and action `[tag]`.
    fn step(actor: u32, episode: u64, t: u32, last: bool, tag: f32) -> Step {
        let mut s = Step::zeroed();
        s.actor_id = actor;
        s.episode_id = episode;
        s.t = t;
        s.obs_dim = 2;
        s.action_dim = 1;
        s.flags =
            if t == 0 { step_flags::FIRST } else { 0 } | if last { step_flags::LAST } else { 0 };
        s.reward = tag;
        s.discount = 1.0;
        s.observation[..2].fill(tag);
        s.action[0] = tag;
        s
    }

    fn transitions(ring: &StepRing) -> Vec<(f32, f32)> {
        let layout = BatchLayout::state(1, 2, 1);
        let mut v: Vec<_> = (0..ring.num_transitions())
            .map(|k| {
                let mut buf = vec![0.0; layout.len()];
                ring.write_transition(k, 0, &mut BatchView::split(&mut buf, &layout));
                (buf[0], buf[2])
            })
            .collect();
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v
    }

    #[test]
    fn n_step_transitions_sum_discounted_rewards_and_stop_at_the_episode_end() {
        let mut ring = StepRing::new(16, 2, 1);
        // One episode: rewards 1, 2, 3, 4 on steps t = 1..4 (t = 0 is the first obs).
        for t in 0..5 {
            let mut s = step(0, 0, t, t == 4, t as f32);
            s.reward = t as f32;
            ring.insert(&s).unwrap();
        }
        let layout = BatchLayout::state(1, 2, 1);
        let n = NStep {
            steps: 3,
            gamma: 0.5,
        };
        let mut rows: Vec<(f32, f32, f32, f32)> = (0..ring.num_transitions())
            .map(|k| {
                let mut buf = vec![0.0; layout.len()];
                ring.write_transition_n(k, 0, &mut BatchView::split(&mut buf, &layout), n);
                // (s, r, discount, s')
                (buf[0], buf[3], buf[4], buf[5])
            })
            .collect();
        rows.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(
            rows,
            vec![
                // s0: r1 + ½ r2 + ¼ r3, bootstrap γ² (× the learner's γ) from s3.
                (0.0, 1.0 + 1.0 + 0.75, 0.25, 3.0),
                (1.0, 2.0 + 1.5 + 1.0, 0.25, 4.0),
                // Cut by the episode's end: two steps, then one.
                (2.0, 3.0 + 2.0, 0.5, 4.0),
                (3.0, 4.0, 1.0, 4.0),
            ]
        );
        // A terminal step (discount 0) ends the sum and the bootstrap.
        let mut ring = StepRing::new(16, 2, 1);
        for t in 0..4 {
            let mut s = step(0, 0, t, t == 3, t as f32);
            s.reward = 1.0;
            s.discount = if t == 2 { 0.0 } else { 1.0 };
            ring.insert(&s).unwrap();
        }
        let mut buf = vec![0.0; layout.len()];
        let k = (0..ring.num_transitions())
            .find(|&k| {
                ring.write_transition_n(k, 0, &mut BatchView::split(&mut buf, &layout), n);
                buf[0] == 0.0
            })
            .unwrap();
        ring.write_transition_n(k, 0, &mut BatchView::split(&mut buf, &layout), n);
        assert_eq!((buf[3], buf[4], buf[5]), (1.0 + 0.5, 0.0, 2.0));
        // n = 1 is the plain transition.
        ring.write_transition_n(k, 0, &mut BatchView::split(&mut buf, &layout), NStep::ONE);
        assert_eq!((buf[3], buf[4], buf[5]), (1.0, 1.0, 1.0));
    }

    #[test]
    fn transitions_join_consecutive_steps_of_one_episode_across_interleaved_actors() {
        let mut ring = StepRing::new(16, 2, 1);
        // Actors 0 and 1 interleave; tags are actor*100 + t.
        for t in 0..3 {
            ring.insert(&step(0, 0, t, t == 2, t as f32)).unwrap();
            ring.insert(&step(1, 0, t, false, 100.0 + t as f32))
                .unwrap();
        }
        assert_eq!(ring.len(), 6);
        // (s tag, a tag): s from step t-1, a from step t.
        assert_eq!(
            transitions(&ring),
            vec![(0.0, 1.0), (1.0, 2.0), (100.0, 101.0), (101.0, 102.0)]
        );
    }

    #[test]
    fn a_new_episode_never_links_to_the_last_step_of_the_previous_one() {
        let mut ring = StepRing::new(16, 2, 1);
        ring.insert(&step(0, 0, 0, false, 0.0)).unwrap();
        ring.insert(&step(0, 0, 1, true, 1.0)).unwrap();
        ring.insert(&step(0, 1, 0, false, 10.0)).unwrap();
        ring.insert(&step(0, 1, 1, false, 11.0)).unwrap();
        assert_eq!(transitions(&ring), vec![(0.0, 1.0), (10.0, 11.0)]);
    }

    #[test]
    fn a_gap_in_t_does_not_make_a_transition() {
        let mut ring = StepRing::new(16, 2, 1);
        ring.insert(&step(0, 0, 0, false, 0.0)).unwrap();
        ring.insert(&step(0, 0, 2, false, 2.0)).unwrap();
        assert_eq!(ring.num_transitions(), 0);
    }

    #[test]
    fn fifo_eviction_drops_the_oldest_step_and_the_transition_that_needs_it() {
        let mut ring = StepRing::new(4, 2, 1);
        for t in 0..4 {
            ring.insert(&step(0, 0, t, false, t as f32)).unwrap();
        }
        assert_eq!(ring.num_transitions(), 3);
        ring.insert(&step(0, 0, 4, false, 4.0)).unwrap();
        assert_eq!(ring.len(), 4);
        // Step 0 is gone, so (0 → 1) is gone; (1→2), (2→3), (3→4) remain.
        assert_eq!(transitions(&ring), vec![(1.0, 2.0), (2.0, 3.0), (3.0, 4.0)]);
        for t in 5..40 {
            ring.insert(&step(0, 0, t, false, t as f32)).unwrap();
            assert_eq!(ring.num_transitions(), 3);
        }
    }

    #[test]
    fn eviction_of_an_actors_open_tail_stops_linking_to_it() {
        let mut ring = StepRing::new(2, 2, 1);
        ring.insert(&step(0, 0, 0, false, 0.0)).unwrap();
        ring.insert(&step(1, 0, 0, false, 100.0)).unwrap();
        ring.insert(&step(1, 0, 1, false, 101.0)).unwrap(); // evicts actor 0's step 0
        ring.insert(&step(0, 0, 1, false, 1.0)).unwrap(); // its predecessor is gone
        assert_eq!(transitions(&ring), vec![]);
    }

    #[test]
    fn non_finite_and_misshapen_steps_are_refused_and_not_stored() {
        let mut ring = StepRing::new(4, 2, 1);
        let mut s = step(0, 0, 1, false, 1.0);
        s.reward = f32::NAN;
        assert!(matches!(
            ring.insert(&s),
            Err(InsertError::NonFinite {
                field: "reward",
                ..
            })
        ));
        let mut s = step(0, 0, 1, false, 1.0);
        s.observation[1] = f32::INFINITY;
        assert!(matches!(
            ring.insert(&s),
            Err(InsertError::NonFinite {
                field: "observation",
                ..
            })
        ));
        let mut s = step(0, 0, 1, false, 1.0);
        s.obs_dim = 3;
        assert!(matches!(ring.insert(&s), Err(InsertError::Shape { .. })));
        assert_eq!(ring.len(), 0);
    }

    /// Step `t` of actor 0 with a 4-byte frame `[tag; 4]`.
    fn framed(episode: u64, t: u32, tag: u8) -> (Step, [u8; 4]) {
        (step(0, episode, t, false, f32::from(tag)), [tag; 4])
    }

    #[test]
    fn a_clone_keeps_its_frames_while_the_ring_overwrites_them() {
        // 200 slots: three whole segments and a part one.
        let mut ring = StepRing::with_frames(200, 2, 1, 4);
        for t in 0..150u32 {
            let (s, f) = framed(0, t, t as u8);
            ring.insert_with_frame(&s, &f).unwrap();
        }
        let mut before = Vec::new();
        ring.write_to(&mut before).unwrap();
        let copy = ring.clone();
        // The ring wraps over every segment the copy shares.
        for t in 150..400u32 {
            let (s, f) = framed(0, t, (t % 251) as u8);
            ring.insert_with_frame(&s, &f).unwrap();
        }
        let mut of_copy = Vec::new();
        copy.write_to(&mut of_copy).unwrap();
        assert_eq!(of_copy, before, "the copy is the ring as it was");
        assert_eq!(ring.frames.get(0), &[200; 4], "slot 0 holds step 200 now");
        assert_eq!(copy.frames.get(0), &[0; 4]);
        // Many segments write and read back whole.
        let mut now = Vec::new();
        ring.write_to(&mut now).unwrap();
        let back = StepRing::read_from(&mut now.as_slice(), 200, 2, 1, 4).unwrap();
        let mut again = Vec::new();
        back.write_to(&mut again).unwrap();
        assert_eq!(again, now);
    }

    #[test]
    fn frame_stacks_are_gathered_from_the_episode_and_repeat_its_first_frame() {
        let mut ring = StepRing::with_frames(16, 2, 1, 4);
        for t in 0..4u32 {
            let (s, f) = framed(0, t, 10 + t as u8);
            ring.insert_with_frame(&s, &f).unwrap();
        }
        let layout = BatchLayout {
            frame_bytes: 4,
            frame_stack: 3,
            ..BatchLayout::state(1, 2, 1)
        };
        let mut rows = Vec::new();
        for k in 0..ring.num_transitions() {
            let mut buf = vec![0.0; layout.len()];
            ring.write_transition(k, 0, &mut BatchView::split(&mut buf, &layout));
            let bytes = bytemuck::cast_slice::<f32, u8>(&buf[layout.state_len()..]);
            let firsts = |block: &[u8]| [block[0], block[4], block[8]];
            rows.push((firsts(&bytes[..12]), firsts(&bytes[12..24])));
        }
        rows.sort();
        assert_eq!(
            rows,
            vec![
                // s = step 0 (stack padded with it), s' = step 1.
                ([10, 10, 10], [10, 10, 11]),
                ([10, 10, 11], [10, 11, 12]),
                ([10, 11, 12], [11, 12, 13]),
            ]
        );
        // A frame of the wrong size is refused, naming both sizes.
        let (s, _) = framed(0, 4, 0);
        let e = ring.insert_with_frame(&s, &[0; 3]).unwrap_err().to_string();
        assert!(e.contains('3') && e.contains('4'), "{e}");
    }

    #[test]
    fn a_ring_of_camera_steps_costs_little_more_than_its_frames() {
        // 160 × 90 RGB frames with the reacher's 21 state values and 7 actions.
        let frame = 160 * 90 * 3;
        let ring = StepRing::with_frames(1000, 21, 7, frame);
        let raw = 1000 * frame;
        let overhead = ring.memory_bytes() as f64 / raw as f64 - 1.0;
        assert!(
            overhead < 0.05,
            "{:.1}% over the raw frames",
            100.0 * overhead
        );
    }
}
