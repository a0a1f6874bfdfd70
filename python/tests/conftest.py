"""Fixtures shared by the package's tests."""

from __future__ import annotations

import pathlib
import subprocess

import pytest

from test_envs import armrl_bin
from test_gym_actor import experiment


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory) -> pathlib.Path:
    """A 3000-step SAC run whose two actors step Pusher-v5 from Python."""
    tmp = tmp_path_factory.mktemp("gym-run")
    runs = tmp / "runs"
    subprocess.run(
        [armrl_bin(), "train", experiment(tmp), "--runs-dir", runs, "--quiet", "--eval-episodes", "0"],
        check=True, timeout=300,
    )
    (run,) = (runs / "gymnasium-pusher").iterdir()
    return run
