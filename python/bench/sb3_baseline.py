#!/usr/bin/env python3
"""Stable-Baselines3 beside armrl's learners, on the same environments, settings and
evaluation (`deploy/results/python.md`): SB3's SAC or PPO trains on one core (one torch
thread, one env) for a number of env steps, is evaluated with `armrl.evaluate` (its
deterministic policy on `armrl eval`'s evaluation seeds) at a few points and at the end, and
reports return, final distance and wall-clock time as one JSON file.

The settings mirror an armrl experiment file (`--like`):

- `pusher-v5-sac`: deploy/experiments/gymnasium-pusher-v5-sac.yaml (CleanRL's SAC):
  Pusher-v5, 256-256, batch 256, one update per env step, 5000 random steps, actor lr 3e-4,
  critic and alpha lr 1e-3, alpha tuned from 1, gamma 0.99, tau 0.005.
- `pusher-sac`: deploy/experiments/sac-pusher-cube-jointvel.yaml on armrl/Pusher-v0:
  128-128, batch 128, one update per env step, lr 3e-4, 3-step returns, observations
  normalised (VecNormalize, running mean/std; armrl's normaliser also runs), 5000 random
  steps. (armrl also evaluates an average of the policy's last 5000 updates; SB3 has none.)
- `pusher-ppo`: deploy/experiments/pusher-cube-jointvel.yaml (the main job) on
  armrl/Pusher-v0: separate 64-64 ReLU policy and value MLPs, 8192 steps per batch, 10
  epochs of minibatch 256 (until 2026-12-23: 2048 and 64, the paper's; the SB3 rows of
  deploy/results/python.md were measured so), lr 3e-4 annealed linearly to 0, GAE 0.95,
  gamma 0.99, clip 0.2, entropy 0.001, log sigma from 0, observations normalised. (armrl's
  PPO adds the pusher paper's fixed KL penalty, beta 0.01, to the clipped loss; SB3's PPO
  has no KL penalty.
  Since 2026-12-23 the main job also stops its policy's epochs at a KL of 1.5 x 0.05 and
  adds a bounds loss on the mean; SB3's target_kl would stop its value epochs too, so it
  is left unset here.) `--envs N` runs the envs in a SubprocVecEnv of N processes, 8192 / N
  steps each per batch, as the main job's actors do (`armrl bench e2e --algorithm ppo`
  passes its actor count).

  python3 -m venv sb3 && sb3/bin/pip install torch stable-baselines3 "gymnasium[mujoco]" ./python
  sb3/bin/python python/bench/sb3_baseline.py --like pusher-v5-sac --steps 100000 -o sb3.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np
import torch
import stable_baselines3 as sb3
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

import armrl
from armrl.gym_actor import task_distance

PUSHER = dict(object="cube", control="joint_velocity", start="near", features="simple")


class LrSAC(SAC):
    """SAC with CleanRL's separate learning rates (SB3 takes one for every optimiser)."""

    def __init__(self, *args, actor_lr: float, critic_lr: float, alpha_lr: float, **kwargs):
        self._lrs = (actor_lr, critic_lr, alpha_lr)
        super().__init__(*args, learning_rate=actor_lr, **kwargs)

    def _update_learning_rate(self, optimizers):
        actor_lr, critic_lr, alpha_lr = self._lrs
        for opt, lr in ((self.actor.optimizer, actor_lr), (self.critic.optimizer, critic_lr),
                        (self.ent_coef_optimizer, alpha_lr)):
            if opt is not None:
                for group in opt.param_groups:
                    group["lr"] = lr
        self.logger.record("train/learning_rate", actor_lr)


def build(like: str, env: VecNormalize | DummyVecEnv | SubprocVecEnv, seed: int):
    if like == "pusher-v5-sac":
        return LrSAC("MlpPolicy", env, actor_lr=3e-4, critic_lr=1e-3, alpha_lr=1e-3,
                     buffer_size=1_000_000, learning_starts=5000, batch_size=256, tau=0.005,
                     gamma=0.99, train_freq=1, gradient_steps=1, ent_coef="auto_1.0",
                     policy_kwargs=dict(net_arch=[256, 256]), seed=seed, device="cpu")
    if like == "pusher-sac":
        return SAC("MlpPolicy", env, learning_rate=3e-4, buffer_size=1_000_000,
                   learning_starts=5000, batch_size=128, tau=0.005, gamma=0.99, train_freq=1,
                   gradient_steps=1, ent_coef="auto_1.0", n_steps=3,
                   policy_kwargs=dict(net_arch=[128, 128]), seed=seed, device="cpu")
    if like == "pusher-ppo":
        # 8192 steps per batch over all envs, as the main job's batch is over its actors.
        return PPO("MlpPolicy", env, learning_rate=lambda left: 3e-4 * left, n_steps=8192 // env.num_envs,
                   batch_size=256, n_epochs=10, gamma=0.99, gae_lambda=0.95, clip_range=0.2,
                   ent_coef=0.001, policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]),
                                                      activation_fn=torch.nn.ReLU, log_std_init=0.0),
                   seed=seed, device="cpu")
    raise SystemExit(f"--like {like!r}: expected pusher-v5-sac, pusher-sac or pusher-ppo")


def make_env(like: str) -> gym.Env:
    import armrl  # noqa: F401  registers armrl/Pusher-v0, in a SubprocVecEnv's env process too
    return gym.make("Pusher-v5") if like == "pusher-v5-sac" else gym.make("armrl/Pusher-v0", **PUSHER)


