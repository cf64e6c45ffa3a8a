"""``SparkVectorObservationWrapper``: a vector env's pixels -> features, one batched forward per step."""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ._features import AUTO
from .pipeline import FeaturePipeline


class SparkVectorObservationWrapper(gym.vector.VectorWrapper, gym.utils.RecordConstructorArgs):
    """Encode every sub-env's frame in one batched forward in the main process.

    Workers (sync or async) only simulate and render; the single model lives here, so there is no
    copy per worker. Frame histories follow the vector env's autoreset mode: a sub-env that starts a
    new episode starts a new history. With ``SAME_STEP`` autoreset, ``info["final_obs"]`` holds the
    wrapped final observations.

    Args: as :class:`SparkObservationWrapper`; ``envs`` is a ``gymnasium.vector.VectorEnv`` whose
        sub-envs observe pixels (an image Box or a Dict with one).

    Example:
        >>> envs = gym.make_vec("InvertedPendulum-v5", num_envs=4, render_mode="rgb_array", width=64, height=64,
        ...                     wrappers=[lambda env: gym.wrappers.AddRenderObservation(env, render_only=False)])
        >>> envs = SparkVectorObservationWrapper(envs, encoder="vit-tiny-random", proprio_key="state")
        >>> obs, info = envs.reset(seed=0)
        >>> obs.shape
        (4, 196)
        >>> envs.close()
    """

    def __init__(
        self,
        envs: gym.vector.VectorEnv,
        encoder: str | os.PathLike[str] | Any,
        *,
        pixel_key: str | None = None,
        proprio_key: str | None = AUTO,
        frame_stack: int = 1,
        fusion: str = "concat",
        device: str | None = None,
        dtype: str = "float32",
        output: str = "flat",
        features: str = "cls",
        camera_fusion: str = "concat",
    ) -> None:
        owner = type(self).__name__
        if not isinstance(envs, gym.vector.VectorEnv):
            raise TypeError(
                f"{owner} wraps a gymnasium.vector.VectorEnv, got {type(envs).__name__}; "
                "for a single env use SparkObservationWrapper"
            )
        self.pipeline = FeaturePipeline(
            envs.single_observation_space, encoder, num_envs=envs.num_envs, pixel_key=pixel_key,
            proprio_key=proprio_key, frame_stack=frame_stack, fusion=fusion, device=device, dtype=dtype,
            output=output, features=features, camera_fusion=camera_fusion, owner=owner,
        )  # fmt: skip
        gym.utils.RecordConstructorArgs.__init__(self, **self.pipeline.options())
        gym.vector.VectorWrapper.__init__(self, envs)
        self.output = output
        self.layout = self.pipeline.layout
        self.features_dim = self.pipeline.features_dim
        self.single_observation_space = self.pipeline.observation_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.autoreset_mode = AutoresetMode(envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        self._starting = np.zeros(self.num_envs, dtype=bool)

    @property
    def encoder(self) -> Any:
        """The ``SparkEncoder`` in use (shared)."""
        return self.pipeline.encoder

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        # Read the mask first: gymnasium's vector envs pop it from ``options``.
        mask = None if not options or options.get("reset_mask") is None else np.asarray(options["reset_mask"], bool)
        obs, info = self.env.reset(seed=seed, options=options)
        inputs = self.pipeline.reset(obs, mask)
        if mask is None:
            self._starting[:] = False
        else:
            self._starting[mask] = False
        return inputs, info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        obs, rewards, terminations, truncations, info = self.env.step(actions)
        done = np.logical_or(terminations, truncations)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            # This step's observation of a sub-env that ended last step is its new episode's first.
            inputs, _ = self.pipeline.step(obs, self._starting)
            self._starting = done.copy()
        elif self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            final_obs = {int(i): info["final_obs"][i] for i in np.flatnonzero(done)}
            inputs, final = self.pipeline.step(obs, done, final_obs)
            wrapped = info["final_obs"].copy()
            for i, value in final.items():
                wrapped[i] = value
            info["final_obs"] = wrapped
        else:
            inputs, _ = self.pipeline.step(obs)
        return inputs, rewards, terminations, truncations, info
