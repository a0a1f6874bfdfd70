//! The queue table of on-policy learning (PPO), after Reverb's `Queue`: a FIFO of whole
//! trajectory fragments — T consecutive transitions of one actor, so that GAE runs over
//! time — each handed out exactly once, and a size limit that holds the actors back.
//!
//! Transitions are rebuilt from consecutive steps of one actor's episode, as the step ring
//! does (s from the earlier step, a, log π_b(a|s), r, discount, s' from the later). A
//! fragment may span episodes: `end` marks each episode's last transition, so GAE never
//! carries across it. A break in an actor's stream (a lost step, a restarted actor) ends
//! the open fragment's last transition the same way: it bootstraps from its own s', as a
//! truncated episode does, rather than linking to a step that does not follow it.
//!
//! The limit: actors may add while `queued + open < capacity` fragments (open: fragments
//! being filled, at most one per actor). With `capacity ≥ fragments per batch + actors`
//! (which `armrl check` requires), a full queue always holds a whole batch, so the learner
//! can always take one and nobody waits forever. Fragments whose oldest step was acted by
//! weights older than the learner's limit are dropped when they come up, and counted.

use crate::buffer::{InsertError, non_finite, validate_step};
use crate::codec::{get_f32s, get_u64, put_f32s, put_u64};
use armrl_proto::{MAX_ACTORS, Step};
use std::collections::VecDeque;
use std::io::{Read, Write};

/// T transitions of one actor, column by column.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Fragment {
    /// The actor.
    pub actor: u32,
    /// s, [T, O].
    pub obs: Vec<f32>,
    /// a, [T, A]: the behaviour's sample before the environment clipped it.
    pub action: Vec<f32>,
    /// r, [T].
    pub reward: Vec<f32>,
    /// discount, [T]: 0 at a terminal step.
    pub discount: Vec<f32>,
    /// s', [T, O].
    pub next_obs: Vec<f32>,
    /// log π_b(a|s), [T].
    pub log_prob: Vec<f32>,
    /// 1 at the last transition of an episode (or before a break in the stream), [T].
    pub end: Vec<f32>,
    /// Oldest weights version that acted in the fragment.
    pub oldest_version: u32,
}

impl Fragment {
    fn len(&self) -> usize {
        self.reward.len()
    }
}

/// An actor's newest step, while the next may follow it.
#[derive(Debug, Clone)]
struct Tail {
    episode: u64,
    t: u32,
    obs: Vec<f32>,
}

/// What the queue has seen, for the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct QueueCounts {
    /// Transitions built from the steps received.
    pub transitions: u64,
    /// Fragments completed.
    pub fragments_in: u64,
    /// Fragments handed to the learner.
    pub fragments_out: u64,
    /// Fragments dropped as too old for the learner (policy lag beyond its limit).
    pub fragments_stale: u64,
    /// Breaks in an actor's stream that ended a fragment's episode early.
    pub breaks: u64,
}

/// The queue of fragments.
#[derive(Clone)]
pub struct FragmentQueue {
    steps: usize,
    capacity: usize,
    obs_dim: usize,
    action_dim: usize,
    tails: Vec<Option<Tail>>,
    open: Vec<Fragment>,
    ready: VecDeque<Fragment>,
    counts: QueueCounts,
}

impl FragmentQueue {
    /// A queue of fragments of `steps` transitions, at most `capacity` fragments queued or
    /// being filled.
    pub fn new(steps: usize, capacity: usize, obs_dim: usize, action_dim: usize) -> Self {
        assert!(steps > 0 && capacity > 0, "a queue of fragments of 0 steps");
        Self {
            steps,
            capacity,
            obs_dim,
            action_dim,
            tails: vec![None; MAX_ACTORS],
            open: vec![Fragment::default(); MAX_ACTORS],
            ready: VecDeque::new(),
            counts: QueueCounts::default(),
        }
    }

    /// Transitions per fragment, T.
    pub fn fragment_steps(&self) -> usize {
        self.steps
    }

    /// Fragments ready to hand out.
    pub fn ready(&self) -> usize {
        self.ready.len()
    }

    /// Fragments being filled.
    pub fn open(&self) -> usize {
        self.open.iter().filter(|f| f.len() > 0).count()
    }

    /// The counts so far.
    pub fn counts(&self) -> QueueCounts {
        self.counts
    }

