"""Vision encoders behind one contract.

``list_encoders`` and the preset registry are light; ``load_encoder``, ``SparkEncoder`` and
``EncoderOutput`` import torch and transformers on first use.

Example:
    >>> from spark_gym.encoders import load_encoder
    >>> enc = load_encoder("vit-tiny-random")
    >>> enc(frames).cls.shape          # frames: uint8 (B, H, W, 3)
    torch.Size([B, 192])
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .registry import PRESETS, EncoderPreset, PreprocessConfig, get_preset, list_encoders

if TYPE_CHECKING:
    from .encoder import EncoderOutput, SparkEncoder
    from .loading import load_encoder

__all__ = [
    "PRESETS",
    "EncoderOutput",
    "EncoderPreset",
    "PreprocessConfig",
    "SparkEncoder",
    "get_preset",
    "list_encoders",
    "load_encoder",
]

_LAZY = {"EncoderOutput": ".encoder", "SparkEncoder": ".encoder", "load_encoder": ".loading"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
