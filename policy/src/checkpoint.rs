//! A run's checkpoints as acting reads them: where they are, and the acting network of one,
//! on raw observations (the observation normaliser folded in), as a flat vector in the
//! order weights messages carry. The learner writes them (`armrl_learner`'s services).

use crate::gaussian::GaussianPolicy;
use crate::network::{Actor, ImageEncoder, Policy, PolicyShape};
use crate::norm::ObsNorm;
use crate::params::{self, ParamsError, Tensors};
use std::path::{Path, PathBuf};

/// Checkpoint tensor of SAC's averaged acting network, flat in weights-message order.
pub const POLICY_AVERAGE: &str = "policy_average";

/// The path of the checkpoint of `algorithm` (`sac`, `ppo`) written after `updates`
/// updates.
pub fn checkpoint_path_of(run_dir: &Path, algorithm: &str, updates: u64) -> PathBuf {
    run_dir
        .join("checkpoints")
        .join(format!("{algorithm}-{updates:010}.safetensors"))
}

/// The checkpoints of a run directory (`sac-*` or `ppo-*`: a run has one algorithm),
/// oldest first (an unfinished write's temporary file is not one).
pub fn checkpoints(run_dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(run_dir.join("checkpoints"))
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                (n.starts_with("sac-") || n.starts_with("ppo-")) && n.ends_with(".safetensors")
            })
        })
        .collect();
    files.sort();
    files
}

/// The newest checkpoint of a run directory (see [`checkpoints`]), if it has one: what a
/// restarted or resumed learner goes on from and what `armrl eval` evaluates.
pub fn newest_checkpoint(run_dir: &Path) -> Option<PathBuf> {
    checkpoints(run_dir).pop()
}

/// The acting network as the actors run it, on raw observations.
pub fn acting_on_raw(actor: Actor, norm: Option<&ObsNorm>) -> Actor {
    match norm {
        Some(n) => n.fold(actor),
        None => actor,
    }
}

/// The observation normaliser of a checkpoint's `tensors`, if it has one.
fn normaliser(tensors: &Tensors, dim: usize, path: &Path) -> Result<Option<ObsNorm>, ParamsError> {
    ObsNorm::from_tensors(tensors, dim).map_err(|reason| ParamsError::Checkpoint {
        path: path.display().to_string(),
        reason,
    })
}

/// SAC's acting network of the checkpoint at `path`, checking its shapes against `shape`:
/// the averaged policy when the checkpoint has one and `averaged` is asked for (the second
/// value says which was loaded), else the newest.
pub fn load_sac(
    path: &Path,
    shape: &PolicyShape,
    averaged: bool,
) -> Result<(Vec<f32>, bool), ParamsError> {
    let (tensors, _) = params::read_safetensors(path)?;
    let device = burn::tensor::Device::flex();
    let fresh = Actor::new(shape, &device);
    let encoder: Option<ImageEncoder> = match fresh.encoder {
        Some(e) => Some(params::load_group("actor_encoder", e, &tensors, path)?),
        None => None,
    };
    let policy: Policy = params::load_group("actor", fresh.policy, &tensors, path)?;
    let actor = Actor { encoder, policy };
    // A policy trained on normalised observations acts on raw ones with the normaliser
    // folded into its first layer, as the actors receive it.
    let norm = normaliser(&tensors, shape.obs_dim, path)?;
    let flat = params::flatten(&acting_on_raw(actor, norm.as_ref()));
    match tensors.get(POLICY_AVERAGE) {
        Some((_, average)) if averaged => {
            if average.len() != flat.len() {
                return Err(ParamsError::Checkpoint {
                    path: path.display().to_string(),
                    reason: format!(
                        "{POLICY_AVERAGE} has {} parameters, the policy {}",
                        average.len(),
                        flat.len()
                    ),
                });
            }
            Ok((average.clone(), true))
        }
        _ => Ok((flat, false)),
    }
}

/// Copies the checkpoint tensor `name` into `dst`, which holds the values this run's
/// network needs; an error naming the tensor and the file if it is missing or of another
/// size.
pub fn take_values(
    tensors: &Tensors,
    name: &str,
    dst: &mut Vec<f32>,
    path: &Path,
) -> Result<(), ParamsError> {
    let bad = |reason: String| ParamsError::Checkpoint {
        path: path.display().to_string(),
        reason,
    };
    match tensors.get(name) {
        Some((_, v)) if v.len() == dst.len() => {
            dst.clone_from(v);
            Ok(())
        }
        Some((shape, _)) => Err(bad(format!(
            "{name} has shape {shape:?}, this run's network needs {} values",
            dst.len()
        ))),
        None => Err(bad(format!("{name} is missing"))),
    }
}

/// PPO's acting parameters of the checkpoint at `path` (a policy `obs_dim → hidden →
/// action_dim`), on raw observations, in weights-message order. The value network is
/// checked for this run's shapes too (a checkpoint of another run is refused whole).
pub fn load_ppo(
    path: &Path,
    obs_dim: usize,
    hidden: &[usize],
    action_dim: usize,
) -> Result<Vec<f32>, ParamsError> {
    let (tensors, _) = params::read_safetensors(path)?;
    let mut dims = vec![obs_dim];
    dims.extend_from_slice(hidden);
    let (mut policy, mut value) = (Vec::new(), Vec::new());
    for (group, out, layers) in [
        ("ppo.policy", action_dim, &mut policy),
        ("ppo.value", 1, &mut value),
    ] {
        let mut dims = dims.clone();
        dims.push(out);
        for (n, w) in dims.windows(2).enumerate() {
            let mut l = crate::dense::HostLinear {
                w: vec![0.0; w[0] * w[1]],
                b: vec![0.0; w[1]],
            };
            take_values(&tensors, &format!("{group}.{n}.weight"), &mut l.w, path)?;
            take_values(&tensors, &format!("{group}.{n}.bias"), &mut l.b, path)?;
            layers.push(l);
        }
    }
    let mut log_std = vec![0.0; action_dim];
    take_values(&tensors, "ppo.log_std", &mut log_std, path)?;
    let norm = normaliser(&tensors, obs_dim, path)?;
    Ok(GaussianPolicy::acting_flat(
        &policy,
        &log_std,
        norm.as_ref(),
    ))
}