    /// Transitions the actors may still add before they wait (≤ 0: wait): the free
    /// fragment places times T.
    pub fn insert_credit(&self) -> i64 {
        let used = (self.ready.len() + self.open()) as i64;
        (self.capacity as i64 - used) * self.steps as i64
    }

    /// Takes in one step (checked as the step ring checks it: shape, finite values; and a
    /// finite log-probability).
    pub fn insert(&mut self, step: &Step) -> Result<(), InsertError> {
        validate_step(step, self.obs_dim, self.action_dim)?;
        if !step.is_first() && !step.log_prob.is_finite() {
            return Err(non_finite(step, "log_prob"));
        }
        let actor = step.actor_id as usize;

        let follows = match &self.tails[actor] {
            Some(tail) => {
                !step.is_first()
                    && tail.episode == step.episode_id
                    && tail.t.wrapping_add(1) == step.t
            }
            None => false,
        };
        if !follows {
            // A new episode, or a break: the open fragment's last transition bootstraps from
            // its own s' and GAE stops there.
            let open = &mut self.open[actor];
            if let Some(last) = open.end.last_mut()
                && *last == 0.0
            {
                *last = 1.0;
                if !step.is_first() {
                    self.counts.breaks += 1;
                }
            }
        }
        if follows {
            let tail = self.tails[actor].take().expect("a tail to follow");
            let open = &mut self.open[actor];
            if open.len() == 0 {
                open.actor = step.actor_id;
                open.oldest_version = step.weights_version;
            }
            open.oldest_version = open.oldest_version.min(step.weights_version);
            open.obs.extend_from_slice(&tail.obs);
            open.action.extend_from_slice(step.action());
            open.reward.push(step.reward);
            open.discount.push(step.discount);
            open.next_obs.extend_from_slice(step.observation());
            open.log_prob.push(step.log_prob);
            open.end.push(if step.is_last() { 1.0 } else { 0.0 });
            self.counts.transitions += 1;
            if open.len() == self.steps {
                self.ready.push_back(std::mem::take(open));
                self.counts.fragments_in += 1;
            }
        }
        self.tails[actor] = (!step.is_last()).then(|| Tail {
            episode: step.episode_id,
            t: step.t,
            obs: step.observation().to_vec(),
        });
        Ok(())
    }

    /// Drops the fragments at the front acted by weights older than `min_version`
    /// (counted), then hands out the next `n` if that many are ready.
    pub fn pop(&mut self, n: usize, min_version: u32) -> Option<Vec<Fragment>> {
        self.drop_stale(min_version);
        if self.ready.len() < n {
            return None;
        }
        self.counts.fragments_out += n as u64;
        Some(self.ready.drain(..n).collect())
    }
}

impl FragmentQueue {
    /// Puts fragments handed out by [`Self::pop`] back at the front, in their order (their
    /// learner went away before it got them).
    pub fn give_back(&mut self, fragments: Vec<Fragment>) {
        self.counts.fragments_out -= fragments.len() as u64;
        for f in fragments.into_iter().rev() {
            self.ready.push_front(f);
        }
    }

    /// Drops the ready fragments acted by weights older than `min_version` (counted): how
    /// many.
    pub fn drop_stale(&mut self, min_version: u32) -> usize {
        let before = self.ready.len();
        self.ready.retain(|f| f.oldest_version >= min_version);
        let dropped = before - self.ready.len();
        self.counts.fragments_stale += dropped as u64;
        dropped
    }

