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
        // A Python named by a path (not a bare name for PATH) is the experiment file's.
        let python = &mut exp.env.gymnasium.python;
        if python.is_relative() && python.components().count() > 1 {
            *python = base.join(&*python);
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
        a.validate().map_err(|e| {
            (
                format!("actors.{}", e.key),
                format!("{} {}", e.value, e.expected),
            )
        })?;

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
        // With no local actors (a learner host served to actor hosts), the first remote
        // ids record.
        if a.count > 0 && self.record.actors > a.count {
            return fail(
                "record.actors",
                format!(
                    "{} is more than the run's {} actors (actors.count)",
                    self.record.actors, a.count
                ),
            );
        }

        let l = &self.learner;
        l.validate()
            .map_err(|e| (format!("learner.{}", e.key), e.message))?;
        self.validate_algorithm()?;
        self.replay
            .validate(l.batch_size)
            .map_err(|e| (format!("replay.{}", e.key), e.message))?;
        let r = &self.replay;
        if r.min_size_to_sample > self.total_env_steps && l.algorithm == Algorithm::Sac {
            return fail(
                "replay.min_size_to_sample",
                format!(
                    "{} exceeds total_env_steps ({}): the learner would never start",
                    r.min_size_to_sample, self.total_env_steps
                ),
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
            let shape = armrl_policy::network::EncoderShape::new(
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
            Algorithm::Ppo => self.learner.ppo().batch(),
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

    /// What PPO needs of the other sections: SAC's replay settings unset, no random
    /// actions, state observations, fragments that fit in an episode and a queue that
    /// holds a batch.
    fn validate_algorithm(&self) -> Result<(), (String, String)> {
        let fail = |key: &str, message: String| Err((key.to_string(), message));
        if self.learner.algorithm == Algorithm::Sac {
            return Ok(());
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
        let p = self.learner.ppo();
        let (episode, task) = match self.env.task {
            armrl_actor::Task::Pusher => (self.env.pusher.episode_steps, "pusher"),
            armrl_actor::Task::Reacher => (self.env.reacher.episode_steps, "reacher"),
            // A Gymnasium env's episodes are its own (fragments cross their ends).
            armrl_actor::Task::Gymnasium => (u32::MAX, "gymnasium"),
        };
        if p.fragment_steps > episode as usize {
            return fail(
                "learner.ppo.fragment_steps",
                format!(
                    "{} is longer than an episode ({episode} steps, env.{task}.episode_steps)",
                    p.fragment_steps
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
        let batch = p.batch();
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
        let n = (self.actors.count as u64).max(1);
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
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/experiments");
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
        let text = "experiment: t\ntotal_env_steps: 1000\nactors:\n  count: 65\n";
        let err = parse(text).unwrap_err();
        assert_eq!(err.key, "actors.count");
        assert_eq!(err.line, Some(4));
        assert!(
            err.to_string().starts_with("exp.yaml:4: actors.count:"),
            "{err}"
        );

        for bad in ["0", "-1.0", ".nan", "100000"] {
            let text = format!(
                "experiment: t\ntotal_env_steps: 1000\nactors:\n  max_unacked_mib: {bad}\n"
            );
            let err = parse(&text).unwrap_err();
            assert_eq!(
                (err.key.as_str(), err.line),
                ("actors.max_unacked_mib", Some(4))
            );
        }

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
            key(format!(
                "{ppo}  normalise_observations: true\n  observation_statistics: inserted\n"
            )),
            "learner.observation_statistics"
        );
        // Inserted statistics for a normaliser that is off.
        assert_eq!(
            key(format!(
                "{MINIMAL}learner:\n  observation_statistics: inserted\n"
            )),
            "learner.observation_statistics"
        );
        assert!(
            parse(&format!(
                "{MINIMAL}learner:\n  normalise_observations: true\n  observation_statistics: inserted\n"
            ))
            .is_ok()
        );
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
