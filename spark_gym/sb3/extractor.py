"""``SparkFeaturesExtractor``: the encoder inside an SB3 policy, frozen or fine-tuned."""

from __future__ import annotations

import contextlib
import os

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from spark_gym.wrappers import AUTO, resolve_layout

from .vec_env import require_image_space

_EXTRACTOR_HINT = (
    "SparkFeaturesExtractor encodes image observations (a uint8 Box, or a Dict holding one); "
    "for an env that already observes features use the default extractor"
)


class SparkFeaturesExtractor(BaseFeaturesExtractor):
    """Encode image observations with a SPARK encoder inside the policy: ``features_dim = D (+ P)``.

    SB3's rule of thumb applies: a frozen encoder is cheaper in :class:`SparkVecEnvWrapper` (encoded once
    per env step, not once per gradient step and network); use this extractor to fine-tune
    (``trainable=True``) or to keep raw images in the replay buffer.

    What arrives: SB3 transposes uint8 image observations to channels-first (``VecTransposeImage``) and
    then, in ``preprocess_obs``, divides them by 255 when the policy's ``normalize_images`` is True (its
    default); with ``normalize_images=False`` they arrive as floats in [0, 255]. Set this extractor's
    ``normalize_images`` to the policy's value: with False it divides by 255 itself. Float image spaces
    (already in [0, 1]) pass through unscaled either way. Channels-last inputs are transposed here.

    Observations: an image Box, or a Dict whose ``pixel_key`` holds the image; then the ``proprio_key``
    vector (if any) is appended after the CLS feature and any other key is ignored. One frame is encoded
    per observation (channel-stacked frames are not supported).

    Each extractor loads its own copy of the encoder (SAC builds one for the actor, the critic and its
    target, and they must not share weights). The model zip stores the weights; loading it rebuilds the
    encoder from ``encoder`` first, so a Hub preset must be loadable where the model is loaded.

    Args:
        observation_space: given by SB3 (after ``VecTransposeImage``).
        encoder: a preset name, ``"hf:<id>"`` or a saved encoder directory (required; a string because
            policy kwargs are saved with the model: save a loaded encoder with ``save_pretrained`` and pass
            its directory).
        trainable: fine-tune the encoder (train mode with the policy, gradients on). False: it runs under
            ``torch.no_grad`` and stays in eval mode, its weights never change.
        pixel_key: Dict key of the image; default ``pixels``/``image``/``rgb`` or the only image key.
        proprio_key: Dict key of a 1-D vector to append; ``"auto"`` uses ``proprio`` when present.
        normalize_images: the policy's ``normalize_images`` (SB3 default True); see above.
        dtype: ``"float32"`` or ``"bfloat16"`` (autocast) for the encoder's forward.

    Example:
        >>> from stable_baselines3 import SAC
        >>> from stable_baselines3.common.env_util import make_vec_env
        >>> env = make_vec_env("SparkGym/DMC-reacher-easy-v0", env_kwargs=dict(image_size=32))
        >>> kwargs = dict(features_extractor_class=SparkFeaturesExtractor,
        ...               features_extractor_kwargs=dict(encoder="vit-micro-random", trainable=True))
        >>> _ = SAC("MultiInputPolicy", env, policy_kwargs=kwargs, buffer_size=1000, learning_starts=16).learn(64)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        encoder: str | os.PathLike[str],
        *,
        trainable: bool = False,
        pixel_key: str | None = None,
        proprio_key: str | None = AUTO,
        normalize_images: bool = True,
        dtype: str = "float32",
    ) -> None:
        from spark_gym.encoders import load_encoder
        from spark_gym.encoders.encoder import parse_dtype

        owner = type(self).__name__
        if not isinstance(encoder, (str, os.PathLike)):
            raise TypeError(
                f"{owner}: encoder must be a preset name, 'hf:<id>' or a saved encoder directory (a string: policy "
                f"kwargs are saved with the model), got {type(encoder).__name__}; save a loaded encoder with "
                "encoder.save_pretrained(dir) and pass dir"
            )
        for name, value in (("trainable", trainable), ("normalize_images", normalize_images)):
            if not isinstance(value, bool):
                raise TypeError(f"{owner}: {name} must be True or False, got {value!r}")
        require_image_space(observation_space, owner, _EXTRACTOR_HINT)
        layout = resolve_layout(
            observation_space,
            render_mode=None,
            pixel_key=pixel_key,
            proprio_key=proprio_key,
            owner=owner,
            allow_render=False,
        )
        compute = parse_dtype(dtype)
        model = load_encoder(encoder)
        proprio_dim = 0 if layout.proprio_space is None else int(layout.proprio_space.shape[0])
        super().__init__(observation_space, features_dim=model.embed_dim + proprio_dim)
        self.encoder = model
        self.encoder_spec = os.fspath(encoder)
        self.layout = layout
        self.trainable = trainable
        self.dtype = compute
        pixel_space = observation_space[layout.pixel_key] if layout.source == "dict" else observation_space
        # SB3 divides uint8 images by 255 only when the policy normalises; float image spaces lie in [0, 1].
        self._divide = pixel_space.dtype == np.uint8 and not normalize_images
        self.encoder.requires_grad_(trainable)
        self.train(self.training)

    def train(self, mode: bool = True) -> SparkFeaturesExtractor:
        """As ``nn.Module.train``; a frozen encoder stays in eval mode whatever the policy's mode."""
        super().train(mode)
        if not self.trainable:
            self.encoder.eval()
        return self

    def forward(self, observations: torch.Tensor | dict[str, torch.Tensor]) -> torch.Tensor:
        """Images -> float32 (B, D [+ P]).

        Args:
            observations: float (B, 3, H, W) or (B, H, W, 3) images (in [0, 1], or [0, 255] with
                ``normalize_images=False``), or a dict of batches holding them.
        """
        pixels = self.layout.pixels(observations)
        if not self.layout.channels_first:
            pixels = pixels.permute(0, 3, 1, 2)
        if self._divide:
            pixels = pixels / 255.0
        grad = contextlib.nullcontext() if self.trainable else torch.no_grad()
        try:
            with grad:
                cls = self.encoder(pixels, dtype=self.dtype).cls.float()
        except ValueError as exc:
            raise ValueError(
                f"{type(self).__name__}: {exc}. If the policy was built with normalize_images=False, pass "
                "normalize_images=False in features_extractor_kwargs too"
            ) from exc
        proprio = self.layout.proprio(observations)
        if proprio is None:
            return cls
        return torch.cat([cls, proprio.flatten(1).float()], dim=1)
