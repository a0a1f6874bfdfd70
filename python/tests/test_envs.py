"""armrl's Gymnasium environments: Gymnasium's own checker on every configuration class,
seeded episodes against the Rust env (the `armrl` binary's `env-digest`), and bad input."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import armrl

ROOT = pathlib.Path(__file__).resolve().parents[2]

PUSHER_CASES = [
    {"control": c, "object": "cube"} for c in ("joint_velocity", "joint_position", "ee_velocity", "ee_position")
] + [
    {"object": "sphere"},
    {"start": "far", "features": "full"},
    {"control": "ee_position", "ik": "qp"},
]
REACHER_CASES = [
    {"observation": o, "safety": s} for o in ("image", "state") for s in ("reactive", "qp", "none")
] + [{"observation": "image", "frame_stack": 3}]


def armrl_bin() -> pathlib.Path:
    """The `armrl` binary the Rust side of the comparison runs: $ARMRL_BIN, or the
    workspace's debug build (`cargo test --workspace` builds it)."""
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    path = pathlib.Path(os.environ.get("ARMRL_BIN", target / "debug" / "armrl"))
    if not path.exists():
        pytest.fail(f"{path} is missing: build it with `cargo build -p armrl` or set ARMRL_BIN")
    return path


@pytest.mark.parametrize("kwargs", PUSHER_CASES, ids=lambda k: ",".join(f"{a}={b}" for a, b in k.items()))
def test_gymnasium_checks_the_pusher(kwargs):
    env = gym.make("armrl/Pusher-v0", render_mode="rgb_array", **kwargs)
    check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("kwargs", REACHER_CASES, ids=lambda k: ",".join(f"{a}={b}" for a, b in k.items()))
def test_gymnasium_checks_the_reacher(kwargs):
    env = gym.make("armrl/TorqueReacher-v0", render_mode="rgb_array", **kwargs)
    check_env(env.unwrapped)
    env.close()


def fnv1a(h: int, data: bytes) -> int:
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def digest_actions(t: int, n: int) -> np.ndarray:
    """armrl_actor::env::digest_action, in f32 as there."""
    k = np.array([(t * 7 + i * 3) % 11 for i in range(n)], dtype=np.float32)
    return k / np.float32(5.0) - np.float32(1.0)


def python_digest(env: gym.Env, seed: int, max_steps: int) -> tuple[int, int]:
    """The fingerprint of `rollout_digest`, computed from what Gymnasium's API returns."""

    def absorb(h: int, obs, reward: float) -> int:
        if isinstance(obs, dict):
            state, image = obs["proprioception"], obs["image"][..., -3:]
        else:
            state, image = obs, None
        h = fnv1a(h, state.astype("<f4").tobytes())
        if image is not None:
            h = fnv1a(h, np.ascontiguousarray(image).tobytes())
        return fnv1a(h, np.float32(reward).tobytes())

    obs, _ = env.reset(seed=seed)
    h = absorb(0xCBF29CE484222325, obs, 0.0)
    steps = 0
    while steps < max_steps:
        obs, reward, terminated, truncated, _ = env.step(digest_actions(steps, env.action_space.shape[0]))
        h = absorb(h, obs, reward)
        steps += 1
        if terminated or truncated:
            break
    return h, steps


@pytest.mark.parametrize(
    "task,env_id,kwargs,max_steps",
    [
        ("pusher", "armrl/Pusher-v0", {}, 1000),
        ("pusher", "armrl/Pusher-v0", {"control": "ee_velocity", "object": "sphere"}, 1000),
        ("reacher", "armrl/TorqueReacher-v0", {"observation": "image"}, 12),
        ("reacher", "armrl/TorqueReacher-v0", {"observation": "state", "safety": "qp"}, 1000),
    ],
)
def test_a_seeded_episode_is_the_rust_envs_bit_for_bit(task, env_id, kwargs, max_steps):
    seed = 20261218
    env = gym.make(env_id, **kwargs)
    got = python_digest(env, seed, max_steps)
    out = subprocess.run(
        [armrl_bin(), "env-digest", "--task", task, "--config", json.dumps(kwargs),
         "--seed", str(seed), "--max-steps", str(max_steps)],
        check=True, capture_output=True, text=True,
    )
    rust = json.loads(out.stdout)
    assert (got[0], got[1]) == (int(rust["digest"]), rust["steps"])
    # The extension's own rollout agrees, and a whole episode was compared.
    assert env.unwrapped.digest(seed, max_steps) == got
    assert got[1] == min(max_steps, env.unwrapped.config["episode_steps"])
    env.close()


