#!/usr/bin/env python3
"""Baselines of `armrl bench env`: Gymnasium's MuJoCo environments stepping with uniformly
random actions on one core, measured the same way as armrl's environments (steps per second
of env.step, resets included when episodes end). `--render W H` also renders an RGB frame of
W x H pixels after every step (software OpenGL: MUJOCO_GL=egl through Mesa's llvmpipe when
there is no GPU), as a visual task must.

  python3 -m venv .venv && .venv/bin/pip install "gymnasium[mujoco]"
  .venv/bin/python deploy/bench/gym_pusher_baseline.py --steps 20000
  MUJOCO_GL=egl .venv/bin/python deploy/bench/gym_pusher_baseline.py --env Reacher-v5 --render 160 90

Prints one JSON line: {"env", "steps", "steps_per_s", "render", "mujoco", "gymnasium"}.
"""
import argparse, json, os, time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
import gymnasium as gym
import mujoco
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="Pusher-v5")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--render", type=int, nargs=2, metavar=("W", "H"))
    a = ap.parse_args()
    if a.render:
        env = gym.make(a.env, render_mode="rgb_array", width=a.render[0], height=a.render[1])
    else:
        env = gym.make(a.env)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, size=(1024,) + low.shape).astype(np.float32)

    def step(i):
        _, _, term, trunc, _ = env.step(actions[i % 1024])
        if a.render:
            frame = env.render()
            assert frame.shape == (a.render[1], a.render[0], 3)
        if term or trunc:
            env.reset()

    for i in range(200):
        step(i)
    t = time.perf_counter()
    for i in range(a.steps):
        step(i)
    dt = time.perf_counter() - t
    print(json.dumps({"env": a.env, "steps": a.steps, "steps_per_s": a.steps / dt,
                      "render": a.render, "mujoco": mujoco.__version__,
                      "gymnasium": gym.__version__}))


if __name__ == "__main__":
    main()
