"""Encoder presets: names -> (family, weights source or config, preprocessing).

This module imports neither torch nor transformers, so ``spark-gym encoders`` and ``list_encoders``
are instant. Per-weight metadata (resolution, mean, std, interpolation) travels with each preset the
way timm's pretrained configs do; presets loaded from the Hub prefer the repository's own
``preprocessor_config.json`` and fall back to these values.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
"""Where the shipped presets' weights live inside the package."""

FAMILIES = ("clip", "siglip", "dinov2", "vit")

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
HALF = (0.5, 0.5, 0.5)


@dataclass(frozen=True)
class PreprocessConfig:
    """How raw frames become the encoder's input tensor.

    Frames already at ``image_size`` x ``image_size`` pass through unchanged (only scaled and
    normalised); others are resized, then centre-cropped to ``image_size``.

    Attributes:
        image_size: side of the square input the encoder runs on, pixels.
        resize_size: shorter-side length before the centre crop, pixels; ``None`` resizes straight
            to ``image_size`` x ``image_size`` (no crop, aspect not kept), as SigLIP and ViT processors do.
        mean: per-channel mean of [0, 1] RGB.
        std: per-channel standard deviation of [0, 1] RGB.
        interpolation: ``"bicubic"`` or ``"bilinear"``.
    """

    image_size: int
    resize_size: int | None
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    interpolation: str = "bicubic"

    def to_dict(self) -> dict[str, Any]:
        return {
            "image_size": self.image_size,
            "resize_size": self.resize_size,
            "mean": list(self.mean),
            "std": list(self.std),
            "interpolation": self.interpolation,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PreprocessConfig:
        return cls(
            image_size=int(data["image_size"]),
            resize_size=None if data.get("resize_size") is None else int(data["resize_size"]),
            mean=tuple(float(v) for v in data["mean"]),  # type: ignore[arg-type]
            std=tuple(float(v) for v in data["std"]),  # type: ignore[arg-type]
            interpolation=str(data.get("interpolation", "bicubic")),
        )


@dataclass(frozen=True)
class EncoderPreset:
    """A named encoder.

    Attributes:
        name: the preset name users pass to ``load_encoder``.
        family: backend family, one of ``FAMILIES``.
        embed_dim: width D of the CLS and patch features.
        patch_size: patch side, pixels.
        preprocess: input resolution and normalisation.
        hub_id: Hugging Face repository of pretrained weights, or ``None`` for random and shipped presets.
        config: backend config kwargs for random presets (weights drawn with ``seed``).
        seed: torch seed for random initialisation.
        remote_code: the repository needs ``trust_remote_code`` (Theia).
        description: one line for listings.
        weights: for presets whose weights ship inside the package, the folder under
            ``spark_gym/encoders/weights/`` (a ``save_pretrained`` directory with its ``card.json``).
    """

    name: str
    family: str
    embed_dim: int
    patch_size: int
    preprocess: PreprocessConfig
    hub_id: str | None = None
    config: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    remote_code: bool = False
    description: str = ""
    weights: str | None = None

    @property
    def is_random(self) -> bool:
        return self.hub_id is None and self.weights is None

    @property
    def weights_dir(self) -> Path | None:
        """The shipped weights' directory, or ``None`` for Hub and random presets."""
        return None if self.weights is None else WEIGHTS_DIR / self.weights

    @property
    def num_patches(self) -> int:
        return (self.preprocess.image_size // self.patch_size) ** 2


def _clip_pre(size: int = 224) -> PreprocessConfig:
    return PreprocessConfig(size, size, CLIP_MEAN, CLIP_STD, "bicubic")


def _siglip_pre(size: int = 224) -> PreprocessConfig:
    return PreprocessConfig(size, None, HALF, HALF, "bilinear")


def _imagenet_pre(size: int = 224, resize: int | None = 256) -> PreprocessConfig:
    return PreprocessConfig(size, resize, IMAGENET_MEAN, IMAGENET_STD, "bicubic")


def _vit_config(width: int, depth: int, heads: int, image: int, patch: int) -> dict[str, Any]:
    return {
        "hidden_size": width,
        "num_hidden_layers": depth,
        "num_attention_heads": heads,
        "intermediate_size": 4 * width,
        "image_size": image,
        "patch_size": patch,
    }


def _dinov2_config(width: int, depth: int, heads: int, image: int, patch: int) -> dict[str, Any]:
    # DINOv2 checkpoints are trained at 518 px and run at 224 through position-embedding interpolation.
    return {
        "hidden_size": width,
        "num_hidden_layers": depth,
        "num_attention_heads": heads,
        "mlp_ratio": 4,
        "image_size": image,
        "patch_size": patch,
        "layerscale_value": 1.0,
    }


_PRESETS: list[EncoderPreset] = [
    # Pretrained weights (need the Hub or a local copy).
    EncoderPreset(
        "clip-b16",
        "clip",
        768,
        16,
        _clip_pre(),
        hub_id="openai/clip-vit-base-patch16",
        description="CLIP ViT-B/16 (OpenAI); CLS after post-layernorm",
    ),
    EncoderPreset(
        "siglip-b16",
        "siglip",
        768,
        16,
        _siglip_pre(),
        hub_id="google/siglip-base-patch16-224",
        description="SigLIP ViT-B/16; no CLS token: the attention-pooling head's output",
    ),
    EncoderPreset(
        "dinov2-s14",
        "dinov2",
        384,
        14,
        _imagenet_pre(),
        hub_id="facebook/dinov2-small",
        description="DINOv2 ViT-S/14 at 224 px (interpolated position embeddings)",
    ),
    EncoderPreset(
        "dinov2-b14",
        "dinov2",
        768,
        14,
        _imagenet_pre(),
        hub_id="facebook/dinov2-base",
        description="DINOv2 ViT-B/14 at 224 px (interpolated position embeddings)",
    ),
    EncoderPreset(
        "theia-b16",
        "vit",
        768,
        16,
        _imagenet_pre(224, None),
        remote_code=True,
        hub_id="theaiinstitute/theia-base-patch16-224-cdiv",
        description="Theia-B/16 (remote code); its DeiT backbone's CLS, which distillation did not supervise",
    ),
    # Random weights built from configs with a fixed seed: offline runs, tests, benchmarks.
    EncoderPreset(
        "vit-tiny-random",
        "vit",
        192,
        16,
        _imagenet_pre(224, None),
        config=_vit_config(192, 12, 3, 224, 16),
        description="ViT-Ti/16, random weights (seed 0)",
    ),
    EncoderPreset(
        "vit-small-random",
        "vit",
        384,
        16,
        _imagenet_pre(224, None),
        config=_vit_config(384, 12, 6, 224, 16),
        description="ViT-S/16, random weights (seed 0)",
    ),
    EncoderPreset(
        "clip-b16-random",
        "clip",
        768,
        16,
        _clip_pre(),
        config=_vit_config(768, 12, 12, 224, 16),
        description="clip-b16's architecture, random weights (seed 0)",
    ),
    EncoderPreset(
        "siglip-b16-random",
        "siglip",
        768,
        16,
        _siglip_pre(),
        config=_vit_config(768, 12, 12, 224, 16),
        description="siglip-b16's architecture, random weights (seed 0)",
    ),
    EncoderPreset(
        "dinov2-s14-random",
        "dinov2",
        384,
        14,
        _imagenet_pre(),
        config=_dinov2_config(384, 12, 6, 518, 14),
        description="dinov2-s14's architecture, random weights (seed 0)",
    ),
    EncoderPreset(
        "dinov2-b14-random",
        "dinov2",
        768,
        14,
        _imagenet_pre(),
        config=_dinov2_config(768, 12, 12, 518, 14),
        description="dinov2-b14's architecture, random weights (seed 0)",
    ),
    # Shipped in the package: pretrained here, offline (benchmarks/pretrain_sim.py; the model card is card.json).
    EncoderPreset(
        "vit-mini-sim",
        "vit",
        128,
        8,
        _imagenet_pre(64, None),
        weights="vit-mini-sim",
        description="vit-mini pretrained from scratch on rollout video of the 68 non-paper tasks (shipped; card.json)",
    ),
    # Test-sized: milliseconds per forward.
    EncoderPreset(
        "vit-mini-random",
        "vit",
        128,
        8,
        _imagenet_pre(64, None),
        config=_vit_config(128, 4, 4, 64, 8),
        description="CPU-sized ViT (D=128, 4 blocks, patch 8, 64 px), random weights: the quickstart's default",
    ),
    EncoderPreset(
        "vit-micro-random",
        "vit",
        64,
        8,
        _imagenet_pre(32, None),
        config=_vit_config(64, 2, 2, 32, 8),
        description="test-sized ViT (D=64, 2 blocks, 32 px), random weights",
    ),
    EncoderPreset(
        "clip-tiny-random",
        "clip",
        64,
        8,
        _clip_pre(32),
        config=_vit_config(64, 2, 2, 32, 8),
        description="test-sized CLIP vision tower (D=64, 2 blocks, 32 px), random weights",
    ),
    EncoderPreset(
        "siglip-tiny-random",
        "siglip",
        64,
        8,
        _siglip_pre(32),
        config=_vit_config(64, 2, 2, 32, 8),
        description="test-sized SigLIP vision tower with pooling head (D=64, 2 blocks, 32 px), random",
    ),
    EncoderPreset(
        "dinov2-tiny-random",
        "dinov2",
        64,
        14,
        _imagenet_pre(56, 64),
        config=_dinov2_config(64, 2, 2, 70, 14),
        description="test-sized DINOv2 (D=64, 2 blocks, 56 px, interpolated from 70), random weights",
    ),
]

PRESETS: dict[str, EncoderPreset] = {preset.name: preset for preset in _PRESETS}


def list_encoders(*, pretrained: bool | None = None) -> list[str]:
    """Names of the encoder presets.

    Args:
        pretrained: ``True`` for presets with trained weights only (from the Hub or shipped in the package),
            ``False`` for random ones only, ``None`` for all.
    """
    return [p.name for p in _PRESETS if pretrained is None or p.is_random != pretrained]


def model_card(name: str) -> dict[str, Any] | None:
    """The model card (``card.json``) of a shipped preset, or ``None`` for other presets and missing weights."""
    import json

    folder = get_preset(name).weights_dir
    card = None if folder is None else folder / "card.json"
    return json.loads(card.read_text()) if card is not None and card.exists() else None


def get_preset(name: str) -> EncoderPreset:
    """The preset called ``name``; ``ValueError`` with close matches when there is none."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(unknown_preset_message(name)) from None


def unknown_preset_message(name: str) -> str:
    close = difflib.get_close_matches(name, PRESETS, n=3, cutoff=0.5)
    hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return (
        f"encoder={name!r} is not a preset, a saved encoder directory or an 'hf:<repo id or dir>' spec.{hint} "
        f"Presets: {', '.join(PRESETS)}."
    )
