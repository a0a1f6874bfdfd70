"""A trained policy from Python: `armrl.load_policy` on a run's checkpoint in a plain
Gymnasium loop, and `armrl.eval` against `armrl eval` on the same run."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import armrl
from test_envs import ROOT, armrl_bin


@pytest.fixture(scope="module")
def pusher_run(tmp_path_factory):
    """A short SAC run of armrl's own pusher (deploy/experiments/smoke.yaml)."""
    runs = tmp_path_factory.mktemp("pusher-run") / "runs"
    subprocess.run(
        [armrl_bin(), "train", ROOT / "deploy" / "experiments" / "smoke.yaml", "--runs-dir", runs,
         "--total-env-steps", "1500", "--quiet", "--eval-episodes", "0"],
        check=True, timeout=300,
    )
    (run,) = (runs / "smoke").iterdir()
    return run


def test_load_policy_acts_in_a_plain_gymnasium_loop(trained_run):
    (checkpoint, *_) = sorted((trained_run / "checkpoints").glob("sac-*.safetensors"), reverse=True)
    policy = armrl.load_policy(checkpoint)
    assert (policy.task, policy.algorithm) == ("gymnasium", "sac")
    assert policy.checkpoint == str(checkpoint)
    env = policy.make_env()
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        action = policy(obs)
        assert action.shape == env.action_space.shape and env.action_space.contains(action)
        # Deterministic.
        np.testing.assert_array_equal(action, policy(obs))
        obs, *_ = env.step(action)
    # Sampled as the actors sample: seeded, within the bounds, not the deterministic action.
    noisy = armrl.load_policy(checkpoint, deterministic=False, seed=3)
    again = armrl.load_policy(checkpoint, deterministic=False, seed=3)
    samples = [noisy(obs) for _ in range(3)]
    for a, b in zip(samples, (again(obs) for _ in range(3))):
        np.testing.assert_array_equal(a, b)
        assert env.action_space.contains(a)
    assert not np.array_equal(samples[0], samples[1])
    assert not np.array_equal(samples[0], policy(obs))
    # The run directory gives its newest checkpoint.
    assert armrl.load_policy(trained_run).checkpoint == str(checkpoint)


def test_eval_from_python_mirrors_armrl_eval(pusher_run):
    subprocess.run([armrl_bin(), "eval", pusher_run, "--episodes", "3", "--no-mcap"], check=True,
                   capture_output=True)
    (report,) = pusher_run.glob("eval-*.json")
    rust = json.loads(report.read_text())
    py = armrl.eval(pusher_run, episodes=3)
    # The same seeds, env, policy and inference: the same episodes.
    assert py["distances_m"] == pytest.approx(rust["distances_m"], abs=0)
    assert py["final_distance_m"]["median"] == pytest.approx(rust["final_distance_m"]["median"])
    assert py["success_rate"] == pytest.approx(rust["success_rate"])
    assert py["mean_return"] == pytest.approx(rust["mean_return"], rel=1e-6)


def test_evaluate_runs_any_callable_on_the_evaluation_seeds(pusher_run):
    # A policy from outside armrl (here a wrapper, as a Stable-Baselines3 model's predict
    # would be) meets the same episodes as armrl's own evaluation.
    policy = armrl.load_policy(pusher_run)
    env = policy.make_env()
    outside = armrl.evaluate(lambda obs: policy(obs), env, episodes=2)
    assert outside["distances_m"] == armrl.eval(pusher_run, episodes=2)["distances_m"]
    assert outside["seeds"] == [armrl._native.eval_seed(i) for i in range(2)]
    # A Gymnasium env (not armrl's) takes the seeds as the gymnasium task's actors do.
    zero = armrl.evaluate(lambda obs: np.zeros(7, np.float32), armrl.gym_actor.make("Pusher-v5", {}), 2)
    assert zero["seeds"] == [armrl.gym_actor.gymnasium_seed(s) for s in outside["seeds"]]
    assert zero["returns"] == armrl.evaluate(lambda obs: np.zeros(7, np.float32),
                                             armrl.gym_actor.make("Pusher-v5", {}), 2)["returns"]


def test_load_policy_names_what_is_not_a_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        armrl.load_policy(tmp_path)
