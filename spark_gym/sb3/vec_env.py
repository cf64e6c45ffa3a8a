"""``SparkVecEnvWrapper``: an SB3 VecEnv's pixels -> frozen-encoder features, one batched forward per step."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from spark_gym.wrappers import AUTO, FeaturePipeline, check_options

_PIXEL_HINT = (
    "give each env pixel observations, e.g. make_vec_env(env_id, env_kwargs=dict(render_mode='rgb_array'), "
    "wrapper_class=gymnasium.wrappers.AddRenderObservation), or use a registered SparkGym/* env"
)


def require_image_space(space: spaces.Space, owner: str, hint: str = _PIXEL_HINT) -> None:
    """Raise ``ValueError`` naming the fix when ``space`` holds no 3-D image Box (directly or in a Dict)."""
    candidates = list(space.spaces.values()) if isinstance(space, spaces.Dict) else [space]
    if not any(isinstance(s, spaces.Box) and len(s.shape) == 3 for s in candidates):
        raise ValueError(f"{owner}: the observation space {space} holds no image (H, W, 3) or (3, H, W); {hint}")


class SparkVecEnvWrapper(VecEnvWrapper):
    """Replace a VecEnv's pixel observations with frozen-encoder features, so ``"MlpPolicy"`` trains on them.

    Each ``step_wait`` encodes every sub-env's frame in one batched forward in the main process
    (``torch.inference_mode``; workers of a ``SubprocVecEnv`` only simulate and render, no model copy per
    worker). Observations become float32 ``(num_envs, frame_stack * C * F [+ P])``: the features (the CLS
    token by default, see ``features``) of the last ``frame_stack`` frames of each of the C cameras, fused by
    ``concat`` or CortexBench's ``flare``, then the proprioceptive vector, exactly as
    :class:`spark_gym.wrappers.SparkObservationWrapper` computes them for one env.

    SB3 resets a finished sub-env inside ``step_wait``: the returned observation is then the first of the
    new episode (its history restarts), and ``infos[i]["terminal_observation"]`` is replaced by the
    features of the last frame, fused with the history as it stood before the reset.

    Args:
        venv: an SB3 ``VecEnv`` (``DummyVecEnv``, ``SubprocVecEnv``, possibly wrapped, e.g. by
            ``VecTransposeImage``) whose observations are an image Box (uint8 or float in [0, 1],
            (H, W, 3) or (3, H, W)) or a Dict holding one.
        encoder: a preset name (``spark_gym.encoders.list_encoders()``), ``"hf:<id>"``, a saved encoder
            directory, or a loaded ``SparkEncoder`` (shared, never copied). Specs given as strings are
            loaded once per process and device and shared by every wrapper.
        pixel_key: Dict key of the image or a list of keys (cameras); default ``pixels``/``image``/``rgb``, the
            only image key, or every ``pixels/<camera>`` key.
        proprio_key: Dict key of the proprioceptive vector, appended after the features; ``"auto"`` uses
            ``proprio`` when present, ``None`` none.
        frame_stack: number of frames whose features are fused (>= 1).
        fusion: ``"concat"`` or ``"flare"``.
        device: ``"cpu"``, ``"cuda"``, ...; ``None`` keeps a loaded encoder's device (else CPU).
        dtype: ``"float32"`` or ``"bfloat16"`` (autocast).
        features: ``"cls"``, ``"mean"``, ``"cls+mean"`` or ``"tokens:KxK"``; read token features with
            ``policy_kwargs=dict(features_extractor_class=TokenNeckExtractor)``.
        camera_fusion: ``"concat"`` or ``"mean"`` over the cameras.

    Attributes:
        features_dim: ``frame_stack * C * F``, the width of the encoder part of an observation.
        feature_layout: how an observation is arranged (:class:`spark_gym.wrappers.FeatureLayout`).
        layout: where the pixels and proprioception sit (:class:`spark_gym.wrappers.PixelLayout`).

    Example:
        >>> from stable_baselines3 import PPO
        >>> from stable_baselines3.common.env_util import make_vec_env
        >>> venv = make_vec_env("SparkGym/DMC-reacher-easy-v0", n_envs=2, env_kwargs=dict(image_size=64))
        >>> env = SparkVecEnvWrapper(venv, encoder="vit-tiny-random", frame_stack=3, fusion="flare")
        >>> env.reset().shape
        (2, 576)
        >>> _ = PPO("MlpPolicy", env, n_steps=32, batch_size=32).learn(64)
    """

    def __init__(
        self,
        venv: VecEnv,
        encoder: str | os.PathLike[str] | Any,
        *,
        pixel_key: str | list[str] | None = None,
        proprio_key: str | None = AUTO,
        frame_stack: int = 1,
        fusion: str = "concat",
        device: str | None = None,
        dtype: str = "float32",
        features: str = "cls",
        camera_fusion: str = "concat",
    ) -> None:
        owner = type(self).__name__
        if not isinstance(venv, VecEnv):
            kind = type(venv).__name__
            if hasattr(venv, "single_observation_space"):
                fix = "a gymnasium VectorEnv takes spark_gym.wrappers.SparkVectorObservationWrapper instead"
            else:
                fix = "wrap a single env as DummyVecEnv([lambda: env]) or build envs with make_sb3_env"
            raise TypeError(f"{owner} wraps a stable_baselines3 VecEnv, got {kind}; {fix}")
        check_options(encoder, frame_stack, fusion, "flat", owner, features=features, camera_fusion=camera_fusion)
        require_image_space(venv.observation_space, owner)
        # Attributes are assigned (never read) before VecEnvWrapper.__init__: reads go through its __getattr__.
        self.pipeline = FeaturePipeline(
            venv.observation_space, encoder, num_envs=venv.num_envs, pixel_key=pixel_key, proprio_key=proprio_key,
            frame_stack=frame_stack, fusion=fusion, device=device, dtype=dtype, features=features,
            camera_fusion=camera_fusion, owner=owner,
        )  # fmt: skip
        self.encoder_spec = self.pipeline.encoder_spec
        self.layout = self.pipeline.layout
        self.frame_stack = self.pipeline.frame_stack
        self.fusion = fusion
        self.features_dim = self.pipeline.features_dim
        self.feature_layout = self.pipeline.feature_layout
        super().__init__(venv, observation_space=self.pipeline.observation_space)

    @property
    def encoder(self) -> Any:
        """The ``SparkEncoder`` in use (shared)."""
        return self.pipeline.encoder

    def reset(self) -> np.ndarray:
        """Reset every sub-env; float32 (num_envs, features_dim [+ P])."""
        obs = self.venv.reset()
        self.reset_infos = self.venv.reset_infos
        return self.pipeline.reset(obs)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.reset_infos = self.venv.reset_infos
        done = np.asarray(dones, dtype=bool)
        # SB3 resets a finished sub-env inside step_wait: its observation is already the next episode's first.
        final_obs = {int(i): infos[i]["terminal_observation"] for i in np.flatnonzero(done)
                     if "terminal_observation" in infos[i]}  # fmt: skip
        inputs, final = self.pipeline.step(obs, done, final_obs)
        for i, value in final.items():
            infos[i]["terminal_observation"] = value
        return inputs, rewards, dones, infos
