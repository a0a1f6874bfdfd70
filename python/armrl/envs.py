"""armrl's tasks as Gymnasium environments.

The task itself (physics, control modes, rewards, camera) is the Rust code the actors of
`armrl train` step, in the extension module `armrl._native`; this module only gives it
Gymnasium's shape: spaces, seeding, `terminated`/`truncated`, `info` and rendering.

Every keyword of an environment is a key of the experiment file's section for its task
(`env.pusher`, `env.reacher`), with the same defaults; an unknown keyword raises
`TypeError`, a value that does not fit raises `ValueError`, each naming the keyword.
"""

from __future__ import annotations

import json
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native

#: Seeds the Rust environments take: 0 <= seed < 2**64.
_SEED_LIMIT = 1 << 64


def _plain(value: Any) -> Any:
    """A keyword's value as JSON can hold it (numpy arrays and scalars, paths)."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "__fspath__"):
        return str(value)
    raise TypeError(f"{value!r} ({type(value).__name__}) is not a value an experiment file can hold")


class ArmrlEnv(gym.Env):
    """One of armrl's tasks; see `PusherEnv` and `TorqueReacherEnv`."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    _task = ""
    _env_id = ""

    def __init__(self, render_mode: str | None = None, frame_stack: int = 1, **kwargs: Any):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"{self._env_id}: render_mode={render_mode!r}: the render modes are None and 'rgb_array'"
            )
        if isinstance(frame_stack, bool) or not isinstance(frame_stack, (int, np.integer)):
            raise TypeError(f"{self._env_id}: frame_stack={frame_stack!r}: must be an integer")
        try:
            config = json.dumps(kwargs, default=_plain)
        except TypeError as e:
            raise TypeError(f"{self._env_id}: {e}") from None
        self._native = _native.NativeEnv(self._task, config, self._env_id, int(frame_stack))
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._native.control_dt_s)}
        state = spaces.Box(-np.inf, np.inf, shape=(self._native.obs_dim,), dtype=np.float32)
        self._image_shape = self._native.image_shape
        if self._image_shape is None:
            self.observation_space = state
        else:
            self.observation_space = spaces.Dict(
                {
                    "image": spaces.Box(0, 255, shape=self._image_shape, dtype=np.uint8),
                    "proprioception": state,
                }
            )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self._native.action_dim,), dtype=np.float32)
        self._ended = True

    @property
    def config(self) -> dict[str, Any]:
        """The task's section with every default filled in (as in `armrl check`)."""
        return json.loads(self._native.config)

    def _observation(self, obs: bytes, image: bytes | None) -> Any:
        state = np.frombuffer(obs, dtype=np.float32).copy()
        if self._image_shape is None:
            return state
        pixels = np.frombuffer(image, dtype=np.uint8).reshape(self._image_shape).copy()
        return {"image": pixels, "proprioception": state}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Starts an episode. With `seed`, the episode is the one the Rust env gives for that
        seed, bit for bit; without, its seed is drawn from the env's generator."""
        if seed is not None and not (0 <= int(seed) < _SEED_LIMIT):
            raise ValueError(f"{self._env_id}: seed={seed}: must be in [0, 2**64)")
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**63))
        obs, image = self._native.reset(episode_seed)
        self._ended = False
        return self._observation(obs, image), self._native.info()

    def step(self, action: Any):
        if self._ended:
            raise RuntimeError(f"{self._env_id}: the episode has ended (or not started): call reset()")
        a = np.asarray(action, dtype=np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"{self._env_id}: the action has shape {a.shape}; this env takes {self.action_space.shape}"
            )
        obs, image, reward, discount, last = self._native.step(np.ascontiguousarray(a).tobytes())
        terminated = bool(last and discount == 0.0)
        truncated = bool(last and discount != 0.0)
        self._ended = bool(last)
        return self._observation(obs, image), float(reward), terminated, truncated, self._native.info()

    def render(self):
        """The wrist camera (reacher), or the scene from beside the table (pusher): an RGB
        array (height, width, 3). None unless `render_mode="rgb_array"`."""
        if self.render_mode != "rgb_array":
            return None
        rgb, height, width = self._native.render()
        return np.frombuffer(rgb, dtype=np.uint8).reshape(height, width, 3).copy()

    def digest(self, seed: int, max_steps: int = 1000) -> tuple[int, int]:
        """The Rust-side fingerprint of one seeded episode (see `armrl env-digest`)."""
        return self._native.digest(seed, max_steps)


class PusherEnv(ArmrlEnv):
    """`armrl/Pusher-v0`: seed 001's pusher. A 6-DoF arm with a stick end-effector pushes a
    cube or a sphere to a goal on a table, under joint velocity, joint position, end-effector
    velocity or end-effector position control.

    Keywords: every key of the experiment file's `env.pusher` section (`object`, `control`,
    `start`, `features`, `episode_steps`, ...), same defaults. Observations are the state
    vector (float32); actions lie in [-1, 1]. The episode is truncated after
    `episode_steps` (300) steps. `info` holds the reward's terms (`reward_<term>`) and
    `task_distance_m`, the object's distance to the goal.
    """

    _task = "pusher"
    _env_id = "armrl/Pusher-v0"

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        if "frame_stack" in kwargs:
            raise TypeError(f"{self._env_id} got an unexpected keyword argument 'frame_stack' (the pusher has no images)")
        super().__init__(render_mode=render_mode, **kwargs)


class TorqueReacherEnv(ArmrlEnv):
    """`armrl/TorqueReacher-v0`: seed 000's visual reacher. A 7-DoF Franka Panda reaches a
    target on the table under direct joint-torque control with gravity compensation, from
    its 160x90 wrist camera.

    Keywords: every key of the experiment file's `env.reacher` section (`observation`
    "image" or "state", `safety` "reactive", "qp" or "none", ...), same defaults, and
    `frame_stack` (replay.frame_stack: frames stacked in an image observation, default 1).
    With `observation="image"` the observation is a Dict of `image` (uint8, (H, W, 3·K), the
    K last frames oldest first along the last axis) and `proprioception` (float32); with
    "state" it is the state vector, the target's position included. The episode is
    truncated after `episode_steps` (150) steps; the safety filter's exits and the reward
    terms are in `info`.
    """

    _task = "reacher"
    _env_id = "armrl/TorqueReacher-v0"
