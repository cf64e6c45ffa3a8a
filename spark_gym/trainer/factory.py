"""The objective factory: :func:`build_model` turns an objective's name (``SparkConfig.objective``) into its model.

It is the one module that imports every objective (:mod:`~spark_gym.trainer.model`,
:mod:`~spark_gym.trainer.baselines`, :mod:`~spark_gym.trainer.ssl`); they import only the base in
:mod:`~spark_gym.trainer.objective`, so the package has no import cycle.
"""

from __future__ import annotations

from spark_gym.encoders import SparkEncoder

from .baselines import MAEModel, SiamMAEModel
from .config import SSL_OBJECTIVES, SparkLossConfig, SSLConfig, check_objective, check_views
from .model import SparkModel
from .objective import PostTrainingObjective
from .ssl import DINOModel, MoCoV3Model, SimCLRModel

__all__ = ["build_model"]


def build_model(
    encoder: SparkEncoder, objective: str, cfg: SparkLossConfig, ssl: SSLConfig | None = None
) -> PostTrainingObjective:
    """The model of ``objective`` (one of ``OBJECTIVES``) around ``encoder``; ``ssl`` configures the
    self-supervised objectives (``check_views`` says which views fit which objective)."""
    check_objective(objective)
    check_views(objective, ssl)
    if objective in SSL_OBJECTIVES:
        model_cls = {"dino": DINOModel, "mocov3": MoCoV3Model, "simclr": SimCLRModel}[objective]
        return model_cls(encoder, cfg, ssl)
    if objective == "spark":
        return SparkModel(encoder, cfg)
    return (MAEModel if objective == "mae" else SiamMAEModel)(encoder, cfg)
