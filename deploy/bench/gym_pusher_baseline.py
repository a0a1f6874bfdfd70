#!/usr/bin/env python3
"""Baseline of `armrl bench env`: Gymnasium's MuJoCo Pusher-v5 stepping with uniformly random
actions on one core, measured the same way as armrl's environments (steps per second of
env.step, resets included when episodes end).

  python3 -m venv .venv && .venv/bin/pip install "gymnasium[mujoco]"
  .venv/bin/python deploy/bench/gym_pusher_baseline.py --steps 20000

Prints one JSON line: {"env", "steps", "steps_per_s", "mujoco", "gymnasium"}.
"""
import argparse, json, os, time

os.environ.setdefault("OMP_NUM_THREADS", "1")
import gymnasium as gym
import mujoco
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="Pusher-v5")
    ap.add_argument("--steps", type=int, default=20000)
    a = ap.parse_args()
    env = gym.make(a.env)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, size=(1024,) + low.shape).astype(np.float32)
    for i in range(200):
        _, _, term, trunc, _ = env.step(actions[i % 1024])
        if term or trunc:
            env.reset()
    t = time.perf_counter()
    for i in range(a.steps):
        _, _, term, trunc, _ = env.step(actions[i % 1024])
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t
    print(json.dumps({"env": a.env, "steps": a.steps, "steps_per_s": a.steps / dt,
                      "mujoco": mujoco.__version__, "gymnasium": gym.__version__}))


if __name__ == "__main__":
    main()
