//! armrl's Python extension module, `armrl._native`: the Rust environments (the same code
//! the actors step) behind the Gymnasium classes of `python/armrl/envs.py`. Everything
//! Gymnasium-shaped (spaces, seeding, terminated/truncated) lives in Python; everything the
//! task computes stays here, so there is one implementation of each task.

mod gym;

use armrl_actor::env::pusher::{Pusher, PusherConfig, PusherError};
use armrl_actor::env::reacher::{Reacher, ReacherConfig, ReacherError};
use armrl_actor::env::view::{self, SceneView};
use armrl_actor::env::{Env, StepType};
use armrl_policy::FrameStack;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::{Map, Value};

/// Parses the keyword arguments `json` (an object) of `env_id` into a task section,
/// naming the keyword that is unknown or whose value does not fit.
fn parse_section<T: Serialize + DeserializeOwned + Default>(
    env_id: &str,
    json: &str,
) -> PyResult<T> {
    let given: Map<String, Value> = serde_json::from_str(json)
        .map_err(|e| PyValueError::new_err(format!("{env_id}: keyword arguments: {e}")))?;
    let defaults = match serde_json::to_value(T::default()) {
        Ok(Value::Object(m)) => m,
        _ => return Err(PyRuntimeError::new_err("a task section is not an object")),
    };
    for key in given.keys() {
        if !defaults.contains_key(key) {
            let known: Vec<&str> = defaults.keys().map(String::as_str).collect();
            return Err(PyTypeError::new_err(format!(
                "{env_id} got an unexpected keyword argument '{key}'; its keywords are: {}",
                known.join(", ")
            )));
        }
    }
    // Each value alone over the defaults, so that the error names its keyword.
    for (key, value) in &given {
        let mut one = defaults.clone();
        one.insert(key.clone(), value.clone());
        if let Err(e) = serde_json::from_value::<T>(Value::Object(one)) {
            return Err(PyValueError::new_err(format!(
                "{env_id}: {key}={value}: {e}"
            )));
        }
    }
    let mut all = defaults;
    all.extend(given);
    serde_json::from_value(Value::Object(all))
        .map_err(|e| PyValueError::new_err(format!("{env_id}: {e}")))
}

/// One environment of either task.
#[pyclass(module = "armrl._native")]
struct NativeEnv {
    env: Box<dyn Env + Send + Sync>,
    /// The resolved section, as JSON.
    config: String,
    /// For a task without a camera of its own: `render` draws the scene from beside the
    /// table (made at the first `render`).
    view: Option<SceneView>,
    /// The policy's stack of the last frames (empty for a task without images).
    stack: FrameStack,
    frame_stack: usize,
    /// The stack as (H, W, 3·K), K frames oldest first along the last axis.
    stacked: Vec<u8>,
    obs: Vec<f32>,
}

