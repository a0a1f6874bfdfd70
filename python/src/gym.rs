//! A Gymnasium environment as an armrl actor: the actor role of `armrl role actor` (its
//! loop, ports, heartbeats, policy inference and summary, all Rust) run in a Python process
//! around an [`Env`] that steps the Python environment. `python/armrl/gym_actor.py` builds
//! the environment and its stepper (flattening observations, scaling actions) and calls
//! [`run_gymnasium_actor`].

use armrl_actor::env::scene::Scene;
use armrl_actor::env::{EpisodeMetrics, StepType, TimeStep};
use armrl_proto::{EnvSpec, FrameShape};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The Python stepper (`armrl.gym_actor.Stepper`) as an armrl environment.
struct PyEnv<'a> {
    stepper: Py<PyAny>,
    env_id: String,
    spec: EnvSpec,
    control_dt_s: f32,
    obs: Vec<f32>,
    metrics: EpisodeMetrics,
    /// The first Python exception or bad value; the loop is stopped through `stop`.
    error: Rc<RefCell<Option<PyErr>>>,
    stop: &'a AtomicBool,
}

impl PyEnv<'_> {
    /// Takes an observation (f32 bytes) and the episode's distance; a wrong length or a
    /// non-finite value fails the actor, naming the env.
    fn take(&mut self, obs: &[u8], distance: f32, what: &str) -> Result<(), PyErr> {
        if obs.len() != 4 * self.spec.obs_dim {
            return Err(PyRuntimeError::new_err(format!(
                "{}: {what} gave {} observation values; its space has {}",
                self.env_id,
                obs.len() / 4,
                self.spec.obs_dim
            )));
        }
        for (o, b) in self.obs.iter_mut().zip(obs.chunks_exact(4)) {
            *o = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
        if let Some(i) = self.obs.iter().position(|x| !x.is_finite()) {
            return Err(PyRuntimeError::new_err(format!(
                "{}: {what} gave a non-finite observation (component {i} is {}) at step {} of the episode",
                self.env_id, self.obs[i], self.metrics.steps
            )));
        }
        self.metrics.task_distance_m = distance;
        Ok(())
    }

    fn fail(&mut self, e: PyErr) {
        self.error.borrow_mut().get_or_insert(e);
        self.stop.store(true, Ordering::SeqCst);
    }

    fn last(&self) -> TimeStep<'_> {
        TimeStep {
            step_type: StepType::Last,
            reward: 0.0,
            discount: 1.0,
            observation: &self.obs,
        }
    }
}

impl armrl_actor::env::Env for PyEnv<'_> {
    fn spec(&self) -> EnvSpec {
        self.spec
    }

    fn reset(&mut self, seed: u64) -> TimeStep<'_> {
        let got = Python::attach(|py| -> PyResult<(Vec<u8>, f32)> {
            let r = self.stepper.call_method1(py, "reset", (seed,))?;
            let (obs, distance): (Bound<'_, PyBytes>, f32) = r.extract(py)?;
            Ok((obs.as_bytes().to_vec(), distance))
        });
        self.metrics = EpisodeMetrics::default();
        match got.and_then(|(obs, d)| self.take(&obs, d, "reset")) {
            Ok(()) => TimeStep {
                step_type: StepType::First,
                reward: 0.0,
                discount: 1.0,
                observation: &self.obs,
            },
            Err(e) => {
                self.fail(e);
                self.last()
            }
        }
    }

    fn step(&mut self, action: &[f32]) -> TimeStep<'_> {
        let bytes = crate::f32_bytes(action);
        let got = Python::attach(|py| -> PyResult<(Vec<u8>, f32, bool, bool, f32)> {
            let r = self
                .stepper
                .call_method1(py, "step", (PyBytes::new(py, &bytes),))?;
            let (obs, reward, terminated, truncated, distance): (
                Bound<'_, PyBytes>,
                f32,
                bool,
                bool,
                f32,
            ) = r.extract(py)?;
            Ok((
                obs.as_bytes().to_vec(),
                reward,
                terminated,
                truncated,
                distance,
            ))
        });
        self.metrics.steps += 1;
        let checked = got.and_then(|(obs, reward, terminated, truncated, d)| {
            self.take(&obs, d, "step")?;
            if !reward.is_finite() {
                return Err(PyRuntimeError::new_err(format!(
                    "{}: step gave a non-finite reward ({reward}) at step {} of the episode",
                    self.env_id, self.metrics.steps
                )));
            }
            Ok((reward, terminated, truncated))
        });
        match checked {
            Ok((reward, terminated, truncated)) => TimeStep {
                step_type: if terminated || truncated {
                    StepType::Last
                } else {
                    StepType::Mid
                },
                reward,
                discount: if terminated { 0.0 } else { 1.0 },
                observation: &self.obs,
            },
            Err(e) => {
                self.fail(e);
                self.last()
            }
        }
    }

    fn metrics(&self) -> EpisodeMetrics {
        self.metrics
    }

    fn control_dt_s(&self) -> f32 {
        self.control_dt_s
    }

    fn scene_into(&self, scene: &mut Scene, _shapes: bool) {
        *scene = Scene::default();
    }
}

