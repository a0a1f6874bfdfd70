//! The environment interface (dm_env's shape) and the tasks.
//!
//! A transition carries `discount` (0 at a terminal state, 1 otherwise, including at
//! truncation by the time limit), never a bare `done`.

pub mod probe;
pub mod pusher;
pub mod reacher;
pub mod scene;
pub mod scripted;
pub mod view;
pub mod world;

use crate::robot::RobotModel;
use armrl_proto::EnvSpec;

/// A configuration value out of range, named by its key below the task's section.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {expected}")]
pub struct InvalidValue {
    /// Dotted key below the task's section, e.g. `control_hz`.
    pub key: &'static str,
    /// The value given.
    pub value: String,
    /// What is allowed.
    pub expected: String,
}

/// SplitMix64: a well-mixed 64-bit hash, for deriving seeds.
pub fn mix_seed(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Below this smallest singular value of the end-effector Jacobian a configuration counts as
/// near-singular in the metrics.
pub const NEAR_SINGULAR_SIGMA: f32 = 0.02;

/// The most joints an arm task counts limit steps of one by one (the Panda has 7).
pub const MAX_ARM_JOINTS: usize = 8;

/// An episode's counts of steps that ended with a joint within a margin of a position
/// limit, or near a singular configuration: the metrics every arm task reports.
#[derive(Debug, Clone, Copy, Default)]
pub struct LimitCounts {
    /// Steps with some joint within the margin of a limit.
    pub joint_limit_steps: u32,
    /// Steps with the Jacobian's smallest singular value below [`NEAR_SINGULAR_SIGMA`].
    pub near_singular_steps: u32,
    /// Per joint (the model's order, first [`MAX_ARM_JOINTS`]): steps within the margin of
    /// its lower and of its upper limit.
    pub per_joint: [[u32; 2]; MAX_ARM_JOINTS],
}

impl LimitCounts {
    /// Counts joint positions `q` of `model`, a joint counting as at a limit within
    /// `margin_rad` of it.
    pub fn count(&mut self, model: &RobotModel, q: &[f32], margin_rad: f32) {
        let mut any = false;
        for (i, (q, j)) in q.iter().zip(&model.joints).enumerate() {
            let (lower, upper) = (*q < j.lower + margin_rad, *q > j.upper - margin_rad);
            any |= lower || upper;
            if let Some(counts) = self.per_joint.get_mut(i) {
                counts[0] += u32::from(lower);
                counts[1] += u32::from(upper);
            }
        }
        self.joint_limit_steps += u32::from(any);
        let (jac, _) = model.chain.jacobian(q);
        if jac.svd(false, false).singular_values.min() < NEAR_SINGULAR_SIGMA {
            self.near_singular_steps += 1;
        }
    }
}

/// Where a time step is in its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepType {
    /// The first step: observation only.
    First,
    /// A step inside the episode.
    Mid,
    /// The last step (terminal if discount is 0, truncated if 1).
    Last,
}

/// What `reset` and `step` return.
#[derive(Debug, Clone, Copy)]
pub struct TimeStep<'a> {
    /// Position in the episode.
    pub step_type: StepType,
    /// Reward for the action that led here (0 on the first step).
    pub reward: f32,
    /// Discount of this step.
    pub discount: f32,
    /// The observation.
    pub observation: &'a [f32],
}

/// Task metrics of the episode so far.
#[derive(Debug, Clone, Copy, Default)]
pub struct EpisodeMetrics {
    /// The task's distance, metres: object to goal (pusher), end-effector to target
    /// (reacher).
    pub task_distance_m: f32,
    /// Steps of the episode so far that ended with a joint at (within the margin of) a
    /// position limit.
    pub joint_limit_steps: u32,
    /// The same per joint and limit: steps at the lower and at the upper limit of the
    /// task's joints (their order in [`Env::joints`], first [`MAX_ARM_JOINTS`]).
    pub joint_limit_steps_per_joint: [[u32; 2]; MAX_ARM_JOINTS],
    /// Steps that ended near a singular configuration (smallest singular value of the
    /// end-effector Jacobian below 0.02).
    pub near_singular_steps: u32,
    /// Steps of the episode so far.
    pub steps: u32,
    /// Times the end-effector left its safety box (tasks with one).
    pub box_exits: u32,
}

