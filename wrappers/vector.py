"""``SparkVectorObservationWrapper``: a vector env's pixels -> features, one batched forward per step."""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from .encoding import FrameEncoder
from .features import (
    AUTO,
    FeatureHistory,
    assemble,
    encoder_spec_string,
    feature_space,
    resolve_layout,
    validate_options,
)


class SparkVectorObservationWrapper(gym.vector.VectorWrapper, gym.utils.RecordConstructorArgs):
    """Encode every sub-env's frame in one batched forward in the main process.

    Workers (sync or async) only simulate and render; the single model lives here, so there is no
    copy per worker. Frame histories follow the vector env's autoreset mode: a sub-env that starts a
    new episode starts a new history. With ``SAME_STEP`` autoreset, ``info["final_obs"]`` holds the
    wrapped final observations.

    Args: as :class:`SparkObservationWrapper`; ``envs`` is a ``gymnasium.vector.VectorEnv`` whose
        sub-envs observe pixels (an image Box or a Dict with one).

    Example:
        >>> envs = gym.make_vec("InvertedPendulum-v5", num_envs=4, render_mode="rgb_array",
        ...                     wrappers=[gym.wrappers.AddRenderObservation])
        >>> envs = SparkVectorObservationWrapper(envs, encoder="vit-tiny-random", proprio_key="state")
        >>> obs, info = envs.reset(seed=0)
        >>> obs.shape
        (4, 196)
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
    ) -> None:
        owner = type(self).__name__
        if not isinstance(envs, gym.vector.VectorEnv):
            raise TypeError(
                f"{owner} wraps a gymnasium.vector.VectorEnv, got {type(envs).__name__}; "
                "for a single env use SparkObservationWrapper"
            )
        spec = encoder_spec_string(encoder, owner)
        validate_options(frame_stack, fusion, output, owner)
        self.layout = resolve_layout(
            envs.single_observation_space,
            render_mode=envs.render_mode,
            pixel_key=pixel_key,
            proprio_key=proprio_key,
            owner=owner,
            allow_render=False,
        )
        self.frames = FrameEncoder(
            encoder, device=device, dtype=dtype, channels_first=self.layout.channels_first, owner=owner
        )
        gym.utils.RecordConstructorArgs.__init__(
            self,
            encoder=spec,
            pixel_key=self.layout.pixel_key,
            proprio_key=self.layout.proprio_key,
            frame_stack=int(frame_stack),
            fusion=fusion,
            device=self.frames.device,
            dtype=self.frames.dtype_name,
            output=output,
        )
        gym.vector.VectorWrapper.__init__(self, envs)
        self.output = output
        self.features_dim = int(frame_stack) * self.frames.embed_dim
        self.history = FeatureHistory(self.num_envs, int(frame_stack), self.frames.embed_dim, fusion)
        self.single_observation_space = feature_space(self.features_dim, self.layout, output)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.autoreset_mode = AutoresetMode(envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        self._starting = np.zeros(self.num_envs, dtype=bool)

    @property
    def encoder(self) -> Any:
        """The ``SparkEncoder`` in use (shared)."""
        return self.frames.encoder

    def _proprio(self, obs: Any) -> np.ndarray | None:
        return self.layout.proprio(obs)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        # Read the mask first: gymnasium's vector envs pop it from ``options``.
        mask = None if not options or options.get("reset_mask") is None else np.asarray(options["reset_mask"], bool)
        obs, info = self.env.reset(seed=seed, options=options)
        pixels = self.layout.pixels(obs)
        if mask is None:
            self.history.reset(self.frames(pixels))
            self._starting[:] = False
        elif mask.any():
            self.history.reset(self.frames(pixels[mask]), mask)
            self._starting[mask] = False
        return assemble(self.history.fused(), self._proprio(obs), self.output), info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        obs, rewards, terminations, truncations, info = self.env.step(actions)
        features = self.frames(self.layout.pixels(obs))
        done = np.logical_or(terminations, truncations)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            # This step's observation of a sub-env that ended last step is its new episode's first.
            starting = self._starting
            self._push(features, ~starting)
            if starting.any():
                self.history.reset(features[starting], starting)
            self._starting = done.copy()
        elif self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            self._wrap_final_obs(info, done)
            self._push(features, ~done)
            self.history.reset(features[done], done)
        else:
            self.history.push(features)
        return assemble(self.history.fused(), self._proprio(obs), self.output), rewards, terminations, truncations, info

    def _push(self, features: np.ndarray, mask: np.ndarray) -> None:
        if mask.all():
            self.history.push(features)
        elif mask.any():
            self.history.push(features[mask], mask)

    def _wrap_final_obs(self, info: dict[str, Any], done: np.ndarray) -> None:
        """Encode the final frames of the sub-envs that ended, as the history saw them."""
        final = info["final_obs"]
        index = np.flatnonzero(done)
        pixels = np.stack([self.layout.pixels(final[i]) for i in index])
        features = self.frames(pixels)
        rows = self.history.buffer[index].copy()
        if rows.shape[1] > 1:
            rows[:, :-1] = rows[:, 1:]
        rows[:, -1] = features
        fused = self.history.fused(rows)
        wrapped = final.copy()
        for row, i in enumerate(index):
            proprio = self._proprio(final[i])
            one = assemble(fused[row : row + 1], None if proprio is None else np.asarray(proprio)[None], self.output)
            wrapped[i] = {k: v[0] for k, v in one.items()} if self.output == "dict" else one[0]
        info["final_obs"] = wrapped