/// Runs actor `actor_id` of the run in `run_dir` (its start `incarnation`, after
/// `env_steps_done` env steps and below episode `first_episode` of its predecessors) on
/// `stepper`, the Python side of a Gymnasium environment: `reset(seed) -> (obs bytes,
/// distance)`, `step(action bytes) -> (obs bytes, reward, terminated, truncated,
/// distance)`. Stops on SIGTERM/SIGINT as every role does; a Python exception in the
/// environment stops the actor and is raised here.
#[pyfunction]
#[pyo3(signature = (run_dir, actor_id, incarnation, env_steps_done, first_episode, stepper, env_id, obs_dim, action_dim, control_dt_s))]
#[allow(clippy::too_many_arguments)]
pub fn run_gymnasium_actor(
    run_dir: PathBuf,
    actor_id: u32,
    incarnation: u32,
    env_steps_done: u64,
    first_episode: u64,
    stepper: Py<PyAny>,
    env_id: String,
    obs_dim: usize,
    action_dim: usize,
    control_dt_s: f32,
) -> PyResult<()> {
    let stop = armrl_run::signals::install();
    let error = Rc::new(RefCell::new(None));
    let env = PyEnv {
        stepper,
        env_id,
        spec: EnvSpec {
            obs_dim,
            action_dim,
            frame: FrameShape::NONE,
        },
        control_dt_s,
        obs: vec![0.0; obs_dim],
        metrics: EpisodeMetrics::default(),
        error: Rc::clone(&error),
        stop,
    };
    let result = armrl_run::acting::actor(
        &armrl_run::rundir::RunDir::new(run_dir),
        actor_id,
        armrl_actor::Incarnation {
            number: incarnation,
            env_steps_done,
            first_episode,
        },
        stop,
        Some(Box::new(env)),
    );
    if let Some(e) = error.borrow_mut().take() {
        return Err(e);
    }
    result.map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))
}

