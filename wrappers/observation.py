"""``SparkObservationWrapper``: one env's pixels (one camera or several) -> encoder features (+ proprio)."""

from __future__ import annotations

import os
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from ._features import AUTO
from .pipeline import FeaturePipeline, batch_one, unbatch


class SparkObservationWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace pixel observations with frozen-encoder features.

    The observation becomes float32 ``(frame_stack * C * F + P,)``: the features (width F: the CLS token by
    default, see ``features``) of the last ``frame_stack`` frames of each of the C cameras (fused by ``concat``
    or CortexBench's ``flare``), then the proprioceptive vector when the env has one. Pixels come from an image
    Box observation, one or several Dict keys (``pixels/<camera>`` of a registered env made with
    ``cameras=[...]``), or ``env.render()`` when the env renders ``rgb_array`` frames and observes no image.

    Args:
        env: the env to wrap.
        encoder: a preset name (``spark_gym.encoders.list_encoders()``), ``"hf:<id>"``, a saved encoder
            directory, or a loaded ``SparkEncoder`` (shared, never copied). Specs given as strings are
            loaded once per process and device and shared by every wrapper.
        pixel_key: Dict key of the image or a list of keys (cameras, fused in that order); default
            ``pixels``/``image``/``rgb``, the only image key, or every ``pixels/<camera>`` key.
        proprio_key: Dict key of the proprioceptive vector; ``"auto"`` uses ``proprio`` when present,
            ``None`` none.
        frame_stack: number of frames whose features are fused (>= 1).
        fusion: ``"concat"`` or ``"flare"``.
        device: ``"cpu"``, ``"cuda"``, ...; ``None`` keeps a loaded encoder's device (else CPU).
        dtype: ``"float32"`` or ``"bfloat16"`` (autocast).
        output: ``"flat"`` (one Box) or ``"dict"`` (``features`` and ``proprio``).
        features: ``"cls"``, ``"mean"``, ``"cls+mean"`` or ``"tokens:KxK"`` (the patch grid pooled to K x K).
        camera_fusion: ``"concat"`` or ``"mean"`` over the cameras.

    Example:
        >>> env = gym.make("InvertedPendulum-v5", render_mode="rgb_array")
        >>> env = SparkObservationWrapper(env, encoder="vit-tiny-random")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape
        (192,)
        >>> env.close()
    """

    def __init__(
        self,
        env: gym.Env,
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
        if isinstance(env, gym.vector.VectorEnv):
            raise TypeError(f"{owner} wraps a single env; for a vector env use SparkVectorObservationWrapper")
        if not isinstance(env, gym.Env):
            raise TypeError(f"{owner}: env must be a gymnasium.Env, got {type(env).__name__}")
        self.pipeline = FeaturePipeline(
            env.observation_space, encoder, num_envs=1, pixel_key=pixel_key, proprio_key=proprio_key,
            frame_stack=frame_stack, fusion=fusion, device=device, dtype=dtype, output=output,
            features=features, camera_fusion=camera_fusion, render_mode=env.render_mode, allow_render=True, owner=owner,
        )  # fmt: skip
        gym.utils.RecordConstructorArgs.__init__(self, **self.pipeline.options())
        gym.Wrapper.__init__(self, env)
        self.output = output
        self.layout = self.pipeline.layout
        self.features_dim = self.pipeline.features_dim
        self.observation_space = self.pipeline.observation_space

    @property
    def encoder(self) -> Any:
        """The ``SparkEncoder`` in use (shared)."""
        return self.pipeline.encoder

    def _rendered(self) -> np.ndarray | None:
        """This step's frame as a batch of one when the env's frames come from ``render()``, else ``None``."""
        if self.layout.source != "render":
            return None
        frame = self.env.render()
        if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8:
            got = getattr(frame, "shape", type(frame).__name__)
            raise ValueError(
                f"{type(self).__name__}: env.render() returned {got}; expected a uint8 (H, W, 3) frame "
                "(render_mode='rgb_array')"
            )
        return frame[None]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return unbatch(self.pipeline.reset(batch_one(obs), pixels=self._rendered())), info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        inputs, _ = self.pipeline.step(batch_one(obs), pixels=self._rendered())
        return unbatch(inputs), reward, terminated, truncated, info
