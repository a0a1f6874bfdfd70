"""Gymnasium environments as actors of an `armrl train` run: Gymnasium's MuJoCo Pusher-v5
stepped by Python actor processes through the real supervisor, replay and learner."""

from __future__ import annotations

import csv
import json
import pathlib
import subprocess
import sys

import pytest

from test_envs import armrl_bin

EXPERIMENT = """\
experiment: gymnasium-pusher
seed: 1
total_env_steps: 3000
actors:
  count: 2
  learning_starts: 400
env:
  task: gymnasium
  gymnasium:
    id: {env_id}
    python: {python}
replay:
  capacity: 10000
  min_size_to_sample: 200
  samples_per_insert: 16.0
  error_buffer: 512.0
learner:
  hidden: [32, 32]
  batch_size: 32
  publish_weights_every: 5
  stats_every: 20
  checkpoint_every: 500
supervisor:
  progress_interval_s: 1.0
"""


def experiment(tmp_path: pathlib.Path, env_id: str = "Pusher-v5", python: str = sys.executable) -> pathlib.Path:
    path = tmp_path / "gym.yaml"
    path.write_text(EXPERIMENT.format(env_id=env_id, python=python))
    return path


def test_python_actors_step_a_gymnasium_env_and_every_count_matches(trained_run):
    summary = json.loads((trained_run / "summary.json").read_text())
    assert summary["status"] == "completed", summary.get("failure")
    assert summary["env_steps"] == 3000
    assert summary["deaths"] == [] and summary["restarts"]["actors"] == 0
    actors = [json.loads((trained_run / "roles" / f"actor-{i}.json").read_text()) for i in (0, 1)]
    assert sum(a["env_steps"] for a in actors) == 3000
    for a in actors:
        assert a["steps_sent"] == a["steps_acknowledged"] > a["env_steps"]
        assert a["policy_steps"] > 0 and a["weights_loaded"] > 0
    assert summary["steps_sent"] == sum(a["steps_sent"] for a in actors)
    assert summary["replay"]["inserts_total"] == summary["steps_sent"]
    assert summary["replay"]["lost_total"] == 0 and summary["replay"]["rejected_total"] == 0
    with open(trained_run / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    # Pusher-v5 truncates at 100 steps; its distance comes from info["reward_dist"].
    assert len(rows) == summary["episodes"] == 30
    assert all(int(r["length"]) == 100 for r in rows)
    assert all(0.0 < float(r["final_distance_m"]) < 1.0 for r in rows)
    assert {int(r["actor_id"]) for r in rows} == {0, 1}
    assert list((trained_run / "checkpoints").glob("sac-*.safetensors"))


def test_check_refuses_what_the_learner_cannot_take_naming_it(tmp_path):
    def check(**kw):
        out = subprocess.run([armrl_bin(), "check", experiment(tmp_path, **kw)], capture_output=True, text=True)
        return out.returncode, out.stderr

    code, err = check()
    assert code == 0, err
    code, err = check(env_id="CartPole-v1")
    assert code == 2 and "action space Discrete(2)" in err
    code, err = check(env_id="FrozenLake-v1")
    assert code == 2 and "observation space Discrete(16)" in err
    code, err = check(env_id="NoSuchEnv-v0")
    assert code == 2 and "NoSuchEnv" in err
    code, err = check(python="/nonexistent/python3")
    assert code == 2 and "env.gymnasium.python" in err and "/nonexistent/python3" in err


def test_a_python_without_the_package_is_named(tmp_path):
    bare = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", bare], check=True)
    out = subprocess.run(
        [armrl_bin(), "check", experiment(tmp_path, python=str(bare / "bin" / "python"))],
        capture_output=True, text=True,
    )
    assert out.returncode == 2
    assert "lacks the armrl package" in out.stderr and str(bare) in out.stderr


def test_every_shipped_gymnasium_experiment_is_valid(tmp_path):
    """deploy/experiments/ files of the gymnasium task, with this test's Python."""
    from test_envs import ROOT

    shipped = [p for p in (ROOT / "deploy" / "experiments").rglob("*.yaml") if "task: gymnasium" in p.read_text()]
    assert shipped
    for path in shipped:
        lines = [
            f"    python: {sys.executable}" if line.strip().startswith("python:") else line
            for line in path.read_text().splitlines()
        ]
        copy = tmp_path / path.name
        copy.write_text("\n".join(lines) + "\n")
        out = subprocess.run([armrl_bin(), "check", copy], capture_output=True, text=True)
        assert out.returncode == 0, f"{path}: {out.stderr}"