/// `values` as little-endian bytes.
fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// `n` little-endian f32s from `bytes`, or a `ValueError` saying that `what` has another
/// length than `taker` takes.
fn f32s(bytes: &[u8], n: usize, what: &str, taker: &str) -> PyResult<Vec<f32>> {
    if bytes.len() != 4 * n {
        return Err(PyValueError::new_err(format!(
            "{what} has {} values; {taker} {n}",
            bytes.len() / 4
        )));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

impl NativeEnv {
    /// The frame stack laid out as (H, W, 3·K).
    fn restack(&mut self) {
        let frame = self.env.spec().frame;
        let (pixels, c, k) = (frame.width * frame.height, frame.channels, self.frame_stack);
        let stack = self.stack.as_slice();
        if stack.is_empty() {
            return;
        }
        self.stacked.resize(pixels * c * k, 0);
        for (p, out) in self.stacked.chunks_exact_mut(c * k).enumerate() {
            for (j, slot) in out.chunks_exact_mut(c).enumerate() {
                let at = j * pixels * c + p * c;
                slot.copy_from_slice(&stack[at..at + c]);
            }
        }
    }

    fn observation<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyBytes>, Option<Bound<'py, PyBytes>>) {
        let frames = (!self.stacked.is_empty()).then(|| PyBytes::new(py, &self.stacked));
        (PyBytes::new(py, &f32_bytes(&self.obs)), frames)
    }
}

#[pymethods]
impl NativeEnv {
    /// Builds `task` ("pusher" or "reacher") from its section's keyword arguments
    /// `config_json` (a JSON object; missing keys take the experiment file's defaults);
    /// `env_id` names the env in error messages; image observations stack `frame_stack`
    /// frames.
    #[new]
    #[pyo3(signature = (task, config_json, env_id, frame_stack = 1))]
    fn new(task: &str, config_json: &str, env_id: &str, frame_stack: usize) -> PyResult<Self> {
        if frame_stack == 0 {
            return Err(PyValueError::new_err(format!(
                "{env_id}: frame_stack=0: must be at least 1"
            )));
        }
        let invalid = |e: String| PyValueError::new_err(format!("{env_id}: {e}"));
        let failed = |e: String| PyRuntimeError::new_err(format!("{env_id}: {e}"));
        let (env, config): (Box<dyn Env + Send + Sync>, String) = match task {
            "pusher" => {
                let cfg: PusherConfig = parse_section(env_id, config_json)?;
                let env = Pusher::new(&cfg).map_err(|e| match e {
                    PusherError::Invalid(_) => invalid(e.to_string()),
                    _ => failed(e.to_string()),
                })?;
                (
                    Box::new(env),
                    serde_json::to_string(&cfg).unwrap_or_default(),
                )
            }
            "reacher" => {
                let cfg: ReacherConfig = parse_section(env_id, config_json)?;
                let env = Reacher::new(&cfg).map_err(|e| match e {
                    ReacherError::Invalid(_) => invalid(e.to_string()),
                    _ => failed(e.to_string()),
                })?;
                (
                    Box::new(env),
                    serde_json::to_string(&cfg).unwrap_or_default(),
                )
            }
            other => {
                return Err(PyValueError::new_err(format!(
                    "unknown task {other:?}: armrl has \"pusher\" and \"reacher\""
                )));
            }
        };
        let spec = env.spec();
        Ok(Self {
            env,
            config,
            view: None,
            stack: FrameStack::new(spec.frame.bytes(), frame_stack),
            frame_stack,
            stacked: Vec::new(),
            obs: vec![0.0; spec.obs_dim],
        })
    }

    /// Length of the state (or proprioception) vector.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.spec().obs_dim
    }

    /// Length of the action vector (each component in [-1, 1]).
    #[getter]
    fn action_dim(&self) -> usize {
        self.env.spec().action_dim
    }

    /// (height, width, channels) of the image observation's stack, or None.
    #[getter]
    fn image_shape(&self) -> Option<(usize, usize, usize)> {
        let f = self.env.spec().frame;
        (f.bytes() > 0).then_some((f.height, f.width, f.channels * self.frame_stack))
    }

    /// Control period, seconds.
    #[getter]
    fn control_dt_s(&self) -> f32 {
        self.env.control_dt_s()
    }

    /// The task's section with every default filled in, as JSON.
    #[getter]
    fn config(&self) -> &str {
        &self.config
    }

    /// Starts an episode whose randomness is fixed by `seed`: the observation (f32 bytes)
    /// and the image stack (bytes, or None).
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
    ) -> (Bound<'py, PyBytes>, Option<Bound<'py, PyBytes>>) {
        let ts = self.env.reset(seed);
        self.obs.copy_from_slice(ts.observation);
        if let Some(frame) = self.env.image() {
            self.stack.reset(frame);
        }
        self.restack();
        self.observation(py)
    }

    /// Applies `action` (f32 bytes, `action_dim` of them) for one control period: the
    /// observation, the image stack, the reward, the discount (0 at a terminal state) and
    /// whether the episode ended.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &[u8],
    ) -> PyResult<(
        Bound<'py, PyBytes>,
        Option<Bound<'py, PyBytes>>,
        f32,
        f32,
        bool,
    )> {
        let action = f32s(
            action,
            self.env.spec().action_dim,
            "the action",
            "this env takes",
        )?;
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "the action's component {i} is {}: actions must be finite (values outside [-1, 1] are clipped)",
                action[i]
            )));
        }
        let ts = self.env.step(&action);
        let (reward, discount, last) = (ts.reward, ts.discount, ts.step_type == StepType::Last);
        self.obs.copy_from_slice(ts.observation);
        if let Some(frame) = self.env.image() {
            self.stack.push(frame);
        }
        self.restack();
        let (obs, frames) = self.observation(py);
        Ok((obs, frames, reward, discount, last))
    }

    /// The last step's reward terms (`reward_<term>`, summing to the reward), the task's
    /// distance (`task_distance_m`) and the episode's counts so far.
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let info = PyDict::new(py);
        let m = self.env.metrics();
        info.set_item("task_distance_m", m.task_distance_m)?;
        for (name, value) in self.env.reward_terms() {
            info.set_item(format!("reward_{name}"), value)?;
        }
        info.set_item("joint_limit_steps", m.joint_limit_steps)?;
        info.set_item("near_singular_steps", m.near_singular_steps)?;
        info.set_item("box_exits", m.box_exits)?;
        Ok(info)
    }

    /// A picture: the wrist camera for a task with one, else the scene from beside the
    /// table. (RGB bytes, height, width).
    fn render<'py>(&mut self, py: Python<'py>) -> (Bound<'py, PyBytes>, usize, usize) {
        if let Some((rgb, w, h)) = self.env.camera() {
            return (PyBytes::new(py, rgb), h as usize, w as usize);
        }
        let scene = self.env.scene();
        let view = self.view.get_or_insert_with(SceneView::new);
        (
            PyBytes::new(py, view.render(&scene)),
            view::HEIGHT,
            view::WIDTH,
        )
    }

    /// [`armrl_actor::env::rollout_digest`] of this env: (hash, steps).
    fn digest(&mut self, seed: u64, max_steps: u32) -> (u64, u32) {
        armrl_actor::env::rollout_digest(self.env.as_mut(), seed, max_steps)
    }
}

/// armrl's Rust environments for Python (see the `armrl` package).
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeEnv>()?;
    m.add_function(wrap_pyfunction!(gym::run_gymnasium_actor, m)?)?;
    m.add_function(wrap_pyfunction!(gym::gymnasium_section, m)?)?;
    m.add_function(wrap_pyfunction!(gym::eval_seed, m)?)?;
    m.add_class::<gym::NativePolicy>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
