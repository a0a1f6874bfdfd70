//! The run directory: `runs/<experiment>/<timestamp>/` with the resolved `config.yaml`,
//! `run.json` (what all roles must agree on), `logs/`, `roles/` (each role's summary),
//! `checkpoints/`, the episode and learner curves as CSV, and `summary.json` at the end.

use crate::config::Experiment;
use anyhow::{Context, Result};
use armrl_proto::ipc::RunShape;
use armrl_proto::{Algorithm, EnvSpec, FrameShape, RunContext};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Facts of a run fixed at its start.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunInfo {
    /// Scopes the iceoryx2 service names.
    pub run_id: String,
    /// Protocol of the binary that started the run.
    pub protocol_version: u32,
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub action_dim: usize,
    /// Camera frame each step carries, `[width, height, channels]` (zeros: none).
    #[serde(default)]
    pub frame: [usize; 3],
    /// Times the run was resumed (`armrl train --resume`).
    #[serde(default)]
    pub resumes: u64,
    /// The run serves actor hosts (`armrl train --listen`): its budget is counted over every
    /// host's actors, so each actor runs until the supervisor stops it rather than for its
    /// share of `total_env_steps`.
    #[serde(default)]
    pub shared_budget: bool,
}

/// Paths inside a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// The run directory at `path`.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    /// Its path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The resolved experiment.
    pub fn config(&self) -> PathBuf {
        self.path.join("config.yaml")
    }
    /// [`RunInfo`].
    pub fn info(&self) -> PathBuf {
        self.path.join("run.json")
    }
    /// Log of a role.
    pub fn log(&self, role: &str) -> PathBuf {
        self.path.join("logs").join(format!("{role}.log"))
    }
    /// Summary of a role.
    pub fn role_summary(&self, role: &str) -> PathBuf {
        self.path.join("roles").join(format!("{role}.json"))
    }

    /// Writes a role's summary; a summary that cannot be written (a full disk) is a
    /// [`SummaryUnwritten`] error: the role did its work, and exits with
    /// [`SummaryUnwritten::EXIT_CODE`] so that the supervisor does not restart it.
    pub fn write_role_summary<T: Serialize>(&self, role: &str, summary: &T) -> Result<()> {
        write_json(&self.role_summary(role), summary)
            .map_err(|e| anyhow::Error::new(SummaryUnwritten(format!("{e:#}"))))
    }

    /// The summary a role's process wrote, as JSON; null if it wrote none (or not whole).
    pub fn read_role_summary(&self, role: &str) -> serde_json::Value {
        std::fs::read_to_string(self.role_summary(role))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or(serde_json::Value::Null)
    }
    /// Segment `k` of the run's recording: `run.mcap`, then `run-1.mcap`, … (a restarted
    /// recorder starts a new one).
    pub fn mcap_segment(&self, k: u32) -> PathBuf {
        if k == 0 {
            self.path.join("run.mcap")
        } else {
            self.path.join(format!("run-{k}.mcap"))
        }
    }
    /// Replay's snapshot.
    pub fn replay_snapshot(&self) -> PathBuf {
        self.path.join("replay").join("snapshot.bin")
    }
    /// The run's summary.
    pub fn summary(&self) -> PathBuf {
        self.path.join("summary.json")
    }

    /// Creates a fresh run directory under `runs_dir`.
    pub fn create(runs_dir: &Path, exp: &Experiment, stamp: &str) -> Result<Self> {
        let base = runs_dir.join(&exp.experiment);
        let mut dir = base.join(stamp);
        let mut n = 1;
        while dir.exists() {
            n += 1;
            dir = base.join(format!("{stamp}-{n}"));
        }
        for sub in ["logs", "roles", "checkpoints"] {
            std::fs::create_dir_all(dir.join(sub))
                .with_context(|| format!("cannot create run directory {}", dir.display()))?;
        }
        Ok(Self { path: dir })
    }

    /// Writes the resolved experiment and the run facts.
    pub fn write_start(&self, exp: &Experiment, info: &RunInfo) -> Result<()> {
        let yaml = serde_saphyr::to_string(exp).context("cannot serialise the experiment")?;
        let header = "# Fully resolved experiment of this run (every default filled in).\n";
        std::fs::write(self.config(), format!("{header}{yaml}"))
            .with_context(|| format!("cannot write {}", self.config().display()))?;
        write_json(&self.info(), info)
    }

    /// Reads what a role needs; refuses a run of another protocol version (its roles could
    /// not talk to this binary's).
    pub fn read(&self) -> Result<(Experiment, RunInfo)> {
        let (exp, info) = self.read_any_protocol()?;
        if info.protocol_version != armrl_proto::PROTOCOL_VERSION {
            anyhow::bail!(
                "run {} was started by armrl protocol v{}, this binary speaks v{}",
                self.path.display(),
                info.protocol_version,
                armrl_proto::PROTOCOL_VERSION
            );
        }
        Ok((exp, info))
    }

    /// Reads the experiment and the run facts whatever protocol started the run: what
    /// commands that use no shared memory (evaluation) need.
    pub fn read_any_protocol(&self) -> Result<(Experiment, RunInfo)> {
        let exp = Experiment::load(&self.config()).map_err(anyhow::Error::from)?;
        let text = std::fs::read_to_string(self.info())
            .with_context(|| format!("cannot read {}", self.info().display()))?;
        let info: RunInfo = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run description", self.info().display()))?;
        Ok((exp, info))
    }
}

