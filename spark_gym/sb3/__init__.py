"""Stable-Baselines3 on SPARK features: the only part of spark-gym that imports ``stable_baselines3``.

Two ways to put an encoder in front of an SB3 policy, following SB3's own advice:

- :class:`SparkVecEnvWrapper` (frozen encoder, cheaper): a ``VecEnvWrapper`` that turns pixel
  observations into features with one batched forward per step, so ``PPO("MlpPolicy", env)`` and
  ``SAC("MlpPolicy", env)`` train on float32 features. :func:`make_sb3_env` builds one.
- :class:`SparkFeaturesExtractor` (fine-tuning): a ``BaseFeaturesExtractor`` that runs the encoder
  inside the policy on image observations, frozen or trainable; :class:`TokenNeckExtractor` trains a neck over
  the token features a frozen wrapper gives.

Example:
    >>> from stable_baselines3 import PPO
    >>> from spark_gym.sb3 import make_sb3_env
    >>> env = make_sb3_env("SparkGym/DMC-reacher-easy-v0", n_envs=2, encoder="vit-tiny-random", image_size=64)
    >>> PPO("MlpPolicy", env, n_steps=32, batch_size=32).learn(64)
"""

from __future__ import annotations

from spark_gym.errors import require

require("stable_baselines3", "sb3")

from .env import make_sb3_env  # noqa: E402
from .extractor import SparkFeaturesExtractor, TokenNeckExtractor  # noqa: E402
from .vec_env import SparkVecEnvWrapper  # noqa: E402

__all__ = ["SparkFeaturesExtractor", "SparkVecEnvWrapper", "TokenNeckExtractor", "make_sb3_env"]
