"""The trainer's configuration, as plain dataclasses: :class:`SparkConfig` (one run, written into its ``out_dir``)
and the parts it holds, :class:`SparkLossConfig` (objective and decoder), :class:`SSLConfig` (the self-supervised
objectives) and :class:`PairSampling` (how pairs are drawn), with the checks they share.

Only the standard library and numpy are imported here (no torch), so a run can be configured, validated and written
without the model code; the modules that use these names re-export them from their old homes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DISTANCES",
    "FROZEN_DTYPES",
    "OBJECTIVES",
    "PRECISIONS",
    "SSL_OBJECTIVES",
    "VIEWS",
    "PairSampling",
    "SSLConfig",
    "SparkConfig",
    "SparkLossConfig",
    "check_fps",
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


def check_fps(fps: Any, what: str) -> float:
    """``fps`` as a float if it is a positive number of frames per second; ``ValueError`` naming ``what`` else."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) or not fps > 0:
        raise ValueError(f"{what} must be a positive number of frames per second, got {fps!r}")
    return float(fps)


def _pair(value: Any, name: str) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"PairSampling.{name} must be a (low, high) pair of numbers, got {value!r}") from None
    return low, high


# -- the parts of a run ------------------------------------------------------------------------------------------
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


@dataclass
class PairSampling:
    """How pairs are drawn from a clip. Offsets are in frames at ``reference_fps`` (30, the paper's rate).

    ``crop_scale`` defaults to (0.5, 1.0) rather than torchvision's (0.08, 1.0): large crops keep the scene's layout,
    which the dynamics objective needs, and a 0.9-masked target would otherwise see too little of the same scene.
    """

    min_offset: int = 4
    max_offset: int = 96
    reference_fps: float = 30.0
    repeats: int = 4
    image_size: int = 224
    crop_scale: tuple[float, float] = (0.5, 1.0)
    crop_ratio: tuple[float, float] = (3 / 4, 4 / 3)
    flip: bool = True

    def __post_init__(self) -> None:
        for name in ("min_offset", "max_offset", "repeats", "image_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"PairSampling.{name} must be an integer >= 1, got {value!r}")
        if self.max_offset < self.min_offset:
            raise ValueError(
                f"PairSampling.max_offset ({self.max_offset}) is below min_offset ({self.min_offset}); "
                "set max_offset >= min_offset"
            )
        check_fps(self.reference_fps, "PairSampling.reference_fps")
        low, high = _pair(self.crop_scale, "crop_scale")
        if not 0 < low <= high <= 1:
            raise ValueError(
                f"PairSampling.crop_scale must satisfy 0 < low <= high <= 1 (area fractions), got {(low, high)}"
            )
        low, high = _pair(self.crop_ratio, "crop_ratio")
        if not 0 < low <= high:
            raise ValueError(
                f"PairSampling.crop_ratio must satisfy 0 < low <= high (width / height), got {(low, high)}"
            )


# -- a run ----------------------------------------------------------------------------------------------------
PRECISIONS = ("fp32", "bf16")


@dataclass
class SparkConfig:
    """A SPARK post-training run (section 3.2 of the paper; defaults scaled down from section 4.2)."""

    encoder: str = "vit-tiny-random"
    """Encoder to adapt: a preset, ``hf:<id or dir>`` or a saved encoder directory."""
    objective: str = "spark"
    """``spark`` (the paper's L_DA + alpha L_R), the Table 6 baselines ``mae`` (masked autoencoding of x_t) and
    ``siammae`` (predict the masked x_{t+k} from x_t), or the Table 4 pretraining methods ``dino``, ``mocov3`` and
    ``simclr`` (``ssl``); same data, optimiser and schedule."""
    data: list[str] = field(default_factory=list)
    """Video folders (Kinetics layout or any tree), list files (one video path per line), .npz / .h5 frame arrays
    or folders of them, or ``<scheme>:<spec>`` for a source registered with ``register_source`` (e.g. env
    rollouts)."""
    out_dir: str = "runs/spark"
    """Run folder: config.json, checkpoints/, tensorboard/, encoder/ (the result)."""
    data_fps: float = 30.0
    """Frame rate assumed for .npz frame arrays that do not record one."""
    sampling: PairSampling = field(default_factory=PairSampling)
    """Pair sampling: offsets (frames at 30 fps), repeated sampling, crop."""
    loss: SparkLossConfig = field(default_factory=SparkLossConfig)
    """Objective and decoder: visible ratio r, alpha, distances, decoder size, trainable blocks."""
    ssl: SSLConfig = field(default_factory=SSLConfig)
    """The self-supervised objectives (dino, mocov3, simclr): views, heads, temperatures, momentum, multi-crop."""
    batch_size: int = 64
    """Pairs per optimizer step, over all processes (the paper: 1536). Must be a multiple of
    sampling.repeats x world size."""
    steps: int = 1000
    """Optimizer steps (ignored when ``epochs`` is set)."""
    epochs: float | None = None
    """Passes over the clips; when set, ``steps = round(epochs * clips / (batch_size / sampling.repeats))`` with the
    data's usable clip count. Each clip gives ``sampling.repeats`` pairs per pass (repeated sampling), so the paper's
    50 Kinetics-400 epochs x 4 repeats (200 effective) at batch 1536 are ``epochs=50``: about 31.3k steps for its
    ~240k clips."""
    lr: float = 1.5e-4
    """Base learning rate for a batch of 256 pairs; the run uses lr * batch_size / 256."""
    min_lr_ratio: float = 0.01
    """The cosine schedule ends at lr * min_lr_ratio."""
    warmup_steps: int = 50
    """Linear warm-up steps."""
    weight_decay: float = 0.05
    """AdamW weight decay (not applied to biases, norms, tokens and position embeddings)."""
    betas: tuple[float, float] = (0.9, 0.95)
    """AdamW betas."""
    grad_clip: float = 1.0
    """Max global gradient norm (0 disables clipping)."""
    accum_steps: int = 1
    """Micro-batches per optimizer step (gradient accumulation)."""
    precision: str = "fp32"
    """``fp32`` or ``bf16`` (autocast on CUDA and CPU; weights and optimizer stay fp32)."""
    device: str = "cpu"
    """``cpu`` or ``cuda``; under torchrun each process takes cuda:<LOCAL_RANK>."""
    activation_checkpointing: bool = False
    """Recompute block activations in the backward pass (encoder and decoder): ~1/3 more compute, far less
    memory; for large batches or encoders on a GPU."""
    compile: str | None = None
    """``torch.compile`` the model with this backend: ``inductor`` (the fast one; the first steps compile for
    minutes, on CPU with a C++ compiler), ``aot_eager`` (graph capture only, quick to start), or None (eager)."""
    num_workers: int = 0
    """DataLoader workers per process (0 decodes in the training process)."""
    check_clips: int = 512
    """Clips probed (length, frame rate, a decode of frame 0) before training, to fail fast on broken data;
    0 probes all (slow on Kinetics: ~10-40 ms per clip)."""
    seed: int = 0
    """Seeds data sampling, masks and initialisation of the decoder."""
    log_every: int = 10
    """Steps between history entries / TensorBoard scalars."""
    save_every: int = 200
    """Steps between checkpoints (a final one is always written)."""
    keep_last: int = 2
    """Checkpoints kept."""
    resume: bool = True
    """Continue from the newest checkpoint in out_dir when there is one."""
    tensorboard: bool = True
    """Write TensorBoard scalars to out_dir/tensorboard (rank 0)."""
    progress: bool = True
    """Show a progress bar (rank 0)."""
    wandb_project: str | None = None
    """Also log to Weights & Biases under this project (rank 0; ``pip install wandb``; ``WANDB_MODE=offline``
    works without a network)."""

    def validate(self, world_size: int = 1) -> None:
        """Raise ``ValueError`` naming the field, the value and the fix."""
        check_objective(self.objective)
        check_views(self.objective, self.ssl)
        if self.compile is not None:
            import torch._dynamo

            backends = torch._dynamo.list_backends(exclude_tags=())
            if self.compile not in backends:
                raise ValueError(
                    f"SparkConfig.compile={self.compile!r} is not a torch.compile backend; use 'inductor', "
                    f"'aot_eager' or None (available: {', '.join(backends)})"
                )
        if not self.data:
            raise ValueError("SparkConfig.data is empty; pass video folders, list files or .npz frame arrays")
        if self.epochs is not None and not self.epochs > 0:
            raise ValueError(f"SparkConfig.epochs={self.epochs!r} must be > 0 (passes over the clips), or None")
        for name in ("steps", "batch_size", "accum_steps", "log_every", "save_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"SparkConfig.{name}={getattr(self, name)} must be >= 1")
        if self.precision not in PRECISIONS:
            raise ValueError(f"SparkConfig.precision={self.precision!r} is unknown; use 'fp32' or 'bf16'")
        if self.lr <= 0 or not 0 <= self.min_lr_ratio <= 1 or self.warmup_steps < 0 or self.weight_decay < 0:
            raise ValueError("SparkConfig: lr must be > 0, min_lr_ratio in [0, 1], warmup_steps and weight_decay >= 0")
        unit = self.sampling.repeats * world_size * self.accum_steps
        if self.batch_size < unit or self.batch_size % unit:
            raise ValueError(
                f"SparkConfig.batch_size={self.batch_size} must be a positive multiple of sampling.repeats "
                f"({self.sampling.repeats}) x world size ({world_size}) x accum_steps ({self.accum_steps}) = {unit}, "
                "so every process gets whole clips; raise batch_size or lower repeats"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def write(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2))

    def fingerprint(self) -> dict[str, Any]:
        """Fields a resumed run must share with the checkpoint it continues."""
        return {
            "encoder": self.encoder,
            "objective": self.objective,
            "loss": dataclasses.asdict(self.loss),
            **({"ssl": dataclasses.asdict(self.ssl)} if self.objective in SSL_OBJECTIVES else {}),
            "sampling": dataclasses.asdict(self.sampling),
            "batch_size": self.batch_size,
            "seed": self.seed,
            "data": list(self.data),
        }
