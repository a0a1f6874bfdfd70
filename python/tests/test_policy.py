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


def test_load_policy_names_what_is_not_a_run(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        armrl.load_policy(tmp_path)
