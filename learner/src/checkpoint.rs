//! The learner's checkpoints, either algorithm's: where they go, writing one (atomically,
//! keeping the newest few), accounting for a write that fails, and the counts a resumed
//! learner goes on from. Reading their acting networks is `armrl_policy::checkpoint`'s.

use crate::Config;
use crate::network::PolicyShape;
use crate::params;
use crate::role::LearnerError;
use armrl_policy::checkpoint::{checkpoint_path_of, checkpoints};
use armrl_policy::params::ParamsError;
use armrl_proto::ipc;
use armrl_proto::{PROTOCOL_VERSION, RunContext};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The path of the SAC checkpoint written after `updates` updates.
pub fn checkpoint_path(run_dir: &Path, updates: u64) -> PathBuf {
    checkpoint_path_of(run_dir, "sac", updates)
}

/// The learner's checkpoints as they are written: a checkpoint that cannot be written (a
/// full disk) is reported in the log and to the supervisor (the heartbeat's count), leaves
/// the previous ones intact, and training goes on.
#[derive(Debug, Default)]
pub(crate) struct Checkpoints {
    /// The newest checkpoint written.
    pub newest: Option<PathBuf>,
    /// Writes that failed.
    pub failures: u64,
    /// Why the last failed.
    pub error: Option<String>,
}

impl Checkpoints {
    /// Starting from `resumed` (the checkpoint a restarted or resumed learner loaded).
    pub fn new(resumed: Option<&Path>) -> Self {
        Self {
            newest: resumed.map(Path::to_path_buf),
            ..Self::default()
        }
    }

    /// Accounts for one write.
    pub fn record(&mut self, written: Result<PathBuf, LearnerError>, heart: &mut ipc::Heart) {
        match written {
            Ok(path) => self.newest = Some(path),
            Err(e) => {
                self.failures += 1;
                heart.write_failed();
                tracing::warn!(
                    "armrl learner: {e}; training goes on (newest checkpoint: {}; {} failed so far)",
                    self.newest
                        .as_ref()
                        .map_or("none".into(), |p| p.display().to_string()),
                    self.failures
                );
                self.error = Some(e.to_string());
            }
        }
    }
}

/// Writes a checkpoint of format `format` (`armrl-sac`, `armrl-ppo`) with its `counts` and
/// the run's shapes in its metadata, beside `extra`; keeps the newest `keep_checkpoints`.
/// The one checkpoint writer of both algorithms.
pub(crate) fn write_checkpoint_as(
    run_dir: &Path,
    format: &str,
    tensors: &crate::sac::Tensors,
    config: &Config,
    ctx: &RunContext,
    counts: CheckpointCounts,
    extra: HashMap<String, String>,
) -> Result<PathBuf, LearnerError> {
    let CheckpointCounts {
        updates,
        weights_version,
        samples_total,
    } = counts;
    let keep = config.keep_checkpoints;
    let dir = run_dir.join("checkpoints");
    std::fs::create_dir_all(&dir).map_err(|e| LearnerError::Io {
        path: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    // Groups: the policy MLP as `actor` (the layout of state-only runs since protocol v1),
    // the encoders beside it, and everything else training needs to go on.
    let meta: HashMap<String, String> = [
        ("format", format.to_string()),
        ("protocol_version", PROTOCOL_VERSION.to_string()),
        ("updates", updates.to_string()),
        ("weights_version", weights_version.to_string()),
        ("samples_total", samples_total.to_string()),
        ("obs_dim", ctx.spec.obs_dim.to_string()),
        ("action_dim", ctx.spec.action_dim.to_string()),
        (
            "encoder",
            match PolicyShape::of_run(ctx).ok().and_then(|s| s.conv) {
                Some(c) => format!(
                    "channels={},kernel={},strides={},shared={},frame={}x{}x{},frame_stack={}",
                    c.channels,
                    c.kernel,
                    c.strides
                        .iter()
                        .map(|s| s.to_string())
                        .collect::<Vec<_>>()
                        .join(":"),
                    config.encoder.shared,
                    ctx.spec.frame.width,
                    ctx.spec.frame.height,
                    ctx.spec.frame.channels,
                    ctx.frame_stack
                ),
                None => "none".into(),
            },
        ),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .chain(extra)
    .collect();
    let algorithm = format.trim_start_matches("armrl-");
    let path = checkpoint_path_of(run_dir, algorithm, updates);
    params::write_safetensors(&path, tensors, meta)?;

    // Keep the newest `keep`.
    let files = checkpoints(run_dir);
    let n = files.len();
    for old in files.into_iter().take(n.saturating_sub(keep.max(1))) {
        let _ = std::fs::remove_file(old);
    }
    Ok(path)
}

/// The counts a checkpoint was taken at, which a resumed learner goes on from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct CheckpointCounts {
    /// Updates (SAC's updates, PPO's minibatch steps).
    pub updates: u64,
    /// The newest weights version published.
    pub weights_version: u64,
    /// Transitions sampled.
    pub samples_total: u64,
}

/// The counts a checkpoint of `format` was taken at.
pub(crate) fn checkpoint_counts(
    meta: &HashMap<String, String>,
    path: &Path,
    format: &str,
) -> Result<CheckpointCounts, LearnerError> {
    let get = |key: &str| -> Result<u64, LearnerError> {
        meta.get(key).and_then(|v| v.parse().ok()).ok_or_else(|| {
            LearnerError::Checkpoint(ParamsError::Checkpoint {
                path: path.display().to_string(),
                reason: format!("metadata {key} is missing or not a number"),
            })
        })
    };
    let found = meta.get("format").map_or("none", String::as_str);
    if found != format {
        return Err(LearnerError::Checkpoint(ParamsError::Checkpoint {
            path: path.display().to_string(),
            reason: format!(
                "its metadata format is {found}; this learner (learner.algorithm) needs {format}"
            ),
        }));
    }
    Ok(CheckpointCounts {
        updates: get("updates")?,
        weights_version: get("weights_version")?,
        samples_total: get("samples_total").unwrap_or(0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoint_names_sort_by_update() {
        let d = Path::new("/r");
        let a = checkpoint_path(d, 99);
        let b = checkpoint_path(d, 100);
        assert!(a < b);
    }
}
