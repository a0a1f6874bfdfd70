//! The experiment file: each crate's config section composed into one tree, parsed once
//! (unknown keys refused), validated once, and resolved (relative paths made absolute) into
//! the form every role reads from the run directory.

use armrl_proto::Algorithm;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

/// How the supervisor restarts a role that dies (exits with an error, is killed by a
/// signal, or stops sending heartbeats).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartPolicy {
    /// Restarts of each process of the role over the run; one more death fails the run
    /// (`0`: the first death does).
    pub max_restarts: u32,
    /// Wait before the first restart, s; each further restart of the same process waits
    /// twice as long as the one before.
    pub backoff_s: f64,
    /// Longest wait, s.
    pub backoff_max_s: f64,
}

impl RestartPolicy {
    const fn new(max_restarts: u32) -> Self {
        Self {
            max_restarts,
            backoff_s: 1.0,
            backoff_max_s: 30.0,
        }
    }

    /// The wait before restart number `n` (1-based).
    pub fn backoff(&self, n: u32) -> std::time::Duration {
        let s = self.backoff_s * 2f64.powi(n.saturating_sub(1).min(30) as i32);
        std::time::Duration::from_secs_f64(s.min(self.backoff_max_s))
    }
}

impl Default for RestartPolicy {
    fn default() -> Self {
        Self::new(3)
    }
}

/// Restart policies per role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartConfig {
    /// Each actor: restarted with its id, new episode seeds, the rest of its budget
    /// (default: `max_restarts: 3`).
    pub actor: RestartPolicy,
    /// The learner: restarted from its newest checkpoint, weights versions going on from
    /// the newest published (default: `max_restarts: 3`).
    pub learner: RestartPolicy,
    /// Replay: restarted from its newest snapshot (`replay.snapshot_every_s`); the steps
    /// inserted since are lost and counted (default: `max_restarts: 3`).
    pub replay: RestartPolicy,
    /// The recorder: restarted into a new segment, `run-<k>.mcap` (default:
    /// `max_restarts: 3`; a recorder that dies past its limit ends the recording, not the
    /// run).
    pub recorder: RestartPolicy,
}

impl Default for RestartConfig {
    fn default() -> Self {
        Self {
            actor: RestartPolicy::new(3),
            learner: RestartPolicy::new(3),
            replay: RestartPolicy::new(3),
            recorder: RestartPolicy::new(3),
        }
    }
}

/// Supervisor settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    /// Seconds between progress lines (default: `1.0`).
    pub progress_interval_s: f64,
    /// Seconds all roles together get to stop cleanly (final checkpoint, replay snapshot,
    /// recording finished) before what is left is killed (default: `10.0`).
    pub stop_timeout_s: f64,
    /// Seconds to wait for replay (and the recorder) to come up (default: `30.0`).
    pub start_timeout_s: f64,
    /// A role whose heartbeats stop for this long is hung: it is killed and treated as
    /// dead (default: `30.0`; `0`: never). Longer than one learner update must take.
    pub heartbeat_timeout_s: f64,
    /// What happens when a role dies.
    pub restart: RestartConfig,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            progress_interval_s: 1.0,
            stop_timeout_s: 10.0,
            start_timeout_s: 30.0,
            heartbeat_timeout_s: 30.0,
            restart: RestartConfig::default(),
        }
    }
}

/// One experiment: what `armrl train` reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// Name; the run directory is `<runs-dir>/<experiment>/<timestamp>/`.
    pub experiment: String,
    /// Seed of everything random in the run (default: `0`).
    #[serde(default)]
    pub seed: u64,
    /// Env steps to take, summed over all actors; the run stops when they are done.
    pub total_env_steps: u64,
    /// Actor processes.
    #[serde(default)]
    pub actors: armrl_actor::Config,
    /// The task.
    #[serde(default)]
    pub env: armrl_actor::EnvConfig,
    /// The replay service.
    #[serde(default)]
    pub replay: armrl_replay::Config,
    /// The learner.
    #[serde(default)]
    pub learner: armrl_learner::Config,
    /// The supervisor.
    #[serde(default)]
    pub supervisor: SupervisorConfig,
    /// What `run.mcap` records.
    #[serde(default)]
    pub record: armrl_actor::RecordConfig,
}

