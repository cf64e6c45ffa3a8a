"""rl-baselines3-zoo, unmodified, trains and replays a SparkGym task through the wrapper named in its own
hyperparameter file (``--gym-packages spark_gym``, ``env_wrapper: spark_gym.wrappers.SparkObservationWrapper``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]

TASK = "SparkGym/Metaworld-reach-v0"
HYPERPARAMS = f"""\
{TASK}:
  env_wrapper:
    - spark_gym.wrappers.SparkObservationWrapper:
        encoder: vit-micro-random
  policy: MlpPolicy
  n_timesteps: 128
  n_envs: 1
  n_steps: 64
  batch_size: 32
  n_epochs: 1
"""


def zoo(module: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    # One torch / OpenMP thread per process: with default threads on a shared 2-core machine SB3 stalls 10-30x.
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", module, "--algo", "ppo", "--env", TASK, "--gym-packages", "spark_gym", "-f", "logs",
           *args]  # fmt: skip
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_rl_zoo3_trains_and_enjoys_through_the_wrapper(tmp_path):
    from stable_baselines3 import PPO

    (tmp_path / "hp.yml").write_text(HYPERPARAMS)
    zoo("rl_zoo3.train", "--conf-file", "hp.yml", "--eval-freq", "-1", "--seed", "0", "--device", "cpu",
        "--env-kwargs", "image_size:32", cwd=tmp_path)  # fmt: skip
    run = tmp_path / "logs" / "ppo" / "SparkGym-Metaworld-reach-v0_1"
    model = PPO.load(run / "SparkGym-Metaworld-reach-v0.zip", device="cpu")
    # The policy sees the encoder's CLS feature (vit-micro-random: D=64) plus Meta-World's 4-d proprioception.
    assert model.observation_space.shape == (64 + 4,) and model.num_timesteps == 128
    # enjoy rebuilds the env from the saved hyperparameters and env_kwargs (image_size 32) and replays it headless.
    zoo("rl_zoo3.enjoy", "--no-render", "-n", "60", "--exp-id", "1", "--deterministic", cwd=tmp_path)
