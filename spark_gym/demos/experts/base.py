"""``Expert``: what every scripted, planned or learned demonstrator shares.

An expert drives one *unwrapped* registered env (a :class:`~spark_gym.envs.base.PixelTaskEnv`) from its
simulator state, never from pixels. ``act()`` returns the noiseless action plus optional Gaussian noise,
clipped to the action space, so demos differ from one another while staying on the expert's path.
"""

from __future__ import annotations

import abc
import math

import numpy as np

from ...envs.base import PixelTaskEnv


class Expert(abc.ABC):
    """A demonstrator for one env.

    Args:
        env: the unwrapped env it acts in (``gym.make(...).unwrapped``).
        noise: standard deviation of the Gaussian noise added to each action dimension (>= 0; 0 gives the
            noiseless expert), in the expert's reference action units: the env's own, unless a subclass sets
            ``noise_scale`` (the env's action units per reference unit; Kitchen's experts keep FrankaKitchen-v1's).
        seed: seed of the noise generator.

    Use: ``env.reset(seed=s)``, then ``expert.reset()``, then ``env.step(expert.act())`` until done.
    """

    def __init__(self, env: PixelTaskEnv, *, noise: float = 0.0, seed: int | None = None) -> None:
        if not isinstance(env, PixelTaskEnv):
            raise TypeError(
                f"{type(self).__name__}: env is a {type(env).__name__}; pass the unwrapped registered env, "
                "gym.make('SparkGym/...').unwrapped"
            )
        if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not math.isfinite(noise) or noise < 0:
            raise ValueError(f"{type(self).__name__}: noise={noise!r} must be a finite number >= 0 (action units)")
        self.env = env
        self.noise = float(noise)
        # Env action units per unit of ``noise``; applied in ``act()`` so that setting ``noise`` later (as the
        # corpus does) keeps the subclass's units.
        self.noise_scale = 1.0
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:  # noqa: B027 (optional hook: stateless experts need no reset)
        """Forget per-episode progress; call right after ``env.reset``."""

    @abc.abstractmethod
    def expert_action(self) -> np.ndarray:
        """The noiseless action for the env's current simulator state, float32 of the action shape."""

    def act(self) -> np.ndarray:
        """``expert_action()`` plus N(0, (noise x noise_scale)^2) per dimension, clipped to the action space,
        float32."""
        action = np.asarray(self.expert_action(), dtype=np.float64)
        if self.noise:
            action = action + self.rng.normal(0.0, self.noise * self.noise_scale, size=action.shape)
        space = self.env.action_space
        return np.clip(action, space.low, space.high).astype(np.float32)