/// A refused experiment file: names the file, the line (when known) and the key.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// The file.
    pub file: PathBuf,
    /// 1-based line of the offending key, when it could be found.
    pub line: Option<usize>,
    /// Dotted key, e.g. `replay.capacity` (empty for a syntax error).
    pub key: String,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if self.key.is_empty() {
            write!(f, ": {}", self.message)
        } else {
            write!(f, ": {}: {}", self.key, self.message)
        }
    }
}

impl std::error::Error for ConfigError {}

/// The 1-based line where the dotted `key` is defined in a block-style YAML text.
pub fn locate_key(text: &str, key: &str) -> Option<usize> {
    let path: Vec<&str> = key.split('.').collect();
    let mut stack: Vec<(usize, String)> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = raw.split(" #").next().unwrap_or("");
        let trimmed = line.trim_start();
        if trimmed.is_empty() || trimmed.starts_with('#') || trimmed.starts_with('-') {
            continue;
        }
        let Some((k, _)) = trimmed.split_once(':') else {
            continue;
        };
        let indent = line.len() - trimmed.len();
        while stack.last().is_some_and(|(i, _)| *i >= indent) {
            stack.pop();
        }
        stack.push((indent, k.trim().trim_matches(['"', '\'']).to_string()));
        if stack.len() == path.len() && stack.iter().zip(&path).all(|((_, a), b)| a == b) {
            return Some(n + 1);
        }
    }
    None
}