/// An episodic environment with actions in [-1, 1].
pub trait Env {
    /// Shapes.
    fn spec(&self) -> EnvSpec;
    /// Starts an episode whose randomness is fixed by `seed`.
    fn reset(&mut self, seed: u64) -> TimeStep<'_>;
    /// Applies `action` (each component in [-1, 1]; values outside are clipped) for one
    /// control period.
    fn step(&mut self, action: &[f32]) -> TimeStep<'_>;
    /// Metrics of the current episode.
    fn metrics(&self) -> EpisodeMetrics;
    /// Control period, seconds.
    fn control_dt_s(&self) -> f32;
    /// The arm's joints whose limits [`EpisodeMetrics`] counts, in its order (names and
    /// limits from the URDF). Empty for an env without an arm model.
    fn joints(&self) -> &[crate::robot::JointInfo] {
        &[]
    }
    /// The camera frame of the last observation (RGB, row-major), for visual tasks.
    fn image(&self) -> Option<&[u8]> {
        None
    }
    /// The last camera frame (RGB, row-major) with its width and height, whether or not
    /// the policy sees it (the reacher renders it for its reward either way).
    fn camera(&self) -> Option<(&[u8], u32, u32)> {
        None
    }
    /// Everything a viewer draws of the current instant (see [`scene::Scene`]).
    fn scene(&self) -> scene::Scene {
        self.scene_with(true)
    }
    /// The scene; without `shapes`, only what moves from step to step: the frames' poses
    /// and the joint states (a recording sends the shapes with an episode's first frame).
    fn scene_with(&self, shapes: bool) -> scene::Scene {
        let mut scene = scene::Scene::default();
        self.scene_into(&mut scene, shapes);
        scene
    }
    /// [`Self::scene_with`] into `scene`, in place: the frames and joints kept from the
    /// last instant are filled without allocating (a recording actor calls it at every
    /// step).
    fn scene_into(&self, scene: &mut scene::Scene, shapes: bool);
    /// The terms of the last step's reward, by name (they sum to the reward).
    fn reward_terms(&self) -> Vec<(&'static str, f32)> {
        Vec::new()
    }
}

/// The action [`rollout_digest`] applies at step `t` (0 the first) to component `i`: a
/// fixed pattern over k/5 − 1 for k in 0..=10, computed in f32 so that any language
/// computing it with IEEE arithmetic gets the same bits (the Python package's test does).
pub fn digest_action(t: u32, i: usize) -> f32 {
    ((t as usize * 7 + i * 3) % 11) as f32 / 5.0 - 1.0
}

/// FNV-1a, 64 bits, over `bytes`, continuing from `hash` (start from [`FNV_OFFSET`]).
pub fn fnv1a(mut hash: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        hash = (hash ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    hash
}

/// The start of an FNV-1a hash.
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// A fingerprint of one episode: `env` reset with `seed`, then stepped with
/// [`digest_action`] until the episode ends or `max_steps` steps were taken; FNV-1a over
/// every observation (f32, little-endian), camera frame (if the task has one) and reward.
/// Returns the hash and the steps taken: the same seed gives the same episode, bit for bit,
/// through any binding of the env.
pub fn rollout_digest(env: &mut dyn Env, seed: u64, max_steps: u32) -> (u64, u32) {
    fn absorb(mut h: u64, observation: &[f32], image: Option<&[u8]>, reward: f32) -> u64 {
        for x in observation {
            h = fnv1a(h, &x.to_le_bytes());
        }
        h = fnv1a(h, image.unwrap_or_default());
        fnv1a(h, &reward.to_le_bytes())
    }
    let action_dim = env.spec().action_dim;
    let (observation, reward) = {
        let ts = env.reset(seed);
        (ts.observation.to_vec(), ts.reward)
    };
    let mut hash = absorb(FNV_OFFSET, &observation, env.image(), reward);
    let mut action = vec![0.0; action_dim];
    let mut steps = 0;
    while steps < max_steps {
        for (i, a) in action.iter_mut().enumerate() {
            *a = digest_action(steps, i);
        }
        let (observation, reward, last) = {
            let ts = env.step(&action);
            (
                ts.observation.to_vec(),
                ts.reward,
                ts.step_type == StepType::Last,
            )
        };
        hash = absorb(hash, &observation, env.image(), reward);
        steps += 1;
        if last {
            break;
        }
    }
    (hash, steps)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_digest_pattern_stays_in_the_action_range_and_varies() {
        let values: Vec<f32> = (0..40).map(|t| digest_action(t, 1)).collect();
        assert!(values.iter().all(|a| (-1.0..=1.0).contains(a)));
        assert!(values.contains(&-1.0) && values.contains(&1.0));
        assert_ne!(digest_action(0, 0), digest_action(0, 1));
    }

    #[test]
    fn a_digest_repeats_for_a_seed_and_changes_with_it() {
        let mut env = pusher::Pusher::new(&pusher::PusherConfig::default()).unwrap();
        let a = rollout_digest(&mut env, 5, 30);
        assert_eq!(a.1, 30);
        assert_eq!(rollout_digest(&mut env, 5, 30), a);
        assert_ne!(rollout_digest(&mut env, 6, 30).0, a.0);
        // FNV-1a's published test vector.
        assert_eq!(fnv1a(FNV_OFFSET, b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
