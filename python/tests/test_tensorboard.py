"""A run's TensorBoard event files, read by TensorBoard's own reader (EventAccumulator): the
tags a TensorBoard user expects, and the steps and values of episodes.csv and learner.csv."""

from __future__ import annotations

import csv
import json
import pathlib
import subprocess

import numpy as np
from tensorboard.backend.event_processing import event_accumulator

from test_envs import armrl_bin

REPO = pathlib.Path(__file__).resolve().parents[2]


def _train(tmp_path: pathlib.Path, experiment: str, eval_episodes: int = 0) -> pathlib.Path:
    runs = tmp_path / "runs"
    subprocess.run(
        [armrl_bin(), "train", REPO / "deploy/experiments" / f"{experiment}.yaml",
         "--runs-dir", runs, "--quiet", "--eval-episodes", str(eval_episodes)],
        check=True, timeout=300,
    )
    (run,) = (runs / experiment).iterdir()
    return run


def _rows(path: pathlib.Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _f32(x) -> np.float32:
    return np.float32(float(x))


def test_a_ppo_smoke_runs_event_files_hold_its_csvs(tmp_path):
    run = _train(tmp_path, "smoke-ppo", eval_episodes=2)
    acc = event_accumulator.EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in ["episode/return", "episode/final_distance_cm", "episode/length",
                "learner/value_loss", "learner/kl", "learner/entropy",
                "learner_by_update/value_loss", "learner_by_update/updates_per_s",
                "learner/policy_lag", "learner_by_update/replay_size"]:
        assert tag in tags, sorted(tags)
    # PPO's statistics under PPO's names only.
    assert not any(t.endswith(("critic_loss", "/alpha")) for t in tags), sorted(tags)

    episodes = _rows(run / "episodes.csv")
    returns = acc.Scalars("episode/return")
    assert len(returns) == len(episodes) > 0
    for event, row in zip(returns, episodes):
        assert np.float32(event.value) == _f32(row["return"])
    distances = acc.Scalars("episode/final_distance_cm")
    for event, row in zip(distances, episodes):
        assert abs(event.value - 100 * float(row["final_distance_m"])) < 1e-3
    # Steps are env steps, increasing; wall times are this run's.
    steps = [e.step for e in returns]
    assert steps == sorted(steps) and steps[-1] <= 4000
    assert all(abs(e.wall_time - returns[0].wall_time) < 600 for e in returns)

    learner = _rows(run / "learner.csv")
    kl = acc.Scalars("learner_by_update/kl")
    assert len(kl) == len(learner) > 0
    for event, row in zip(kl, learner):
        assert event.step == int(row["updates"])
        assert np.float32(event.value) == _f32(row["kl"])

    # The evaluation at the end, at the run's env steps, as its report has it.
    summary = json.loads((run / "summary.json").read_text())
    (report,) = run.glob("eval-*.json")
    report = json.loads(report.read_text())
    (median,) = acc.Scalars("eval/final_distance_cm_median")
    assert median.step == summary["env_steps"]
    assert abs(median.value - 100 * report["final_distance_m"]["median"]) < 1e-3
    (within,) = acc.Scalars("eval/success_within_2cm")
    assert abs(within.value - report["success_rate"]["within_2cm"]) < 1e-6


def test_record_tensorboard_false_writes_no_event_file(tmp_path):
    text = (REPO / "deploy/experiments/smoke.yaml").read_text()
    exp = tmp_path / "smoke.yaml"
    exp.write_text(text + "\nrecord:\n  tensorboard: false\n" if "record:" not in text
                   else text.replace("record:", "record:\n  tensorboard: false", 1))
    runs = tmp_path / "runs"
    subprocess.run(
        [armrl_bin(), "train", exp, "--runs-dir", runs, "--quiet", "--eval-episodes", "0"],
        check=True, timeout=300,
    )
    (run,) = (runs / "smoke").iterdir()
    assert not (run / "tb").exists()