    /// Writes the queue (ready and open fragments, each actor's tail, the counts) for a
    /// snapshot, little-endian ([`crate::codec`]).
    pub fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        let c = &self.counts;
        for v in [
            c.transitions,
            c.fragments_in,
            c.fragments_out,
            c.fragments_stale,
            c.breaks,
        ] {
            put_u64(w, v)?;
        }
        put_u64(w, self.ready.len() as u64)?;
        for f in self.ready.iter().chain(&self.open) {
            put_u64(w, u64::from(f.actor) | u64::from(f.oldest_version) << 32)?;
            put_u64(w, f.len() as u64)?;
            for col in [
                &f.obs,
                &f.action,
                &f.reward,
                &f.discount,
                &f.next_obs,
                &f.log_prob,
                &f.end,
            ] {
                put_f32s(w, col)?;
            }
        }
        for tail in &self.tails {
            match tail {
                None => put_u64(w, u64::MAX)?,
                Some(t) => {
                    put_u64(w, u64::from(t.t))?;
                    put_u64(w, t.episode)?;
                    put_f32s(w, &t.obs)?;
                }
            }
        }
        Ok(())
    }

    /// Reads back what [`Self::write_to`] wrote into this (empty) queue of the same shape;
    /// a queue that does not fit its shape or its capacity is refused.
    pub fn read_from(&mut self, r: &mut impl Read) -> Result<(), String> {
        let io = |e: std::io::Error| format!("the queue table is truncated ({e})");
        let c = &mut self.counts;
        for v in [
            &mut c.transitions,
            &mut c.fragments_in,
            &mut c.fragments_out,
            &mut c.fragments_stale,
            &mut c.breaks,
        ] {
            *v = get_u64(r).map_err(io)?;
        }
        let ready = get_u64(r).map_err(io)? as usize;
        if ready > self.capacity {
            return Err(format!(
                "the queue table holds {ready} fragments; this run's queue_fragments is {}",
                self.capacity
            ));
        }
        let (o, a) = (self.obs_dim, self.action_dim);
        for i in 0..ready + MAX_ACTORS {
            let head = get_u64(r).map_err(io)?;
            let n = get_u64(r).map_err(io)? as usize;
            if n > self.steps || (i < ready && n != self.steps) {
                return Err(format!(
                    "a fragment of {n} steps in a queue of {}",
                    self.steps
                ));
            }
            let mut f = Fragment {
                actor: head as u32,
                oldest_version: (head >> 32) as u32,
                ..Fragment::default()
            };
            for (col, width) in [
                (&mut f.obs, o),
                (&mut f.action, a),
                (&mut f.reward, 1),
                (&mut f.discount, 1),
                (&mut f.next_obs, o),
                (&mut f.log_prob, 1),
                (&mut f.end, 1),
            ] {
                col.resize(n * width, 0.0);
                get_f32s(r, col).map_err(io)?;
            }
            match i.checked_sub(ready) {
                None => self.ready.push_back(f),
                Some(actor) => self.open[actor] = f,
            }
        }
        for tail in self.tails.iter_mut() {
            let t = get_u64(r).map_err(io)?;
            if t == u64::MAX {
                continue;
            }
            let episode = get_u64(r).map_err(io)?;
            let mut obs = vec![0.0; o];
            get_f32s(r, &mut obs).map_err(io)?;
            *tail = Some(Tail {
                episode,
                t: t as u32,
                obs,
            });
        }
        Ok(())
    }
}