/// The context every role is started with.
pub fn context(exp: &Experiment, info: &RunInfo) -> RunContext {
    RunContext {
        run_id: info.run_id.clone(),
        shape: RunShape {
            n_actors: exp.actors.count,
            step_buffer: exp.replay.step_buffer,
        },
        spec: EnvSpec {
            obs_dim: info.obs_dim,
            action_dim: info.action_dim,
            frame: FrameShape {
                width: info.frame[0],
                height: info.frame[1],
                channels: info.frame[2],
            },
        },
        batch_size: exp.learner_batch(),
        frame_stack: exp.replay.frame_stack,
        policy_hidden: match exp.learner.algorithm {
            Algorithm::Sac => exp.learner.hidden.clone(),
            Algorithm::Ppo => exp.learner.ppo().hidden,
        },
        policy_encoder: Some(exp.learner.encoder.conv()),
        policy_log_std_bounds: exp.learner.log_std_bounds,
        algorithm: exp.learner.algorithm,
        fragment_steps: match exp.learner.algorithm {
            Algorithm::Sac => 0,
            Algorithm::Ppo => exp.learner.ppo().fragment_steps,
        },
    }
}

/// Writes `value` as pretty JSON, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let tmp = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(value)?;
    let written = std::fs::write(&tmp, text + "\n").and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        // A full disk: no half-written file stays, the previous one is intact.
        let _ = std::fs::remove_file(&tmp);
    }
    written.with_context(|| format!("cannot write {}", path.display()))
}

/// A role finished its work but could not write its summary (a full disk).
#[derive(Debug, thiserror::Error)]
#[error("{0}; the role's work is done (its checkpoint, snapshot or steps as they were reported)")]
pub struct SummaryUnwritten(pub String);

impl SummaryUnwritten {
    /// The exit code of a role that ended so: not a death, nothing to restart.
    pub const EXIT_CODE: i32 = 3;
}

/// A UTC timestamp `YYYYMMDDTHHMMSSZ` for directory names.
pub fn utc_stamp() -> String {
    jiff::Timestamp::now()
        .strftime("%Y%m%dT%H%M%SZ")
        .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_have_a_fixed_shape() {
        let s = utc_stamp();
        assert_eq!(s.len(), 16, "{s}");
        assert!(s.starts_with("20") && s.ends_with('Z') && s.as_bytes()[8] == b'T');
    }
}
