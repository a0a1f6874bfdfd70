"""A trained policy of an `armrl train` run as a Python callable, and `armrl.eval`, which
mirrors `armrl eval`: the deterministic policy on the evaluation seeds, the task's final
distance as median, p90 and success rates."""

from __future__ import annotations

import json
import math
import os
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from . import _native
from .gym_actor import ActionScale, gymnasium_seed, task_distance


class Policy:
    """`obs -> action` with a run's trained policy: the same Rust inference the actors run.
    Deterministic by default (SAC's squashed mean, PPO's mean clipped); with
    `deterministic=False`, sampled as the actors sample (SAC's squashed Gaussian, PPO's
    Gaussian clipped), from a generator seeded by `seed`. Takes the observations of the
    run's environment (`make_env()`): a float vector, or for an image policy the Dict of
    `image` (H, W, 3·K) and `proprioception`; returns the env's action (for a Gymnasium
    task, scaled to its action space's bounds as the actors scaled it)."""

    def __init__(self, native: Any, *, deterministic: bool = True, seed: int | None = None):
        self._native = native
        self.deterministic = deterministic
        self._rng = np.random.default_rng(seed)
        self.env_config = json.loads(native.env)
        self.task = self.env_config["task"]
        self.algorithm = native.algorithm
        self.checkpoint = native.checkpoint
        self.averaged = native.averaged
        self._scale = None
        if self.task == "gymnasium":
            env = self.make_env()
            self._scale = ActionScale(env.action_space)
            env.close()

    def make_env(self, **kwargs: Any) -> gym.Env:
        """The run's environment, as its actors built it (`kwargs` go to `gymnasium.make`)."""
        if self.task == "gymnasium":
            g = self.env_config["gymnasium"]
            return gym.make(g["id"], **{**g["kwargs"], **kwargs})
        if self.task == "pusher":
            return gym.make("armrl/Pusher-v0", **{**self.env_config["pusher"], **kwargs})
        section = dict(self.env_config["reacher"])
        if section.get("observation") == "image":
            kwargs.setdefault("frame_stack", self._native.frame_stack)
        return gym.make("armrl/TorqueReacher-v0", **{**section, **kwargs})

    def __call__(self, obs: Any) -> np.ndarray:
        if isinstance(obs, dict):
            image = np.asarray(obs["image"], dtype=np.uint8)
            h, w, ck = image.shape
            # (H, W, 3·K) → the stack as the actors keep it: K frames, oldest first.
            frames = image.reshape(h, w, ck // 3, 3).transpose(2, 0, 1, 3).tobytes()
            state = obs["proprioception"]
        else:
            frames, state = None, obs
        flat = np.asarray(state, dtype="<f4").reshape(-1).tobytes()
        noise = None
        if not self.deterministic:
            noise = self._rng.standard_normal(self._native.action_dim, dtype=np.float32).astype("<f4").tobytes()
        a = np.frombuffer(self._native.act(flat, frames, noise), dtype="<f4")
        return self._scale(a) if self._scale is not None else a.copy()


def load_policy(path: str | os.PathLike, *, newest: bool = False, deterministic: bool = True,
                seed: int | None = None) -> Policy:
    """The trained policy of `path`: a run directory of `armrl train` (its newest
    checkpoint) or a checkpoint file in one. With `newest`, the checkpoint's newest weights
    rather than the averaged ones it carries (`learner.policy_average_updates`). With
    `deterministic=False` it samples its actions as the actors do, from a generator seeded
    by `seed`."""
    return Policy(_native.NativePolicy(os.fspath(path), newest), deterministic=deterministic, seed=seed)


def evaluate(act: Callable[[Any], Any], env: gym.Env, episodes: int = 20) -> dict[str, Any]:
    """`act` (any `obs -> action`: an armrl `Policy`, a Stable-Baselines3 model's
    deterministic `predict`, a script) on `episodes` episodes of `env` with `armrl eval`'s
    evaluation seeds, so that policies from different learners meet the same episodes.
    armrl's own envs take the seed as is (the Rust env's episode with that seed); other
    Gymnasium envs take it reduced by `gymnasium_seed`, as the `gymnasium` task's actors
    do. Returns the final task distance (median, p90, metres), the success rates within 1
    and 2 cm, the mean return, and every episode's distance, return and seed."""
    from .envs import ArmrlEnv

    native_seeds = isinstance(env.unwrapped, ArmrlEnv)
    distances, returns, seeds = [], [], []
    for ep in range(episodes):
        seed = _native.eval_seed(ep)
        if not native_seeds:
            seed = gymnasium_seed(seed)
        seeds.append(seed)
        obs, info = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        distances.append(task_distance(info))
        returns.append(total)
    d = np.array(distances, dtype=np.float64)
    known = d[~np.isnan(d)]
    return {
        "episodes": episodes,
        "final_distance_m": {
            "median": float(np.median(known)) if known.size else math.nan,
            "p90": float(np.quantile(known, 0.9)) if known.size else math.nan,
        },
        "success_rate": {
            "within_1cm": float(np.mean(known <= 0.01)) if known.size else math.nan,
            "within_2cm": float(np.mean(known <= 0.02)) if known.size else math.nan,
        },
        "mean_return": float(np.mean(returns)),
        "distances_m": distances,
        "returns": returns,
        "seeds": seeds,
    }


def eval(path: str | os.PathLike, episodes: int = 20, *, newest: bool = False) -> dict[str, Any]:  # noqa: A001
    """Mirrors `armrl eval RUN_DIR`: the run's deterministic policy on `episodes` fresh
    episodes (the same evaluation seeds, `evaluate`), in the run's environment built from
    Python, with the checkpoint used."""
    policy = load_policy(path, newest=newest)
    env = policy.make_env()
    try:
        report = evaluate(policy, env, episodes)
    finally:
        env.close()
    return {"checkpoint": policy.checkpoint, "averaged": policy.averaged, **report}