/// Writes `fragments` into a batch payload of layout `obs | action | reward | discount |
/// next_obs | log_prob | end` (each block [B × width], B = fragments × T, fragment by
/// fragment, each in time order).
pub fn write_batch(fragments: &[Fragment], blocks: [&mut [f32]; 7]) {
    let [obs, action, reward, discount, next_obs, log_prob, end] = blocks;
    let mut at = [0usize; 7];
    for f in fragments {
        for (k, (dst, src)) in [
            (&mut *obs, &f.obs),
            (&mut *action, &f.action),
            (&mut *reward, &f.reward),
            (&mut *discount, &f.discount),
            (&mut *next_obs, &f.next_obs),
            (&mut *log_prob, &f.log_prob),
            (&mut *end, &f.end),
        ]
        .into_iter()
        .enumerate()
        {
            dst[at[k]..at[k] + src.len()].copy_from_slice(src);
            at[k] += src.len();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use armrl_proto::step_flags;

    /// Step `t` of `episode` of `actor`; its observation and reward carry `tag`.
    fn step(actor: u32, episode: u64, t: u32, last: bool, tag: f32) -> Step {
        let mut s = Step::zeroed();
        s.actor_id = actor;
        s.episode_id = episode;
        s.t = t;
        s.obs_dim = 2;
        s.action_dim = 1;
        s.flags =
            if t == 0 { step_flags::FIRST } else { 0 } | if last { step_flags::LAST } else { 0 };
        s.observation[..2].copy_from_slice(&[tag, -tag]);
        s.action[0] = tag / 10.0;
        s.reward = tag;
        s.discount = 1.0;
        s.log_prob = -tag;
        s.weights_version = 7;
        s
    }

    /// Episodes of `len` steps from `actors` actors, interleaved step by step; tag =
    /// 1000 · actor + 100 · episode + t.
    fn feed(q: &mut FragmentQueue, actors: u32, episodes: u64, len: u32) {
        for e in 0..episodes {
            for t in 0..=len {
                for a in 0..actors {
                    let tag = (1000 * a + 100 * e as u32 + t) as f32;
                    q.insert(&step(a, e, t, t == len, tag)).unwrap();
                }
            }
        }
    }

    #[test]
    fn fragments_hold_consecutive_transitions_of_one_actor_and_mark_episode_ends() {
        let mut q = FragmentQueue::new(4, 100, 2, 1);
        // Two actors, two episodes of 3 transitions each: 6 transitions per actor, one
        // whole fragment each (the rest open).
        feed(&mut q, 2, 2, 3);
        assert_eq!(q.ready(), 2);
        assert_eq!(q.open(), 2);
        let f = q.pop(2, 0).unwrap();
        for (k, frag) in f.iter().enumerate() {
            let a = frag.actor as f32 * 1000.0;
            // Rewards: t = 1, 2, 3 of episode 0, then t = 1 of episode 1.
            assert_eq!(
                frag.reward,
                vec![a + 1.0, a + 2.0, a + 3.0, a + 101.0],
                "{k}"
            );
            // s is the previous step's observation, s' this one's.
            assert_eq!(frag.obs[0], a);
            assert_eq!(frag.next_obs[0], a + 1.0);
            assert_eq!(frag.obs[6], a + 100.0, "episode 1 starts from its reset");
            assert_eq!(frag.end, vec![0.0, 0.0, 1.0, 0.0]);
            assert_eq!(frag.log_prob[0], -(a + 1.0));
        }
    }

    #[test]
    fn the_queue_never_hands_out_a_transition_twice_nor_loses_one() {
        let mut q = FragmentQueue::new(5, 1000, 2, 1);
        feed(&mut q, 3, 4, 12); // 3 actors × 4 episodes × 12 transitions = 144
        let mut seen = std::collections::HashSet::new();
        while let Some(f) = q.pop(1, 0) {
            for r in &f[0].reward {
                assert!(seen.insert(r.to_bits()), "transition {r} handed out twice");
            }
        }
        let c = q.counts();
        assert_eq!(c.transitions, 144);
        // Each actor has 48 transitions: 9 whole fragments and 3 left open.
        assert_eq!(c.fragments_out, 27);
        assert_eq!(seen.len(), 135);
        let open: usize = q.open.iter().map(Fragment::len).sum();
        assert_eq!(seen.len() + open, 144);
    }

    #[test]
    fn a_break_in_the_stream_ends_the_open_episode_without_linking_across_it() {
        let mut q = FragmentQueue::new(3, 10, 2, 1);
        q.insert(&step(0, 0, 0, false, 0.0)).unwrap();
        q.insert(&step(0, 0, 1, false, 1.0)).unwrap();
        // Step 2 is lost; step 3 cannot follow step 1.
        q.insert(&step(0, 0, 3, false, 3.0)).unwrap();
        q.insert(&step(0, 0, 4, false, 4.0)).unwrap();
        q.insert(&step(0, 0, 5, false, 5.0)).unwrap();
        let f = q.pop(1, 0).unwrap().remove(0);
        assert_eq!(f.reward, vec![1.0, 4.0, 5.0]);
        assert_eq!(f.end, vec![1.0, 0.0, 0.0]);
        assert_eq!(q.counts().breaks, 1);
    }

    #[test]
    fn fragments_older_than_the_learners_limit_are_dropped_and_counted() {
        let mut q = FragmentQueue::new(2, 10, 2, 1);
        feed(&mut q, 1, 1, 4); // versions 7: two fragments
        assert!(q.pop(1, 8).is_none());
        assert_eq!(q.counts().fragments_stale, 2);
        assert_eq!(q.ready(), 0);
    }

    #[test]
    fn a_full_queue_stops_the_actors_and_always_holds_a_batch_for_the_learner() {
        // Capacity = batch (2) + actors (3): fill with the actors' steps interleaved
        // while the credit allows, as the actors do; the learner can then always take a
        // batch, and taking it frees the actors.
        let (t, batch, actors) = (4usize, 2usize, 3u32);
        let mut q = FragmentQueue::new(t, batch + actors as usize, 2, 1);
        let mut clock = [0u32; 3];
        let mut taken = 0;
        for _round in 0..50 {
            let mut moved = false;
            for a in 0..actors {
                if q.insert_credit() > 0 {
                    let s = clock[a as usize];
                    q.insert(&step(a, 0, s, false, s as f32)).unwrap();
                    clock[a as usize] += 1;
                    moved = true;
                }
            }
            if !moved {
                // Everybody waits: the learner must be able to go on.
                let f = q.pop(batch, 0).expect("a full queue holds a batch");
                taken += f.len();
            }
        }
        assert!(taken >= 4, "the learner took {taken} fragments");
        assert!(q.ready() + q.open() <= batch + actors as usize);
    }

    #[test]
    fn a_batch_is_written_fragment_by_fragment_in_time_order() {
        let mut q = FragmentQueue::new(2, 10, 2, 1);
        feed(&mut q, 2, 1, 2);
        let f = q.pop(2, 0).unwrap();
        let (mut o, mut a, mut r, mut d, mut n, mut l, mut e) = (
            vec![0.0; 8],
            vec![0.0; 4],
            vec![0.0; 4],
            vec![0.0; 4],
            vec![0.0; 8],
            vec![0.0; 4],
            vec![0.0; 4],
        );
        write_batch(&f, [&mut o, &mut a, &mut r, &mut d, &mut n, &mut l, &mut e]);
        assert_eq!(r, vec![1.0, 2.0, 1001.0, 1002.0]);
        assert_eq!(e, vec![0.0, 1.0, 0.0, 1.0]);
        assert_eq!(&o[..4], &[0.0, -0.0, 1.0, -1.0]);
    }

    #[test]
    fn fragments_given_back_come_out_again_first_and_are_counted_once() {
        let mut q = FragmentQueue::new(2, 10, 2, 1);
        feed(&mut q, 1, 1, 6); // three fragments
        let first = q.pop(2, 0).unwrap();
        q.give_back(first.clone());
        assert_eq!(q.counts().fragments_out, 0);
        assert_eq!(q.pop(2, 0).unwrap(), first);
        assert_eq!(q.counts().fragments_out, 2);
        assert_eq!(q.ready(), 1);
    }

    #[test]
    fn a_queue_written_for_a_snapshot_reads_back_and_goes_on_alike() {
        let mut q = FragmentQueue::new(3, 10, 2, 1);
        feed(&mut q, 1, 1, 8); // two fragments ready, one open
        feed(&mut q, 4, 2, 2);
        // An episode under way: actor 5's tail.
        q.insert(&step(5, 9, 0, false, 1.0)).unwrap();
        q.insert(&step(5, 9, 1, false, 2.0)).unwrap();
        let _ = q.pop(1, 0).unwrap();
        let mut bytes = Vec::new();
        q.write_to(&mut bytes).unwrap();
        let mut back = FragmentQueue::new(3, 10, 2, 1);
        back.read_from(&mut bytes.as_slice()).unwrap();
        assert_eq!(back.counts(), q.counts());
        assert_eq!((back.ready(), back.open()), (q.ready(), q.open()));
        // Both take the same next steps into the same fragments.
        for q in [&mut q, &mut back] {
            q.insert(&step(5, 9, 2, true, 3.0)).unwrap();
            feed(q, 1, 1, 12);
        }
        assert_eq!(back.counts(), q.counts());
        while let Some(f) = q.pop(1, 0) {
            assert_eq!(back.pop(1, 0), Some(f));
        }
        assert_eq!(back.pop(1, 0), None);
        // Another shape, a truncated queue and a larger one than the run allows are refused.
        let mut other = FragmentQueue::new(4, 10, 2, 1);
        assert!(other.read_from(&mut bytes.as_slice()).is_err());
        let mut short = FragmentQueue::new(3, 10, 2, 1);
        let err = short.read_from(&mut &bytes[..bytes.len() - 3]).unwrap_err();
        assert!(err.contains("truncated"), "{err}");
        let mut small = FragmentQueue::new(3, 1, 2, 1);
        let err = small.read_from(&mut bytes.as_slice()).unwrap_err();
        assert!(err.contains("queue_fragments"), "{err}");
    }
}
