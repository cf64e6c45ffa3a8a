"""The objectives' configuration, as plain dataclasses: their names (:data:`OBJECTIVES`), :class:`SparkLossConfig`
(SPARK's loss and decoder, and the masking baselines' ratio) and :class:`SSLConfig` (the self-supervised objectives),
with the checks they share.

Only the standard library is imported here (no torch); :mod:`spark_gym.trainer.config` re-exports every name.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

__all__ = [
    "DISTANCES",
    "FROZEN_DTYPES",
    "OBJECTIVES",
    "SSL_OBJECTIVES",
    "VIEWS",
    "SSLConfig",
    "SparkLossConfig",
    "check_objective",
    "check_views",
    "last_blocks",
]

OBJECTIVES = ("spark", "mae", "siammae", "dino", "mocov3", "simclr")
SSL_OBJECTIVES = ("dino", "mocov3", "simclr")
DISTANCES = ("mse", "cosine", "smooth_l1")
FROZEN_DTYPES = ("float32", "bfloat16")
VIEWS = ("pair", "frame")
_TRAINABLE = re.compile(r"last:(\d+)")


def check_objective(objective: str) -> str:
    """``objective`` if it is one of ``OBJECTIVES``, else ``ValueError`` listing them."""
    if objective not in OBJECTIVES:
        raise ValueError(
            f"objective={objective!r} is unknown; use one of {', '.join(map(repr, OBJECTIVES))} ('spark' is the "
            "paper's method, 'mae' and 'siammae' its Table 6 post-training baselines, 'dino', 'mocov3' and 'simclr' "
            "with them its Table 4 pretraining methods)"
        )
    return objective


def check_views(objective: str, ssl: SSLConfig | None) -> None:
    """``ValueError`` when ``ssl.views`` does not fit ``objective``: SPARK and SiamMAE predict x_(t+k) from x_t, so
    they need frame pairs (MAE reads x_t alone whatever the views; the self-supervised objectives take either)."""
    if ssl is not None and objective in ("spark", "siammae") and ssl.views != "pair":
        raise ValueError(
            f"SSLConfig.views={ssl.views!r} does not fit objective={objective!r}, which predicts x_(t+k) from x_t and "
            "so needs frame pairs: use views='pair', or a single-frame objective ('mae', or 'dino', 'mocov3', "
            "'simclr' with views='frame')"
        )


def last_blocks(trainable: str) -> int | None:
    """``None`` for ``"all"``, else the n of ``"last:<n>"``; ``ValueError`` for anything else."""
    if trainable == "all":
        return None
    match = _TRAINABLE.fullmatch(trainable) if isinstance(trainable, str) else None
    if match is None or int(match.group(1)) < 1:
        raise ValueError(
            f"trainable={trainable!r} is not understood; use 'all' or 'last:<n>' with n >= 1 blocks (e.g. 'last:2')"
        )
    return int(match.group(1))


# -- the objectives' hyper-parameters ------------------------------------------------------------------------------
@dataclass
class SparkLossConfig:
    """Hyper-parameters of the SPARK objective and its decoder.

    Attributes:
        visible_ratio: r in (0, 1), the share of target patches given to the decoder as hints (the paper masks 90%).
        alpha: weight of the retention loss L_R, >= 0. The paper only asks alpha > 0; 1.0 weighs the two per-patch
            means equally, which with ``normalize_targets`` puts both on the same unit-variance scale.
        distance_da: d, the per-patch distance of L_DA, one of ``DISTANCES``.
        distance_r: d', the per-patch distance of L_R, one of ``DISTANCES``.
        normalize_targets: layer-norm (no affine, eps 1e-6) each frozen token over D before the distance, as MAE's
            ``norm_pix_loss``: targets become scale-free, so the loss scale does not depend on the backbone (CLIP and
            DINOv2 tokens have a few very large channels). For L_R both sides are normalised the same way, so L_R is
            exactly 0 where f_theta equals f_theta0.
        decoder_width: width of the decoder's tokens (MAE's default 512); divisible by ``decoder_heads`` and by 4.
        decoder_depth: decoder blocks (the paper: eight ViT blocks).
        decoder_heads: attention heads per decoder block.
        decoder_mlp_ratio: decoder MLP hidden width as a multiple of ``decoder_width``.
        trainable: ``"all"`` trains every encoder parameter the contract uses; ``"last:<n>"`` trains only the last n
            blocks and the modules after them (final norm, SigLIP's pooling head); embeddings stay frozen.
        frozen_dtype: ``"float32"``, or ``"bfloat16"`` to run f_theta0 under bf16 autocast (its outputs are cast
            back to float32).
        mask_ratio: the masked share of the frame for the Table 6 baselines (``objective="mae"``: of x_t,
            ``"siammae"``: of x_{t+k}); ``None`` takes each method's own default, MAE 0.75 and SiamMAE 0.95. SPARK
            uses ``visible_ratio`` instead. The baselines reconstruct the encoder's normalised input pixels, per
            patch layer-normed when ``normalize_targets`` (MAE's ``norm_pix_loss``), with ``distance_da``.
    """

    visible_ratio: float = 0.1
    alpha: float = 1.0
    distance_da: str = "mse"
    distance_r: str = "mse"
    normalize_targets: bool = True
    decoder_width: int = 512
    decoder_depth: int = 8
    decoder_heads: int = 16
    decoder_mlp_ratio: float = 4.0
    trainable: str = "all"
    frozen_dtype: str = "float32"
    mask_ratio: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.visible_ratio < 1.0:
            raise ValueError(
                f"visible_ratio={self.visible_ratio!r} must lie strictly between 0 and 1 (the paper uses 0.1: 90% of "
                "the target patches masked)"
            )
        if not self.alpha >= 0.0:
            raise ValueError(f"alpha={self.alpha!r} must be >= 0 (the weight of the retention loss L_R; default 1.0)")
        for name in ("distance_da", "distance_r"):
            value = getattr(self, name)
            if value not in DISTANCES:
                raise ValueError(f"{name}={value!r} is not a distance; use one of {', '.join(map(repr, DISTANCES))}")
        if self.decoder_depth < 1:
            raise ValueError(f"decoder_depth={self.decoder_depth!r} must be >= 1 (the paper uses 8 blocks)")
        if self.decoder_heads < 1 or self.decoder_width < 1:
            raise ValueError(
                f"decoder_width={self.decoder_width!r} and decoder_heads={self.decoder_heads!r} must both be >= 1"
            )
        if self.decoder_width % self.decoder_heads:
            raise ValueError(
                f"decoder_width={self.decoder_width} is not divisible by decoder_heads={self.decoder_heads}; pick a "
                f"width that is a multiple of the heads (e.g. {self.decoder_heads * 32})"
            )
        if self.decoder_width % 4:
            raise ValueError(
                f"decoder_width={self.decoder_width} must be a multiple of 4 (the 2-D sin-cos position embeddings "
                "split it into row/column sin/cos quarters)"
            )
        if not self.decoder_mlp_ratio > 0:
            raise ValueError(f"decoder_mlp_ratio={self.decoder_mlp_ratio!r} must be > 0 (default 4.0)")
        self.last_blocks()  # validates the trainable string
        if self.mask_ratio is not None and not 0.0 < self.mask_ratio < 1.0:
            raise ValueError(
                f"mask_ratio={self.mask_ratio!r} must lie strictly between 0 and 1, or be None for the method's own "
                "default (MAE 0.75, SiamMAE 0.95)"
            )
        if self.frozen_dtype not in FROZEN_DTYPES:
            raise ValueError(
                f"frozen_dtype={self.frozen_dtype!r} is not supported; use one of {', '.join(map(repr, FROZEN_DTYPES))}"
            )

    def last_blocks(self) -> int | None:
        """``None`` for ``trainable="all"``, else the n of ``"last:<n>"``; ``ValueError`` for anything else."""
        return last_blocks(self.trainable)

    def num_visible(self, num_patches: int) -> int:
        """K = floor(r N), with a 1e-9 guard so that e.g. 0.29 * 100 gives 29, not 28."""
        return math.floor(self.visible_ratio * num_patches + 1e-9)


@dataclass
class SSLConfig:
    """Hyper-parameters of the self-supervised objectives (``None``: the method's paper default).

    Attributes:
        views: ``"pair"`` (views from x_t and x_{t+k}) or ``"frame"`` (both from x_t).
        temperature: SimCLR's (0.1) or MoCo v3's (0.2) softmax temperature.
        momentum: base momentum of the EMA copy, raised to 1 by a cosine over the run (MoCo v3 0.99, DINO 0.996).
        hidden_dim: hidden width of the projection / prediction MLPs and of DINO's head.
        proj_dim: output of the projector (SimCLR 128, MoCo v3 256) and DINO's bottleneck (256).
        dino_out_dim: K, DINO's prototypes (the paper: 65536; smaller for small models).
        teacher_temp, student_temp: DINO's sharpening temperatures.
        center_momentum: DINO's centre EMA momentum.
        local_crops: DINO's extra local views (multi-crop); they are resized to the encoder's input size, since the
            encoder contract runs at one resolution, so each costs as much as a global view.
        global_scale: crop area range of the two global views.
        local_scale: crop area range of the local views.
    """

    views: str = "pair"
    temperature: float | None = None
    momentum: float | None = None
    hidden_dim: int = 1024
    proj_dim: int | None = None
    dino_out_dim: int = 4096
    teacher_temp: float = 0.04
    student_temp: float = 0.1
    center_momentum: float = 0.9
    local_crops: int = 0
    global_scale: tuple[float, float] = (0.25, 1.0)
    local_scale: tuple[float, float] = (0.05, 0.25)

    def __post_init__(self) -> None:
        if self.views not in VIEWS:
            raise ValueError(f"SSLConfig.views={self.views!r} is unknown; use 'pair' (x_t and x_(t+k)) or 'frame'")
        for name in ("temperature", "teacher_temp", "student_temp"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"SSLConfig.{name}={value!r} must be > 0")
        for name in ("momentum", "center_momentum"):
            value = getattr(self, name)
            if value is not None and not 0 <= value <= 1:
                raise ValueError(f"SSLConfig.{name}={value!r} must lie in [0, 1]")
        for name in ("hidden_dim", "dino_out_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"SSLConfig.{name}={getattr(self, name)!r} must be >= 1")
        if self.proj_dim is not None and self.proj_dim < 1:
            raise ValueError(f"SSLConfig.proj_dim={self.proj_dim!r} must be >= 1")
        if isinstance(self.local_crops, bool) or not isinstance(self.local_crops, int) or self.local_crops < 0:
            raise ValueError(f"SSLConfig.local_crops={self.local_crops!r} must be an int >= 0")
        for name in ("global_scale", "local_scale"):
            low, high = (float(v) for v in getattr(self, name))
            if not 0 < low <= high <= 1:
                raise ValueError(f"SSLConfig.{name}={getattr(self, name)!r} must satisfy 0 < low <= high <= 1")