def test_seeding_repeats_episodes_and_a_new_seed_changes_them():
    env = gym.make("armrl/Pusher-v0")
    a = python_digest(env, 3, 40)
    assert python_digest(env, 3, 40) == a
    assert python_digest(env, 4, 40) != a
    # Without a seed, resets draw theirs from the generator reset(seed=...) seeded.
    env.reset(seed=9)
    first, _ = env.reset()
    env.reset(seed=9)
    again, _ = env.reset()
    np.testing.assert_array_equal(first, again)


def test_the_time_limit_is_a_truncation_and_info_carries_the_reward_terms():
    env = gym.make("armrl/Pusher-v0", episode_steps=5)
    env.reset(seed=1)
    for t in range(5):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == 4)
        terms = [v for k, v in info.items() if k.startswith("reward_")]
        assert terms and abs(sum(terms) - reward) < 1e-4
        assert info["task_distance_m"] >= 0.0
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(env.action_space.sample())


def test_render_shows_the_scene_and_the_wrist_camera():
    pusher = gym.make("armrl/Pusher-v0", render_mode="rgb_array")
    pusher.reset(seed=1)
    picture = pusher.render()
    assert picture.shape == (240, 320, 3) and picture.dtype == np.uint8
    assert picture.std() > 10  # not one colour
    reacher = gym.make("armrl/TorqueReacher-v0", render_mode="rgb_array", observation="image")
    obs, _ = reacher.reset(seed=1)
    camera = reacher.render()
    assert camera.shape == (90, 160, 3)
    np.testing.assert_array_equal(camera, obs["image"][..., -3:])
    plain = gym.make("armrl/Pusher-v0")
    plain.reset(seed=1)
    assert plain.render() is None


def test_image_observations_stack_frames_oldest_first():
    env = gym.make("armrl/TorqueReacher-v0", observation="image", frame_stack=3)
    obs, _ = env.reset(seed=2)
    assert obs["image"].shape == (90, 160, 9)
    # At the start every slot holds the first frame.
    np.testing.assert_array_equal(obs["image"][..., 0:3], obs["image"][..., 6:9])
    previous = obs["image"][..., 6:9]
    obs, *_ = env.step(np.ones(7, dtype=np.float32))
    np.testing.assert_array_equal(obs["image"][..., 3:6], previous)


def test_the_defaults_are_the_experiment_files():
    env = gym.make("armrl/Pusher-v0")
    config = env.unwrapped.config
    assert (config["object"], config["control"], config["start"], config["features"]) == (
        "cube", "joint_velocity", "near", "simple")
    assert config["episode_steps"] == 300
    reacher = gym.make("armrl/TorqueReacher-v0").unwrapped
    assert reacher.config["observation"] == "image" and reacher.config["safety"] == "reactive"
    assert isinstance(reacher.observation_space, gym.spaces.Dict)


def test_bad_input_is_refused_naming_it():
    with pytest.raises(TypeError, match="unexpected keyword argument 'objekt'"):
        gym.make("armrl/Pusher-v0", objekt="cube")
    with pytest.raises(ValueError, match="object=\"cylinder\""):
        gym.make("armrl/Pusher-v0", object="cylinder")
    with pytest.raises(ValueError, match="episode_steps"):
        gym.make("armrl/Pusher-v0", episode_steps=0)
    with pytest.raises(ValueError, match="control_hz"):
        gym.make("armrl/TorqueReacher-v0", control_hz=-1.0)
    with pytest.raises(TypeError, match="frame_stack"):
        gym.make("armrl/Pusher-v0", frame_stack=2)
    with pytest.raises(ValueError, match="render_mode"):
        armrl.PusherEnv(render_mode="human")
    with pytest.raises(gym.error.Error, match="Pushr"):
        gym.make("armrl/Pushr-v0")
    env = gym.make("armrl/Pusher-v0")
    env.reset(seed=1)
    with pytest.raises(ValueError, match="component 2 is NaN"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0], dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=2**64)


def test_the_package_names_its_version_and_envs():
    assert armrl.__version__
    assert set(armrl.ENV_IDS) <= set(gym.registry)
    # Registering again is harmless.
    armrl.register_envs()
