"""Real SparkGym envs at 32 px as SB3 VecEnvs, and a tap that shows a test what the wrapper was given."""

from __future__ import annotations

import copy
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

SIZE = 32
ENCODER = "vit-micro-random"
DIM = 64  # vit-micro-random's embed_dim
DMC = "SparkGym/DMC-reacher-easy-v0"  # Dict(pixels) only; the fastest registered task to step
METAWORLD = "SparkGym/Metaworld-reach-v0"  # Dict(pixels, proprio float32 (4,))


class VecTap(VecEnvWrapper):
    """Passes everything through and keeps copies of the last raw observations and infos."""

    def __init__(self, venv) -> None:
        super().__init__(venv)
        self.last_obs = None
        self.last_infos = None

    def reset(self):
        obs = self.venv.reset()
        self.last_obs = copy.deepcopy(obs)
        return obs

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        # Deep copies: the wrapper above replaces terminal_observation in these very dicts.
        self.last_obs, self.last_infos = copy.deepcopy(obs), copy.deepcopy(infos)
        return obs, rewards, dones, infos


def task_venv(env_id: str, lengths: list[int], seed: int = 0) -> DummyVecEnv:
    """One Monitor-wrapped env per entry of ``lengths`` (its episode length), seeded ``seed + i``."""
    fns = [lambda n=n: Monitor(gym.make(env_id, image_size=SIZE, max_episode_steps=n)) for n in lengths]
    venv = DummyVecEnv(fns)
    venv.seed(seed)
    return venv


def actions(venv, rng: np.random.Generator) -> np.ndarray:
    space = venv.action_space
    return rng.uniform(space.low, space.high, size=(venv.num_envs, *space.shape)).astype(np.float32)


@pytest.fixture
def closing() -> Iterator[list]:
    """Collects VecEnvs and closes them after the test (EGL contexts must be freed before exit)."""
    envs: list = []
    yield envs
    for env in envs:
        env.close()


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    """Tiny networks on a shared CPU: with more threads than free cores, torch's thread barriers make
    each SAC gradient step ~50x slower (measured: 5 steps took 14 s at 2 threads, 0.27 s at 1)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
