"""``SparkFeaturesExtractor``: the encoder inside an SB3 policy, frozen or fine-tuned, on one camera or several, with
CLS, pooled or token features (a neck over tokens)."""

from __future__ import annotations

import contextlib
import os

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from spark_gym.necks import resolve_neck
from spark_gym.wrappers import AUTO, FeatureKind, check_camera_fusion, fuse_views, resolve_layout

from .vec_env import require_image_space

_EXTRACTOR_HINT = (
    "SparkFeaturesExtractor encodes image observations (a uint8 Box, or a Dict holding one); "
    "for an env that already observes features use the default extractor"
)


class SparkFeaturesExtractor(BaseFeaturesExtractor):
    """Encode image observations with a SPARK encoder inside the policy: ``features_dim = C * F (+ P)`` (``F (+ P)``
    under ``camera_fusion="mean"``), or a neck's output (+ P) for token features.

    SB3's rule of thumb applies: a frozen encoder is cheaper in :class:`SparkVecEnvWrapper` (encoded once
    per env step, not once per gradient step and network); use this extractor to fine-tune
    (``trainable=True``) or to keep raw images in the replay buffer.

    What arrives: SB3 transposes uint8 image observations to channels-first (``VecTransposeImage``) and
    then, in ``preprocess_obs``, divides them by 255 when the policy's ``normalize_images`` is True (its
    default); with ``normalize_images=False`` they arrive as floats in [0, 255]. Set this extractor's
    ``normalize_images`` to the policy's value: with False it divides by 255 itself. Float image spaces
    (already in [0, 1]) pass through unscaled either way. Channels-last inputs are transposed here.

    Observations: an image Box, or a Dict whose ``pixel_key`` holds the image (or several keys: every camera is
    encoded in one forward and their features concatenated or averaged); then the ``proprio_key`` vector (if any)
    is appended and any other key is ignored. One frame is encoded per camera and observation (channel-stacked
    frames are not supported).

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
        pixel_key: Dict key of the image or a list of keys (cameras); default ``pixels``/``image``/``rgb``, the
            only image key, or every ``pixels/<camera>`` key.
        proprio_key: Dict key of a 1-D vector to append; ``"auto"`` uses ``proprio`` when present.
        normalize_images: the policy's ``normalize_images`` (SB3 default True); see above.
        dtype: ``"float32"`` or ``"bfloat16"`` (autocast) for the encoder's forward.
        features: ``"cls"``, ``"mean"``, ``"cls+mean"`` or ``"tokens:KxK"`` (see ``spark_gym.wrappers.FeatureKind``).
        camera_fusion: ``"concat"`` or ``"mean"`` over the cameras.
        neck: over token features: ``"auto"`` (a conv neck for tokens, none otherwise), ``"none"``, ``"conv"`` or
            ``"attention"`` (:mod:`spark_gym.necks`); trained with the policy.
        neck_kwargs: the neck's options (``flat_size``, ``norm``; ``heads``).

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
        pixel_key: str | list[str] | None = None,
        proprio_key: str | None = AUTO,
        normalize_images: bool = True,
        dtype: str = "float32",
        features: str = "cls",
        camera_fusion: str = "concat",
        neck: str = "auto",
        neck_kwargs: dict | None = None,
    ) -> None:
        from spark_gym.encoders import load_encoder
        from spark_gym.encoders.encoder import parse_dtype
        from spark_gym.necks import build_neck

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
        kind = FeatureKind.parse(features, owner)
        check_camera_fusion(camera_fusion, owner)
        neck = resolve_neck(neck, kind.spec, owner)
        if neck == "none" and neck_kwargs:
            raise ValueError(
                f"{owner}: neck_kwargs={neck_kwargs!r} but no neck runs (features={kind.spec!r}, neck 'none'); drop "
                "neck_kwargs or use token features with neck='conv' / 'attention'"
            )
        pixel_space = observation_space[layout.pixel_key] if layout.source == "dict" else observation_space
        if layout.source == "dict":
            # One batched forward, one scaling rule: every camera needs the first one's shape and dtype.
            frames = {(observation_space[k].shape, observation_space[k].dtype) for k in layout.pixel_keys}
            if len(frames) > 1:
                found = ", ".join(
                    f"{k}: {observation_space[k].shape} {observation_space[k].dtype}" for k in layout.pixel_keys
                )
                raise ValueError(
                    f"{owner}: the cameras {list(layout.pixel_keys)} have frames of different shapes or dtypes "
                    f"({found}); one batched forward needs one: render every camera at the same image_size and dtype"
                )
        model = load_encoder(encoder)
        kind.check_encoder(model, owner)
        proprio_dim = 0 if layout.proprio_space is None else int(layout.proprio_space.shape[0])
        views = layout.num_cameras if camera_fusion == "concat" else 1
        # The neck sees the cameras' token grids only; the proprio is appended after it.
        neck_layout = {"kind": kind.spec, "dim": model.embed_dim, "views": views, "proprio_dim": 0}
        head = build_neck(neck, neck_layout, **dict(neck_kwargs or {}))
        width = views * kind.dim(model.embed_dim) if head is None else head.output_dim
        super().__init__(observation_space, features_dim=width + proprio_dim)
        self.neck = head
        self.kind = kind
        self.camera_fusion = camera_fusion
        self.encoder = model
        self.encoder_spec = os.fspath(encoder)
        self.layout = layout
        self.trainable = trainable
        self.dtype = compute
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
        """Images -> float32 (B, ``features_dim``).

        Args:
            observations: float (B, 3, H, W) or (B, H, W, 3) images (in [0, 1], or [0, 255] with
                ``normalize_images=False``), or a dict of batches holding them (one per camera).
        """
        views = self.layout.views(observations)
        batch = views[0].shape[0]
        pixels = torch.cat(views) if len(views) > 1 else views[0]  # every camera in one forward
        if not self.layout.channels_first:
            pixels = pixels.permute(0, 3, 1, 2)
        if self._divide:
            pixels = pixels / 255.0
        grad = contextlib.nullcontext() if self.trainable else torch.no_grad()
        try:
            with grad:
                encoded = self.kind.extract(self.encoder(pixels, dtype=self.dtype)).float()
        except ValueError as exc:
            raise ValueError(
                f"{type(self).__name__}: {exc}. If the policy was built with normalize_images=False, pass "
                "normalize_images=False in features_extractor_kwargs too"
            ) from exc
        fused = fuse_views(encoded.reshape(len(views), batch, -1), self.camera_fusion)
        if self.neck is not None:
            fused = self.neck(fused)
        proprio = self.layout.proprio(observations)
        if proprio is None:
            return fused
        return torch.cat([fused, proprio.flatten(1).float()], dim=1)


class TokenNeckExtractor(BaseFeaturesExtractor):
    """A trained neck over the token features :class:`SparkVecEnvWrapper` observes (``features="tokens:KxK"``), for
    ``"MlpPolicy"``: the frozen encoder stays in the wrapper, only the neck and the policy train.

    Args:
        observation_space: the wrapper's flat Box, ``views x D x K x K + P`` wide.
        layout: the wrapper's ``feature_layout.to_dict()`` (``{"kind", "dim", "views", "proprio_dim"}``).
        neck: ``"conv"`` (default) or ``"attention"``.
        neck_kwargs: the neck's options (``flat_size``, ``norm``; ``heads``).

    Example:
        >>> from stable_baselines3 import PPO
        >>> from spark_gym.sb3 import make_sb3_env
        >>> env = make_sb3_env("SparkGym/DMC-reacher-easy-v0", n_envs=2, encoder="vit-micro-random", image_size=32,
        ...                    features="tokens:2x2")
        >>> kwargs = dict(features_extractor_class=TokenNeckExtractor,
        ...               features_extractor_kwargs=dict(layout=env.feature_layout.to_dict(), neck="conv"))
        >>> _ = PPO("MlpPolicy", env, policy_kwargs=kwargs, n_steps=32, batch_size=32).learn(64)
    """

    def __init__(
        self, observation_space: spaces.Box, layout: dict, neck: str = "conv", neck_kwargs: dict | None = None
    ) -> None:
        from spark_gym.necks import build_neck

        owner = type(self).__name__
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(f"{owner} reads a flat feature Box (SparkVecEnvWrapper's), got {observation_space}")
        neck = resolve_neck(neck, str(layout.get("kind", "")), owner)
        head = build_neck(neck, layout, **dict(neck_kwargs or {}))
        if head is None:
            raise ValueError(f"{owner}: neck='none' leaves nothing to do; use SB3's default extractor")
        if head.input_dim != observation_space.shape[0]:
            raise ValueError(
                f"{owner}: the layout {layout} reads {head.input_dim} values, but observations have "
                f"{observation_space.shape[0]}; pass the wrapper's own feature_layout.to_dict()"
            )
        super().__init__(observation_space, features_dim=head.output_dim)
        self.neck = head

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """float (B, views * D * K * K + P) -> float (B, ``features_dim``)."""
        return self.neck(observations.float())
