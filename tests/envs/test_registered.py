"""One test parametrised over every registered SparkGym/* spec (the paper's 15 tasks in the default run,
every other task under the `slow` marker)."""

from __future__ import annotations

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.envs import ENV_IDS

pytestmark = pytest.mark.sim
SIZE = 64  # pixels do not matter here; rendering cost does

PAPER = {
    "SparkGym/Metaworld-assembly-v0", "SparkGym/Metaworld-bin-picking-v0", "SparkGym/Metaworld-button-press-topdown-v0",
    "SparkGym/Metaworld-drawer-open-v0", "SparkGym/Metaworld-hammer-v0",
    "SparkGym/Kitchen-knob1-on-v0", "SparkGym/Kitchen-light-on-v0", "SparkGym/Kitchen-sdoor-open-v0",
    "SparkGym/Kitchen-ldoor-open-v0", "SparkGym/Kitchen-micro-open-v0",
    "SparkGym/DMC-walker-stand-v0", "SparkGym/DMC-walker-walk-v0", "SparkGym/DMC-reacher-easy-v0",
    "SparkGym/DMC-cheetah-run-v0", "SparkGym/DMC-finger-spin-v0",
}  # fmt: skip
SPECS = [pytest.param(i, marks=() if i in PAPER else pytest.mark.slow) for i in ENV_IDS]


def make(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, image_size=SIZE, **kwargs)


def check_info(env_id: str, info: dict) -> None:
    assert isinstance(info["state"], np.ndarray) and info["state"].ndim == 1
    if "/DMC-" in env_id:
        assert "success" not in info
    else:
        assert type(info["success"]) is bool


def differs(a: dict, b: dict) -> bool:
    """Two observations differ in some key (pixels or proprio)."""
    return any(not np.array_equal(a[key], b[key]) for key in a)


def rollout(env: gym.Env, seed: int, steps: int):
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [(obs, info)]
    for _ in range(steps):
        obs, reward, terminated, _, info = env.step(env.action_space.sample())
        assert isinstance(reward, float) and not terminated
        out.append((obs, info))
    return out


@pytest.mark.parametrize("env_id", SPECS)
def test_registered_spec(env_id):
    env = make(env_id)
    twin = make(env_id)
    try:
        check_env(env.unwrapped, skip_render_check=False)
        check_env(env, skip_render_check=False)
        first, second = rollout(env, 7, 5), rollout(twin, 7, 5)
        for (obs, info), (obs2, _) in zip(first, second, strict=True):
            assert env.observation_space.contains(obs)
            assert obs["pixels"].shape == (SIZE, SIZE, 3) and obs["pixels"].dtype == np.uint8
            check_info(env_id, info)
            np.testing.assert_array_equal(obs["pixels"], obs2["pixels"])
            if "proprio" in obs:
                np.testing.assert_array_equal(obs["proprio"], obs2["proprio"])
        other, _ = env.reset(seed=8)
        assert differs(other, first[0][0]), "another seed gives the same initial observation"
        spec = json.loads(env.spec.to_json())
        assert spec["id"] == env_id and spec["entry_point"].startswith("spark_gym.envs.")
        remade = gym.make(pickle.loads(pickle.dumps(env.spec)))
        try:
            np.testing.assert_array_equal(remade.reset(seed=7)[0]["pixels"], first[0][0]["pixels"])
        finally:
            remade.close()
    finally:
        env.close()
        twin.close()


@pytest.mark.parametrize("env_id", SPECS)
def test_async_vector(env_id):
    # Spawned workers: a forked one would hang in its first GL call once this process has rendered.
    envs = gym.make_vec(
        env_id, num_envs=2, vectorization_mode="async", vector_kwargs={"context": "spawn"}, image_size=SIZE
    )
    try:
        obs, _ = envs.reset(seed=[1, 2])
        assert obs["pixels"].shape == (2, SIZE, SIZE, 3)
        assert differs({k: v[0] for k, v in obs.items()}, {k: v[1] for k, v in obs.items()})
        obs, *_ = envs.step(envs.action_space.sample())
        assert envs.observation_space.contains(obs)
    finally:
        envs.close()


@pytest.mark.parametrize("size", [4097, 100_000])
def test_image_sizes_have_an_upper_bound(size):
    with pytest.raises(ValueError, match=rf"image_size={size} is above 4096 px: each frame would take \d+ MiB"):
        gym.make("SparkGym/Metaworld-reach-v0", image_size=size)