impl Experiment {
    /// Parses and validates `path`; relative paths inside are resolved against its folder.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: path.to_path_buf(),
            line: None,
            key: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        Self::from_text(&text, path)
    }

    /// Parses and validates YAML text that came from `path`.
    pub fn from_text(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let mut exp: Experiment = serde_saphyr::from_str(text).map_err(|e| ConfigError {
            file: path.to_path_buf(),
            line: None,
            key: String::new(),
            message: e.to_string(),
        })?;
        exp.validate().map_err(|(key, message)| ConfigError {
            file: path.to_path_buf(),
            line: locate_key(text, &key).or_else(|| {
                // A default that conflicts: point at the section that would set it.
                key.rsplit_once('.')
                    .and_then(|(section, _)| locate_key(text, section))
            }),
            key,
            message,
        })?;
        // A PPO run's resolved config lists every PPO setting.
        if exp.learner.algorithm == Algorithm::Ppo && exp.learner.ppo.is_none() {
            exp.learner.ppo = Some(Default::default());
        }
        let file = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        let base = file.parent().unwrap_or(Path::new("/")).to_path_buf();
        for urdf in [&mut exp.env.pusher.urdf, &mut exp.env.reacher.urdf] {
            if let Some(u) = urdf.as_ref()
                && u.is_relative()
            {
                *urdf = Some(base.join(u));
            }
        }
        Ok(exp)
    }

    /// Range and consistency checks; the error is (dotted key, message).
    pub fn validate(&self) -> Result<(), (String, String)> {
        fn fail<T>(key: &str, message: String) -> Result<T, (String, String)> {
            Err((key.to_string(), message))
        }
        let name_ok = !self.experiment.is_empty()
            && self.experiment.len() <= 64
            && self
                .experiment
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !name_ok {
            return fail(
                "experiment",
                format!(
                    "{:?} must be 1 to 64 letters, digits, '-' or '_' (it names the run directory)",
                    self.experiment
                ),
            );
        }
        if self.total_env_steps == 0 {
            return fail("total_env_steps", "must be at least 1".into());
        }
        let a = &self.actors;
        if a.count == 0 || a.count > armrl_proto::MAX_ACTORS {
            return fail(
                "actors.count",
                format!(
                    "{} is out of range 1..={}",
                    a.count,
                    armrl_proto::MAX_ACTORS
                ),
            );
        }
        if !(a.replay_timeout_s.is_finite() && a.replay_timeout_s > 0.0) {
            return fail(
                "actors.replay_timeout_s",
                format!("{} must be > 0", a.replay_timeout_s),
            );
        }

        let r = &self.supervisor.restart;
        for (role, p) in [
            ("actor", &r.actor),
            ("learner", &r.learner),
            ("replay", &r.replay),
            ("recorder", &r.recorder),
        ] {
            for (key, v) in [
                ("backoff_s", p.backoff_s),
                ("backoff_max_s", p.backoff_max_s),
            ] {
                if !(v.is_finite() && (0.0..=3600.0).contains(&v)) {
                    return fail(
                        &format!("supervisor.restart.{role}.{key}"),
                        format!("{v} is out of range 0..=3600"),
                    );
                }
            }
        }
        if self.record.actors > a.count {
            return fail(
                "record.actors",
                format!(
                    "{} is more than the run's {} actors (actors.count)",
                    self.record.actors, a.count
                ),
            );
        }

        self.validate_algorithm()?;
        let l = &self.learner;
        if l.batch_size == 0 || l.batch_size > 65_536 {
            return fail(
                "learner.batch_size",
                format!("{} is out of range 1..=65536", l.batch_size),
            );
        }
        if l.hidden.is_empty() || l.hidden.iter().any(|&h| h == 0 || h > 65_536) {
            return fail(
                "learner.hidden",
                format!(
                    "{:?} must list 1 or more layer widths in 1..=65536",
                    l.hidden
                ),
            );
        }
        if !(0.0..=1.0).contains(&l.gamma) {
            return fail(
                "learner.gamma",
                format!("{} is out of range [0, 1]", l.gamma),
            );
        }
        if !(l.tau > 0.0 && l.tau <= 1.0) {
            return fail("learner.tau", format!("{} is out of range (0, 1]", l.tau));
        }
        for (key, lr) in [
            ("learner.actor_lr", l.actor_lr),
            ("learner.critic_lr", l.critic_lr),
            ("learner.alpha_lr", l.alpha_lr),
        ] {
            if !(lr.is_finite() && lr > 0.0 && lr < 1.0) {
                return fail(key, format!("{lr} is out of range (0, 1)"));
            }
        }
        if !(l.init_alpha.is_finite() && l.init_alpha > 0.0) {
            return fail(
                "learner.init_alpha",
                format!("{} must be > 0", l.init_alpha),
            );
        }
        if l.target_entropy.is_some_and(|h| !h.is_finite()) {
            return fail(
                "learner.target_entropy",
                "must be a finite number or null".into(),
            );
        }
        let [lo, hi] = l.log_std_bounds;
        if !(lo.is_finite() && hi.is_finite() && lo < hi && hi <= 10.0 && lo >= -30.0) {
            return fail(
                "learner.log_std_bounds",
                format!("[{lo}, {hi}] must be finite with -30 <= min < max <= 10"),
            );
        }
        let e = &l.encoder;
        if e.channels == 0 || e.channels > 1024 {
            return fail(
                "learner.encoder.channels",
                format!("{} is out of range 1..=1024", e.channels),
            );
        }
        if e.kernel == 0 || e.kernel > 15 {
            return fail(
                "learner.encoder.kernel",
                format!("{} is out of range 1..=15", e.kernel),
            );
        }
        if e.strides.is_empty()
            || e.strides.len() > 16
            || e.strides.iter().any(|&s| s == 0 || s > 8)
        {
            return fail(
                "learner.encoder.strides",
                format!("{:?} must list 1 to 16 strides in 1..=8", e.strides),
            );
        }
        if e.tau.is_some_and(|t| !(t > 0.0 && t <= 1.0)) {
            return fail(
                "learner.encoder.tau",
                format!(
                    "{:?} is out of range (0, 1] (or null for learner.tau)",
                    e.tau
                ),
            );
        }
        if l.threads == 0 || l.threads > 256 {
            return fail(
                "learner.threads",
                format!("{} is out of range 1..=256", l.threads),
            );
        }
        for (key, n) in [
            ("learner.publish_weights_every", l.publish_weights_every),
            ("learner.stats_every", l.stats_every),
            ("learner.checkpoint_every", l.checkpoint_every),
        ] {
            if n == 0 {
                return fail(key, "must be at least 1".into());
            }
        }

        let r = &self.replay;
        if r.capacity < l.batch_size.max(2) || r.capacity > 100_000_000 {
            return fail(
                "replay.capacity",
                format!(
                    "{} must be at least learner.batch_size ({}) and at most 100000000",
                    r.capacity, l.batch_size
                ),
            );
        }
        if r.min_size_to_sample == 0 || r.min_size_to_sample > r.capacity as u64 {
            return fail(
                "replay.min_size_to_sample",
                format!(
                    "{} must be in 1..=replay.capacity ({})",
                    r.min_size_to_sample, r.capacity
                ),
            );
        }
        if r.min_size_to_sample > self.total_env_steps && l.algorithm == Algorithm::Sac {
            return fail(
                "replay.min_size_to_sample",
                format!(
                    "{} exceeds total_env_steps ({}): the learner would never start",
                    r.min_size_to_sample, self.total_env_steps
                ),
            );
        }
        if !(r.samples_per_insert.is_finite() && r.samples_per_insert > 0.0) {
            return fail(
                "replay.samples_per_insert",
                format!("{} must be > 0", r.samples_per_insert),
            );
        }
        let band = l.batch_size as f64 + r.samples_per_insert;
        if !(r.error_buffer.is_finite() && r.error_buffer >= band) {
            return fail(
                "replay.error_buffer",
                format!(
                    "{} must be at least learner.batch_size + replay.samples_per_insert ({band}), or the rate limiter can block both actors and learner",
                    r.error_buffer
                ),
            );
        }
        if r.frame_stack == 0 || r.frame_stack > 16 {
            return fail(
                "replay.frame_stack",
                format!("{} is out of range 1..=16", r.frame_stack),
            );
        }
        if r.n_step == 0 || r.n_step > 100 {
            return fail(
                "replay.n_step",
                format!("{} is out of range 1..=100", r.n_step),
            );
        }
        if r.step_buffer == 0 || r.step_buffer > 1 << 20 {
            return fail(
                "replay.step_buffer",
                format!("{} is out of range 1..=1048576", r.step_buffer),
            );
        }

        self.env.pusher.validate().map_err(|e| {
            (
                format!("env.pusher.{}", e.key),
                format!("{} {}", e.value, e.expected),
            )
        })?;
        self.env.reacher.validate().map_err(|e| {
            (
                format!("env.reacher.{}", e.key),
                format!("{} {}", e.value, e.expected),
            )
        })?;
        if self.env.task == armrl_actor::Task::Reacher
            && self.env.reacher.observation == armrl_actor::env::reacher::Observation::Image
        {
            // The encoder must leave pixels of the image the reacher renders.
            let r = &self.env.reacher;
            let shape = armrl_learner::network::EncoderShape::new(
                &l.encoder.conv(),
                armrl_proto::FrameShape {
                    width: r.image_width as usize,
                    height: r.image_height as usize,
                    channels: 3,
                },
                self.replay.frame_stack,
            );
            if shape.output_size().is_none() {
                return fail(
                    "learner.encoder.strides",
                    format!(
                        "{:?} with {}x{} kernels leave no pixels of the {}x{} image (env.reacher.image_width/image_height); use fewer layers, smaller strides or a larger image",
                        l.encoder.strides,
                        l.encoder.kernel,
                        l.encoder.kernel,
                        r.image_width,
                        r.image_height
                    ),
                );
            }
        }

        let s = &self.supervisor;
        for (key, v) in [
            ("supervisor.progress_interval_s", s.progress_interval_s),
            ("supervisor.stop_timeout_s", s.stop_timeout_s),
            ("supervisor.start_timeout_s", s.start_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return fail(key, format!("{v} must be > 0"));
            }
        }
        if !(s.heartbeat_timeout_s.is_finite() && s.heartbeat_timeout_s >= 0.0) {
            return fail(
                "supervisor.heartbeat_timeout_s",
                format!(
                    "{} must be >= 0 (0: no hang detection)",
                    s.heartbeat_timeout_s
                ),
            );
        }
        Ok(())
    }

    /// Transitions per batch the learner asks replay for: SAC's `batch_size`, PPO's whole
    /// batch of fragments.
    pub fn learner_batch(&self) -> usize {
        match self.learner.algorithm {
            Algorithm::Sac => self.learner.batch_size,
            Algorithm::Ppo => {
                let p = self.learner.ppo();
                p.fragment_steps * p.fragments_per_batch
            }
        }
    }

    /// The learner's updates over the run. SAC: replay's rate limiter lets it sample
    /// `samples_per_insert` transitions per step inserted past `min_size_to_sample`. PPO:
    /// every batch's epochs of minibatches.
    pub fn planned_updates(&self) -> u64 {
        if self.learner.algorithm == Algorithm::Ppo {
            return armrl_learner::ppo_service::planned_updates(
                &self.learner.ppo(),
                self.total_env_steps,
            );
        }
        let steps = self
            .total_env_steps
            .saturating_sub(self.replay.min_size_to_sample);
        (steps as f64 * self.replay.samples_per_insert / self.learner.batch_size as f64) as u64
    }

    /// Checks of `learner.algorithm` and its settings: each algorithm's keys in its own
    /// place, PPO's ranges, and the fragment sizes against the episode and the queue.
    fn validate_algorithm(&self) -> Result<(), (String, String)> {
        let fail = |key: &str, message: String| Err((key.to_string(), message));
        let l = &self.learner;
        match l.algorithm {
            Algorithm::Sac => {
                if l.ppo.is_some() {
                    return fail(
                        "learner.ppo",
                        "is PPO's section, and learner.algorithm is sac: set `algorithm: ppo` or remove the section".into(),
                    );
                }
                return Ok(());
            }
            Algorithm::Ppo => {}
        }
        // SAC's settings mean nothing to PPO: refuse them rather than ignore them.
        let sac = armrl_learner::Config::default();
        let sac_keys: [(&str, bool); 10] = [
            ("hidden", l.hidden != sac.hidden),
            ("batch_size", l.batch_size != sac.batch_size),
            ("tau", l.tau != sac.tau),
            ("actor_lr", l.actor_lr != sac.actor_lr),
            ("critic_lr", l.critic_lr != sac.critic_lr),
            ("alpha_lr", l.alpha_lr != sac.alpha_lr),
            ("init_alpha", l.init_alpha != sac.init_alpha),
            ("target_entropy", l.target_entropy.is_some()),
            ("log_std_bounds", l.log_std_bounds != sac.log_std_bounds),
            (
                "policy_average_updates",
                l.policy_average_updates != sac.policy_average_updates,
            ),
        ];
        if let Some((key, _)) = sac_keys.iter().find(|(_, set)| *set) {
            return fail(
                &format!("learner.{key}"),
                "is a SAC setting, and learner.algorithm is ppo: PPO's settings are under learner.ppo".into(),
            );
        }
        let replay = armrl_replay::Config::default();
        for (key, set) in [
            ("n_step", self.replay.n_step != replay.n_step),
            (
                "samples_per_insert",
                self.replay.samples_per_insert != replay.samples_per_insert,
            ),
        ] {
            if set {
                return fail(
                    &format!("replay.{key}"),
                    "is a setting of SAC's uniform table, and learner.algorithm is ppo (its queue table is sized by replay.queue_fragments)".into(),
                );
            }
        }
        if self.actors.learning_starts != 0 {
            return fail(
                "actors.learning_starts",
                format!(
                    "{} must be 0 with learner.algorithm ppo: PPO acts with its policy from the first step (each step carries the policy's log-probability)",
                    self.actors.learning_starts
                ),
            );
        }
        let visual = self.env.task == armrl_actor::Task::Reacher
            && self.env.reacher.observation == armrl_actor::env::reacher::Observation::Image;
        if visual {
            return fail(
                "learner.algorithm",
                "ppo learns from state observations; env.reacher.observation is image (use sac, or observation: state)".into(),
            );
        }
        let p = l.ppo();
        let key = |k: &str| format!("learner.ppo.{k}");
        if p.hidden.is_empty() || p.hidden.iter().any(|&h| h == 0 || h > 65_536) {
            return fail(
                &key("hidden"),
                format!(
                    "{:?} must list 1 or more layer widths in 1..=65536",
                    p.hidden
                ),
            );
        }
        let unit = |v: f32| v.is_finite() && (0.0..=1.0).contains(&v);
        if !(p.clip_epsilon.is_finite() && p.clip_epsilon > 0.0 && p.clip_epsilon < 1.0) {
            return fail(
                &key("clip_epsilon"),
                format!("{} is out of range (0, 1)", p.clip_epsilon),
            );
        }
        if !(p.kl_beta.is_finite() && (0.0..=100.0).contains(&p.kl_beta)) {
            return fail(
                &key("kl_beta"),
                format!("{} is out of range [0, 100]", p.kl_beta),
            );
        }
        for (k, v) in [
            ("gae_lambda", p.gae_lambda),
            ("entropy_coef", p.entropy_coef),
        ] {
            if !unit(v) {
                return fail(&key(k), format!("{v} is out of range [0, 1]"));
            }
        }
        if !(p.value_coef.is_finite() && p.value_coef > 0.0 && p.value_coef <= 100.0) {
            return fail(
                &key("value_coef"),
                format!("{} is out of range (0, 100]", p.value_coef),
            );
        }
        if !(p.lr.is_finite() && p.lr > 0.0 && p.lr <= 1.0) {
            return fail(&key("lr"), format!("{} is out of range (0, 1]", p.lr));
        }
        if !(p.init_log_std.is_finite() && (-5.0..=2.0).contains(&p.init_log_std)) {
            return fail(
                &key("init_log_std"),
                format!("{} is out of range [-5, 2]", p.init_log_std),
            );
        }
        for (k, v) in [
            ("epochs", p.epochs),
            ("fragments_per_batch", p.fragments_per_batch),
            ("fragment_steps", p.fragment_steps),
            ("minibatch_size", p.minibatch_size),
        ] {
            if v == 0 {
                return fail(&key(k), "must be at least 1".into());
            }
        }
        if p.max_policy_lag == 0 {
            return fail(
                &key("max_policy_lag"),
                "must be at least 1 (actors act with the weights the learner published last)"
                    .into(),
            );
        }
        let episode = match self.env.task {
            armrl_actor::Task::Pusher => self.env.pusher.episode_steps,
            armrl_actor::Task::Reacher => self.env.reacher.episode_steps,
        } as usize;
        if p.fragment_steps > episode {
            return fail(
                &key("fragment_steps"),
                format!(
                    "{} is longer than an episode ({episode} steps, env.{}.episode_steps)",
                    p.fragment_steps,
                    match self.env.task {
                        armrl_actor::Task::Pusher => "pusher",
                        armrl_actor::Task::Reacher => "reacher",
                    }
                ),
            );
        }
        let batch = p.fragment_steps * p.fragments_per_batch;
        if batch > 1_000_000 {
            return fail(
                &key("fragments_per_batch"),
                format!(
                    "{} fragments of {} steps make a batch of {batch} transitions, more than 1000000",
                    p.fragments_per_batch, p.fragment_steps
                ),
            );
        }
        if p.minibatch_size > batch {
            return fail(
                &key("minibatch_size"),
                format!(
                    "{} is larger than a batch ({batch} transitions: fragments_per_batch × fragment_steps)",
                    p.minibatch_size
                ),
            );
        }
        let need = p.fragments_per_batch + self.actors.count;
        if self.replay.queue_fragments < need {
            return fail(
                "replay.queue_fragments",
                format!(
                    "{} is smaller than learner.ppo.fragments_per_batch + actors.count ({need}): a full queue must hold a whole batch beside one open fragment per actor",
                    self.replay.queue_fragments
                ),
            );
        }
        if self.total_env_steps < batch as u64 {
            return fail(
                "total_env_steps",
                format!(
                    "{} is less than one PPO batch ({batch} transitions): the learner would never update",
                    self.total_env_steps
                ),
            );
        }
        Ok(())
    }

    /// Env steps actor `id` takes: the budget split as evenly as possible.
    pub fn actor_budget(&self, id: usize) -> u64 {
        let n = self.actors.count as u64;
        self.total_env_steps / n + u64::from((id as u64) < self.total_env_steps % n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str =
        "experiment: t\ntotal_env_steps: 1000\nreplay:\n  min_size_to_sample: 100\n";

    fn parse(text: &str) -> Result<Experiment, ConfigError> {
        Experiment::from_text(text, Path::new("exp.yaml"))
    }

    /// Every experiment file of the repository, mutated: each is accepted or refused with
    /// an error naming the file, never a panic.
    #[test]
    fn mutated_experiment_files_are_refused_or_accepted_never_a_panic() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
            .collect();
        files.sort();
        assert!(files.len() >= 5, "{files:?}");
        let (mut ok, mut refused) = (0, 0);
        for (i, file) in files.iter().enumerate() {
            let text = std::fs::read_to_string(file).unwrap();
            assert!(parse(&text).is_ok(), "{} must be valid", file.display());
            for (k, m) in armrl_actor::mutate::mutations(&text, i as u64, 200)
                .iter()
                .enumerate()
            {
                match std::panic::catch_unwind(|| parse(m)) {
                    Ok(Ok(_)) => ok += 1,
                    Ok(Err(e)) => {
                        refused += 1;
                        assert!(e.to_string().starts_with("exp.yaml"), "{e}");
                    }
                    Err(_) => panic!(
                        "{}: mutation {k} made the loader panic:\n{m}",
                        file.display()
                    ),
                }
            }
        }
        assert!(ok > 0 && refused > 0, "{ok} accepted, {refused} refused");
    }

    #[test]
    fn a_minimal_file_takes_the_documented_defaults() {
        let e = parse(MINIMAL).unwrap();
        assert_eq!(e.learner.batch_size, 256);
        assert_eq!(e.actors.count, 2);
        assert_eq!(e.actor_budget(0) + e.actor_budget(1), 1000);
    }

    #[test]
    fn budgets_split_the_total_exactly() {
        let mut e = parse(MINIMAL).unwrap();
        e.actors.count = 3;
        e.total_env_steps = 1001;
        assert_eq!((0..3).map(|i| e.actor_budget(i)).sum::<u64>(), 1001);
    }

    #[test]
    fn an_unknown_key_is_refused_with_its_name_and_line() {
        let err =
            parse("experiment: t\ntotal_env_steps: 100000\nreplay:\n  capacty: 5\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.starts_with("exp.yaml"), "{msg}");
        assert!(msg.contains("capacty"), "{msg}");
        assert!(msg.contains('4'), "{msg}");
    }

    #[test]
    fn an_encoder_too_deep_for_the_image_is_refused_with_both_keys() {
        let yaml = "experiment: t\ntotal_env_steps: 100000\nenv:\n  task: reacher\n  reacher:\n    observation: image\n    image_width: 16\n    image_height: 9\nlearner:\n  encoder:\n    strides: [2, 2, 2, 1]\n";
        let msg = parse(yaml).unwrap_err().to_string();
        assert!(
            msg.contains("learner.encoder.strides") && msg.contains("16x9"),
            "{msg}"
        );
        let msg = parse(
            "experiment: t\ntotal_env_steps: 100000\nlearner:\n  encoder:\n    strides: []\n",
        )
        .unwrap_err()
        .to_string();
        assert!(msg.contains("learner.encoder.strides"), "{msg}");
    }

    #[test]
    fn a_wrong_type_is_refused() {
        let msg = parse("experiment: t\ntotal_env_steps: many\n")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("exp.yaml") && msg.contains("total_env_steps"),
            "{msg}"
        );
    }

    #[test]
    fn out_of_range_values_name_file_line_and_key() {
        let text = "experiment: t\ntotal_env_steps: 1000\nactors:\n  count: 0\n";
        let err = parse(text).unwrap_err();
        assert_eq!(err.key, "actors.count");
        assert_eq!(err.line, Some(4));
        assert!(
            err.to_string().starts_with("exp.yaml:4: actors.count:"),
            "{err}"
        );

        let text = "experiment: t\ntotal_env_steps: 1000\nreplay:\n  capacity: 10\n  min_size_to_sample: 5\n";
        let err = parse(text).unwrap_err();
        assert_eq!((err.key.as_str(), err.line), ("replay.capacity", Some(4)));
        assert!(err.message.contains("batch_size"), "{err}");

        let text = "experiment: t\ntotal_env_steps: 1000\nreplay:\n  min_size_to_sample: 10\nenv:\n  pusher:\n    control_hz: -5\n";
        let err = parse(text).unwrap_err();
        assert_eq!(
            (err.key.as_str(), err.line),
            ("env.pusher.control_hz", Some(7))
        );

        let text = "experiment: t\ntotal_env_steps: 1000\nrecord:\n  actors: 3\n";
        let err = parse(text).unwrap_err();
        assert_eq!((err.key.as_str(), err.line), ("record.actors", Some(4)));
        assert!(err.message.contains("actors.count"), "{err}");
    }

    #[test]
    fn an_unknown_enum_value_lists_the_choices() {
        let text =
            "experiment: t\ntotal_env_steps: 100000\nenv:\n  pusher:\n    control: telepathy\n";
        let msg = parse(text).unwrap_err().to_string();
        assert!(
            msg.contains("telepathy") && msg.contains("joint_velocity"),
            "{msg}"
        );
    }

    #[test]
    fn locate_key_follows_nesting() {
        let text = "a: 1\nb:\n  c: 2\n  d:\n    c: 3\nc: 4\n";
        assert_eq!(locate_key(text, "b.c"), Some(3));
        assert_eq!(locate_key(text, "b.d.c"), Some(5));
        assert_eq!(locate_key(text, "c"), Some(6));
        assert_eq!(locate_key(text, "b.x"), None);
    }

    #[test]
    fn each_algorithms_settings_are_refused_in_the_others_place_and_ppos_ranges_checked() {
        let ppo = "experiment: t\ntotal_env_steps: 100000\nactors:\n  learning_starts: 0\nlearner:\n  algorithm: ppo\n";
        let ok = parse(ppo).unwrap();
        assert_eq!(ok.learner.ppo, Some(armrl_learner::PpoConfig::default()));
        assert_eq!(ok.learner_batch(), 128 * 16);
        let key = |text: String| parse(&text).unwrap_err().key;
        // SAC's keys under PPO, PPO's section under SAC.
        assert_eq!(key(format!("{ppo}  tau: 0.01\n")), "learner.tau");
        assert_eq!(
            key(format!("{ppo}  batch_size: 64\n")),
            "learner.batch_size"
        );
        assert_eq!(key(format!("{ppo}replay:\n  n_step: 3\n")), "replay.n_step");
        let sac = format!("{MINIMAL}learner:\n  ppo:\n    epochs: 3\n");
        assert_eq!(key(sac), "learner.ppo");
        // PPO needs its policy's log-probabilities from the first step.
        let random = ppo.replace("learning_starts: 0", "learning_starts: 100");
        assert_eq!(key(random), "actors.learning_starts");
        // A fragment longer than an episode; a queue smaller than a batch and the actors'
        // open fragments; a minibatch larger than the batch.
        let ppo_key = |setting: &str| key(format!("{ppo}  ppo:\n    {setting}\n"));
        assert_eq!(ppo_key("fragment_steps: 301"), "learner.ppo.fragment_steps");
        assert_eq!(
            key(format!("{ppo}replay:\n  queue_fragments: 16\n")),
            "replay.queue_fragments"
        );
        assert_eq!(
            ppo_key("minibatch_size: 5000"),
            "learner.ppo.minibatch_size"
        );
        // β and ε out of range.
        assert_eq!(ppo_key("clip_epsilon: 1.5"), "learner.ppo.clip_epsilon");
        assert_eq!(ppo_key("clip_epsilon: 0.0"), "learner.ppo.clip_epsilon");
        assert_eq!(ppo_key("kl_beta: -0.1"), "learner.ppo.kl_beta");
        assert_eq!(ppo_key("kl_beta: .nan"), "learner.ppo.kl_beta");
        assert_eq!(ppo_key("epochs: 0"), "learner.ppo.epochs");
        // An unknown PPO key is named by the parser.
        let err = parse(&format!("{ppo}  ppo:\n    epoch: 3\n")).unwrap_err();
        assert!(err.to_string().contains("epoch"), "{err}");
    }
}