/// The `env.gymnasium` section of the run in `run_dir`, as JSON: what its Python actors build.
#[pyfunction]
pub fn gymnasium_section(run_dir: PathBuf) -> PyResult<String> {
    let (exp, _) = armrl_run::rundir::RunDir::new(run_dir)
        .read()
        .map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
    serde_json::to_string(&exp.env.gymnasium).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// A run's trained policy (deterministic), for `armrl.load_policy`.
#[pyclass(module = "armrl._native")]
pub struct NativePolicy {
    /// Boxed: the networks hold 64-byte-aligned buffers, more than a Python object's
    /// allocation guarantees.
    policy: std::sync::Mutex<Box<armrl_run::policy::Policy>>,
    /// The run's env section, as JSON.
    env: String,
    algorithm: &'static str,
}

#[pymethods]
impl NativePolicy {
    /// The policy of `path`, a run directory or one of its checkpoint files
    /// (`RUN_DIR/checkpoints/*.safetensors`); its averaged weights unless `newest`.
    #[new]
    #[pyo3(signature = (path, newest = false))]
    fn new(path: PathBuf, newest: bool) -> PyResult<Self> {
        let (run_dir, checkpoint) = if path.is_file() {
            let run = path
                .parent()
                .and_then(std::path::Path::parent)
                .map(std::path::Path::to_path_buf)
                .unwrap_or_default();
            (run, Some(path.clone()))
        } else {
            (path.clone(), None)
        };
        if !run_dir.join("run.json").exists() {
            return Err(pyo3::exceptions::PyFileNotFoundError::new_err(format!(
                "{}: not a run directory of armrl train (no run.json) nor a checkpoint in one",
                path.display()
            )));
        }
        let run_dir = armrl_run::rundir::RunDir::new(run_dir);
        let failed = |e: anyhow::Error| PyRuntimeError::new_err(format!("{e:#}"));
        let (exp, _) = run_dir.read_any_protocol().map_err(failed)?;
        let policy = armrl_run::policy::Policy::load(&run_dir, checkpoint.as_deref(), newest)
            .map_err(failed)?;
        Ok(Self {
            policy: std::sync::Mutex::new(Box::new(policy)),
            env: serde_json::to_string(&exp.env).unwrap_or_default(),
            algorithm: match exp.learner.algorithm {
                armrl_proto::Algorithm::Sac => "sac",
                armrl_proto::Algorithm::Ppo => "ppo",
            },
        })
    }

    /// The action (f32 bytes, in [-1, 1]) for observation `obs` (f32 bytes) and the frame
    /// stack `frames` (K × H × W × 3 bytes, oldest first; empty for a policy without an
    /// image encoder): deterministic, or sampled as the actors sample with `noise` (f32
    /// bytes, standard normal, one per action element).
    #[pyo3(signature = (obs, frames = None, noise = None))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: &[u8],
        frames: Option<&[u8]>,
        noise: Option<&[u8]>,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let mut p = self.policy.lock().unwrap_or_else(|e| e.into_inner());
        let obs = crate::f32s(obs, p.shape.obs_dim, "the observation", "this policy reads")?;
        let want = if p.shape.conv.is_some() {
            p.shape.frame_stack * p.shape.frame.bytes()
        } else {
            0
        };
        let frames = frames.unwrap_or_default();
        if frames.len() != want {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "the image stack has {} bytes; this policy reads {want}",
                frames.len()
            )));
        }
        let noise = noise
            .map(|n| crate::f32s(n, p.action_dim, "the noise", "this policy's actions take"))
            .transpose()?;
        let mut action = vec![0.0f32; p.action_dim];
        p.sample(&obs, frames, noise.as_deref(), &mut action);
        Ok(PyBytes::new(py, &crate::f32_bytes(&action)))
    }

    /// The run's env section (task, and its settings), as JSON.
    #[getter]
    fn env(&self) -> &str {
        &self.env
    }

    /// `sac` or `ppo`.
    #[getter]
    fn algorithm(&self) -> &str {
        self.algorithm
    }

    /// The checkpoint file.
    #[getter]
    fn checkpoint(&self) -> String {
        let p = self.policy.lock().unwrap_or_else(|e| e.into_inner());
        p.checkpoint.display().to_string()
    }

    /// Frames stacked in an image observation (1 for a policy without images).
    #[getter]
    fn frame_stack(&self) -> usize {
        self.policy
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .shape
            .frame_stack
    }

    /// Length of its actions.
    #[getter]
    fn action_dim(&self) -> usize {
        self.policy
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .action_dim
    }

    /// Whether the weights are the checkpoint's averaged ones.
    #[getter]
    fn averaged(&self) -> bool {
        self.policy
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .averaged
    }
}

/// The seed of evaluation episode `episode`, as `armrl eval` draws it.
#[pyfunction]
pub fn eval_seed(episode: u64) -> u64 {
    armrl_run::policy::eval_seed(episode)
}