class Progress(BaseCallback):
    """Training episodes (return, final distance) and evaluations at the given env steps;
    the evaluation's time is kept out of the training wall time."""

    def __init__(self, like: str, eval_at: list[int], eval_episodes: int, vecnorm):
        super().__init__()
        self.like, self.eval_at, self.eval_episodes, self.vecnorm = like, sorted(eval_at), eval_episodes, vecnorm
        self.episodes: list[dict] = []
        self.evals: list[dict] = []
        self.eval_s = 0.0
        self.t0 = time.perf_counter()
        self.returns = 0.0

    def train_wall_s(self) -> float:
        return time.perf_counter() - self.t0 - self.eval_s

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self.returns += float(self.locals["rewards"][0])
        if self.locals["dones"][0]:
            self.episodes.append({"env_steps": self.num_timesteps, "wall_s": round(self.train_wall_s(), 3),
                                  "return": self.returns, "final_distance_m": task_distance(info)})
            self.returns = 0.0
            if len(self.episodes) % 20 == 0:
                last = self.episodes[-20:]
                print(f"{self.num_timesteps} env steps, {self.train_wall_s():.0f} s: mean return of the last 20 "
                      f"{np.mean([e['return'] for e in last]):.2f}, median final distance "
                      f"{100 * np.median([e['final_distance_m'] for e in last]):.1f} cm", flush=True)
        if self.eval_at and self.num_timesteps >= self.eval_at[0]:
            self.eval_at.pop(0)
            self.evaluate()
        return True

    def evaluate(self) -> dict:
        t = time.perf_counter()
        report = evaluate(self.model, self.like, self.eval_episodes, self.vecnorm)
        self.eval_s += time.perf_counter() - t
        report = {"env_steps": self.num_timesteps, "train_wall_s": round(self.train_wall_s(), 3), **report}
        self.evals.append(report)
        print(f"eval at {self.num_timesteps}: mean return {report['mean_return']:.2f}, median final distance "
              f"{100 * report['final_distance_m']['median']:.2f} cm, within 2 cm "
              f"{100 * report['success_rate']['within_2cm']:.0f} %", flush=True)
        return report


def evaluate(model, like: str, episodes: int, vecnorm) -> dict:
    """The model's deterministic policy through `armrl.evaluate` (armrl eval's seeds), the
    observations normalised by the training statistics (frozen) where it learnt so."""

    def act(obs):
        o = np.asarray(obs, dtype=np.float32)[None]
        if vecnorm is not None:
            o = vecnorm.normalize_obs(o)
        action, _ = model.predict(o, deterministic=True)
        return action[0]

    env = make_env(like)
    try:
        return armrl.evaluate(act, env, episodes)
    finally:
        env.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--like", required=True, choices=["pusher-v5-sac", "pusher-sac", "pusher-ppo"])
    ap.add_argument("--steps", type=int, required=True, help="env steps to train")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--envs", type=int, default=1,
                    help="env processes (SubprocVecEnv) for pusher-ppo, as the main job's actors; "
                         "1: one env in this process (DummyVecEnv)")
    ap.add_argument("--eval-episodes", type=int, default=50, help="0: no evaluation (speed only)")
    ap.add_argument("--eval-at", type=int, nargs="*", default=[], help="env steps of the intermediate evaluations")
    ap.add_argument("-o", "--out", required=True, help="the JSON report")
    a = ap.parse_args()
    torch.set_num_threads(1)

    def factory():
        return make_env(a.like)

    if a.envs < 1 or (a.envs > 1 and a.like != "pusher-ppo") or 8192 % a.envs:
        ap.error(f"--envs {a.envs}: more than one env is for --like pusher-ppo, and 8192 steps per batch must divide among them")
    # Each env process runs its own one-threaded simulation, as an armrl actor does.
    env = DummyVecEnv([factory]) if a.envs == 1 else SubprocVecEnv([factory] * a.envs, start_method="forkserver")
    vecnorm = None
    if a.like != "pusher-v5-sac":
        env = vecnorm = VecNormalize(env, norm_obs=True, norm_reward=False, clip_obs=1e6)
    model = build(a.like, env, a.seed)
    progress = Progress(a.like, a.eval_at, a.eval_episodes, vecnorm)
    model.learn(total_timesteps=a.steps, callback=progress)
    train_s = progress.train_wall_s()
    env_steps = int(model.num_timesteps)  # PPO rounds up to whole batches
    updates = int(model._n_updates)
    if a.like == "pusher-ppo":
        # SB3 counts a PPO epoch as an update; armrl counts minibatch steps.
        updates *= model.n_steps * model.n_envs // model.batch_size
    if vecnorm is not None:
        vecnorm.training = False
    final = evaluate(model, a.like, a.eval_episodes, vecnorm) if a.eval_episodes > 0 else None
    report = {
        "like": a.like, "envs": a.envs, "env_steps": env_steps, "seed": a.seed, "train_wall_s": train_s,
        "env_steps_per_s": env_steps / train_s, "updates": updates,
        "versions": {"stable_baselines3": sb3.__version__, "torch": torch.__version__,
                     "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
                     "gymnasium": gym.__version__, "armrl": armrl.__version__, "python": platform.python_version()},
        "final_eval": final, "evals": progress.evals, "episodes": progress.episodes,
    }
    with open(a.out, "w") as f:
        json.dump(report, f)
    print(f"done: {env_steps} env steps in {train_s:.0f} s ({env_steps / train_s:.1f}/s)", flush=True)
    if final is not None:
        print(f"eval {a.eval_episodes} episodes: mean return {final['mean_return']:.2f}, median final distance "
              f"{100 * final['final_distance_m']['median']:.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
