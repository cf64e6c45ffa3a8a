"""SPARK post-training (the paper's section 3.2): adapt any supported encoder on video so its CLS token
becomes a compact, dynamics-aware state, while its patch tokens stay close to the original model's.

Example:
    >>> from spark_gym.trainer import SparkConfig, train
    >>> result = train(SparkConfig(encoder="clip-b16", data=["videos/"], out_dir="runs/clip"))
    >>> result.encoder_dir      # load_encoder(...) and SparkObservationWrapper(encoder=...) take it

Objectives: ``"spark"`` (default), and the paper's Table 6 baselines ``"mae"`` and ``"siammae"``
(``SparkConfig.objective``). Data: video folders, frame arrays, or ``register_source`` for anything else.

Command line: ``spark-gym train --help``; several processes: ``torchrun --nproc-per-node N -m spark_gym.trainer``.
This subpackage imports torch, numpy and ``spark_gym.encoders`` only (no gymnasium, no simulator).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import lazy_loader

if TYPE_CHECKING:
    from .baselines import MAEModel, SiamMAEModel
    from .config import OBJECTIVES, SparkConfig, SparkLossConfig
    from .factory import build_model
    from .loop import TrainResult, train
    from .model import SparkModel
    from .sources import register_source

# Loaded on first use (PEP 562, lazy_loader): the command line and the config modules need no torch.
__getattr__, __dir__, _ = lazy_loader.attach(
    __name__,
    submod_attrs={
        "baselines": ["MAEModel", "SiamMAEModel"],
        "config": ["OBJECTIVES", "SparkConfig", "SparkLossConfig"],
        "factory": ["build_model"],
        "model": ["SparkModel"],
        "sources": ["register_source"],
        "loop": ["TrainResult", "train"],
    },
)

__all__ = [
    "OBJECTIVES",
    "MAEModel",
    "SiamMAEModel",
    "SparkConfig",
    "SparkLossConfig",
    "SparkModel",
    "TrainResult",
    "build_model",
    "register_source",
    "train",
]
