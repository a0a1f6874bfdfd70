"""The Python actor of armrl's `gymnasium` task: any Gymnasium environment with Box spaces
as an actor of an `armrl train` run.

The supervisor starts actors as it always does (`armrl role actor`); for the `gymnasium`
task that process becomes ``<env.gymnasium.python> -m armrl.gym_actor run ...``, which
builds the environment and hands it to the actor role of the extension module: the same
Rust loop, iceoryx2 ports, heartbeats, policy inference and summary as a Rust actor. The
supervisor restarts it, counts it and stops it like any other actor.

``inspect`` is what `armrl check` and `armrl train` ask first: the environment's spaces,
or why armrl's learner cannot take them.

  python -m armrl.gym_actor inspect --id Pusher-v5 [--kwargs JSON]
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np


def _refuse(message: str) -> None:
    print(f"armrl.gym_actor: {message}", file=sys.stderr)
    raise SystemExit(2)


def make(env_id: str, kwargs: dict):
    """`gymnasium.make(env_id, **kwargs)`, its errors as one line naming the id."""
    try:
        import gymnasium as gym
    except ImportError:
        _refuse(f"{sys.executable} has no gymnasium: pip install gymnasium into it")
    try:
        return gym.make(env_id, **kwargs)
    except Exception as e:  # noqa: BLE001 - any failure of the user's env is reported
        _refuse(f"gymnasium.make({env_id!r}, **{kwargs!r}) failed: {type(e).__name__}: {e}")


def check_spaces(env_id: str, env) -> tuple[int, int]:
    """The lengths of the flattened observation and of the action; refuses spaces armrl's
    learner cannot take (it learns continuous actions from float vectors)."""
    from gymnasium import spaces

    obs, act = env.observation_space, env.action_space
    numeric = isinstance(obs, spaces.Box) and (np.issubdtype(obs.dtype, np.floating) or np.issubdtype(obs.dtype, np.integer))
    if not numeric:
        _refuse(f"{env_id}: observation space {obs}: armrl's learner takes a Box of numbers")
    if not isinstance(act, spaces.Box) or len(act.shape) != 1:
        _refuse(f"{env_id}: action space {act}: armrl's learner takes a one-dimensional Box of continuous actions")
    return int(np.prod(obs.shape)), int(act.shape[0])


def task_distance(info: dict) -> float:
    """An episode's task distance from a step's `info`: `task_distance_m` (armrl's envs),
    else `-reward_dist` (Gymnasium's MuJoCo Pusher and Reacher), else NaN."""
    if "task_distance_m" in info:
        return float(info["task_distance_m"])
    if "reward_dist" in info:
        return -float(info["reward_dist"])
    return math.nan


def gymnasium_seed(seed: int) -> int:
    """An armrl episode seed (64 bits) as a Gymnasium env takes it: some envs' generators
    take seeds below 2**63 only."""
    return int(seed) % (1 << 63)


class ActionScale:
    """Actions in [-1, 1] (the learner's) to `space`'s bounds, where they are finite."""

    def __init__(self, space):
        low = np.asarray(space.low, dtype=np.float64)
        high = np.asarray(space.high, dtype=np.float64)
        finite = np.isfinite(low) & np.isfinite(high)
        self.centre = np.where(finite, (low + high) / 2, 0.0)
        self.half = np.where(finite, (high - low) / 2, 1.0)
        self.dtype = space.dtype

    def __call__(self, action) -> np.ndarray:
        return (self.centre + self.half * np.asarray(action, dtype=np.float64)).astype(self.dtype)


class Stepper:
    """The environment as the extension steps it: flat float32 observations, actions in
    [-1, 1] scaled to the action space's bounds (`ActionScale`), and the task's distance of
    each step (`task_distance`)."""

    def __init__(self, env):
        self.env = env
        self.scale = ActionScale(env.action_space)

    @staticmethod
    def _flat(obs) -> bytes:
        return np.asarray(obs, dtype=np.float32).reshape(-1).astype("<f4").tobytes()

    def reset(self, seed: int):
        obs, info = self.env.reset(seed=gymnasium_seed(seed))
        return self._flat(obs), task_distance(info)

    def step(self, action: bytes):
        a = np.frombuffer(action, dtype="<f4")
        obs, reward, terminated, truncated, info = self.env.step(self.scale(a))
        return self._flat(obs), float(reward), bool(terminated), bool(truncated), task_distance(info)


def _control_dt(env) -> float:
    fps = (getattr(env, "metadata", None) or {}).get("render_fps")
    return 1.0 / fps if fps else 0.05


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m armrl.gym_actor", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    ins = sub.add_parser("inspect", help="print the environment's spaces as JSON")
    ins.add_argument("--id", required=True)
    ins.add_argument("--kwargs", default="{}")
    run = sub.add_parser("run", help="run one actor of a run (the supervisor starts these)")
    run.add_argument("--run-dir", required=True)
    run.add_argument("--id", type=int, required=True)
    run.add_argument("--incarnation", type=int, default=0)
    run.add_argument("--env-steps-done", type=int, default=0)
    run.add_argument("--first-episode", type=int, default=0)
    a = ap.parse_args(argv)

    if a.command == "inspect":
        env = make(a.id, json.loads(a.kwargs))
        obs_dim, action_dim = check_spaces(a.id, env)
        spec = getattr(env, "spec", None)
        print(json.dumps({
            "obs_dim": obs_dim,
            "action_dim": action_dim,
            "max_episode_steps": getattr(spec, "max_episode_steps", None),
        }))
        env.close()
        return 0

    try:
        from . import _native
    except ImportError as e:
        _refuse(f"the armrl package's extension cannot be loaded: {e}")
    section = json.loads(_native.gymnasium_section(a.run_dir))
    env_id, kwargs = section["id"], section["kwargs"]
    env = make(env_id, kwargs)
    obs_dim, action_dim = check_spaces(env_id, env)
    _native.run_gymnasium_actor(
        a.run_dir, a.id, a.incarnation, a.env_steps_done, a.first_episode,
        Stepper(env), env_id, obs_dim, action_dim, _control_dt(env),
    )
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
