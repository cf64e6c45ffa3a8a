"""Self-supervised pretraining objectives of the paper's Table 4, as further objectives of the same trainer.

* :class:`SimCLRModel` (``objective="simclr"``): NT-Xent between two views (Chen et al. 2020): encoder CLS ->
  projection MLP -> L2-normalised z; every other view in the batch is a negative; temperature 0.1.
* :class:`MoCoV3Model` (``"mocov3"``): MoCo v3 (Chen, Xie, He 2021): a projector and predictor on the encoder, a
  momentum copy of encoder + projector as key encoder (momentum 0.99 -> 1, cosine), the symmetric contrastive loss
  ``ctr(q1, k2) + ctr(q2, k1)`` with ``ctr = 2 tau CE(q k^T / tau)``, tau 0.2.
* :class:`DINOModel` (``"dino"``): DINO (Caron et al. 2021): a student (encoder + DINO head with an L2-normalised
  last layer) matches a momentum teacher's centred, sharpened output (teacher 0.04, student 0.1, centre momentum
  0.9, teacher momentum 0.996 -> 1); two global views, optionally local views (multi-crop). The teacher is the
  encoder a DINO run saves, as DINO evaluates it.

Views: ``SSLConfig.views="pair"`` (default) takes view 1 from x_t and view 2 from x_{t+k} of the same clip (the
paper's "pretrained on dynamic scenes, consecutive frames"); ``"frame"`` takes both from x_t. Each view is augmented
by :func:`~spark_gym.trainer.views.augment` with uniforms the trainer draws per (seed, step), as it draws masks.
The objectives' hyper-parameters are :class:`SSLConfig`, a plain, torch-free config kept in
:mod:`spark_gym.trainer.objective_config`.

``lightly`` has these losses, but ``lightly.loss`` imports torchvision, which does not import beside the pinned torch
2.13 here; they are written from the papers' formulas and tested against hand computations.
"""

from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from spark_gym.encoders import SparkEncoder

from .config import VIEWS, SSLConfig
from .objective import PostTrainingObjective, encoder_macs
from .ssl_losses import cosine_momentum, dino_loss, ema_update, moco_loss, nt_xent
from .views import DRAWS, augment

# SSLConfig and VIEWS (config.py) are re-exported: they were defined here, and callers still import them from here.
__all__ = [
    "VIEWS",
    "DINOHead",
    "DINOModel",
    "MoCoV3Model",
    "SSLConfig",
    "SSLOutput",
    "SimCLRModel",
    "cosine_momentum",
    "dino_loss",
    "ema_update",
    "moco_loss",
    "nt_xent",
]


@dataclass
class SSLOutput:
    """What the self-supervised objectives' ``forward`` returns.

    Attributes:
        loss: float32 scalar to back-propagate.
        parts: the named loss terms the trainer logs.
        cls: float (B, D), the encoder's CLS feature of the first view.
    """

    loss: torch.Tensor
    parts: dict[str, torch.Tensor]
    cls: torch.Tensor

    @property
    def terms(self) -> dict[str, torch.Tensor]:
        return self.parts


# -- heads ------------------------------------------------------------------------------------------
def _mlp(dims: list[int], *, last_bn: bool, bn: bool = True) -> nn.Sequential:
    """Linear layers with BatchNorm + ReLU between them (MoCo v3 / SimCLR v2 style); ``last_bn`` adds an affine-free
    BatchNorm after the last Linear (MoCo v3)."""
    layers: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(itertools.pairwise(dims)):
        last = i == len(dims) - 2
        layers.append(nn.Linear(d_in, d_out, bias=not (bn and (not last or last_bn))))
        if not last:
            if bn:
                layers.append(nn.BatchNorm1d(d_out))
            layers.append(nn.ReLU(inplace=True))
        elif last_bn:
            layers.append(nn.BatchNorm1d(d_out, affine=False))
    return nn.Sequential(*layers)


class DINOHead(nn.Module):
    """DINO's projection head: a 3-layer GELU MLP to a bottleneck, L2 normalisation, and a weight-normalised linear
    layer with unit norms (``norm_last_layer=True``) to K logits.

    Args:
        in_dim: D. hidden_dim: MLP width. bottleneck: its output. out_dim: K.
    """

    def __init__(self, in_dim: int, hidden_dim: int, bottleneck: int, out_dim: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, hidden_dim), nn.GELU(),
            nn.Linear(hidden_dim, bottleneck),
        )  # fmt: skip
        for module in self.mlp:
            if isinstance(module, nn.Linear):
                nn.init.trunc_normal_(module.weight, std=0.02)
                nn.init.zeros_(module.bias)
        self.prototypes = nn.Parameter(torch.empty(out_dim, bottleneck))
        nn.init.trunc_normal_(self.prototypes, std=0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x float (B, D) -> logits float (B, K)."""
        x = F.normalize(self.mlp(x), dim=-1)
        return x @ F.normalize(self.prototypes, dim=-1).T


# -- the objectives ---------------------------------------------------------------------------------
class _SelfSupervised(PostTrainingObjective):
    """Shared by SimCLR, MoCo v3 and DINO: views, their random draws, heads, bookkeeping, the EMA hook."""

    default_temperature: ClassVar[float] = 0.1
    default_momentum: ClassVar[float] = 0.0
    default_proj_dim: ClassVar[int] = 256

    def __init__(self, encoder: SparkEncoder, cfg: Any, ssl: SSLConfig | None = None) -> None:
        super().__init__(encoder, cfg, None, "")
        self.ssl = SSLConfig() if ssl is None else ssl
        if not encoder.family.has_cls:
            raise ValueError(
                f"objective {self.name!r} trains the CLS feature, and {encoder.family.name} encoders have no CLS token"
            )
        self.temperature = self.ssl.temperature or self.default_temperature
        self.momentum = self.default_momentum if self.ssl.momentum is None else self.ssl.momentum
        self.proj_dim = self.ssl.proj_dim or self.default_proj_dim
        self.current_momentum = self.momentum

    @property
    def num_views(self) -> int:
        return 2

    def view_scales(self) -> list[tuple[float, float]]:
        return [self.ssl.global_scale] * self.num_views

    def sample_masks(self, batch: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, ...]:
        """The augmentation uniforms of every view: ``(draws,)``, float (B, views, ``DRAWS``) on the model's device."""
        device = generator.device if generator is not None else self.device
        draws = torch.rand(batch, self.num_views, DRAWS, generator=generator, device=device)
        return (draws.to(self.device),)

    def _check_masks(self, batch: int, masks: Any, generator: torch.Generator | None) -> tuple[torch.Tensor, ...]:
        if masks is None:
            return self.sample_masks(batch, generator)
        expected = (batch, self.num_views, DRAWS)
        if len(masks) != 1 or tuple(masks[0].shape) != expected:
            shapes = [tuple(m.shape) for m in masks]
            raise ValueError(f"{self.name}: masks must be (draws {expected},), got {shapes}")
        return (masks[0].to(self.device, torch.float32),)

    def views(self, x_t: torch.Tensor, x_tk: torch.Tensor, draws: torch.Tensor) -> list[torch.Tensor]:
        """The augmented views, float (B, 3, S, S) each: view 1 from x_t, view 2 from x_{t+k} (``pair``) or x_t."""
        x_t = _as_float(x_t)
        second = _as_float(x_tk) if self.ssl.views == "pair" else x_t
        sources = [x_t, second] + [x_t] * (self.num_views - 2)
        return [augment(src, draws[:, v], scale=scale) for v, (src, scale) in enumerate(zip(sources,
                self.view_scales(), strict=True))]  # fmt: skip

    def set_checkpointing(self, enabled: bool) -> None:
        self.encoder.gradient_checkpointing = bool(enabled)

    def flops_per_sample(self) -> int:
        """Forward FLOPs per sample: the encoder on every view (N patches each), heads left out."""
        return 2 * self.num_views * encoder_macs(self.encoder, self.encoder.num_patches)

    def _check_pair(self, x_t: torch.Tensor, x_tk: torch.Tensor | None) -> torch.Tensor:
        if x_tk is None:
            if self.ssl.views == "pair":
                raise ValueError(f"{self.name} with views='pair' needs x_tk; pass frame pairs or use views='frame'")
            return x_t
        if x_tk.shape[0] != x_t.shape[0]:
            raise ValueError(
                f"x_t and x_tk must hold the same number of frames, got {x_t.shape[0]} and {x_tk.shape[0]}"
            )
        return x_tk


def _as_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 (B, H, W, 3) or float (B, 3, H, W) in [0, 1] -> float (B, 3, H, W) in [0, 1]."""
    if images.dtype == torch.uint8:
        return images.permute(0, 3, 1, 2).float() / 255.0
    return images.float()


class SimCLRModel(_SelfSupervised):
    """SimCLR pretraining: NT-Xent between two augmented views' projected CLS features.

    Example:
        >>> model = SimCLRModel(load_encoder("vit-micro-random"), SparkLossConfig())
        >>> model(x_t, x_tk).loss.backward()
    """

    name = "simclr"
    default_temperature = 0.1
    default_proj_dim = 128

    def __init__(self, encoder: SparkEncoder, cfg: Any, ssl: SSLConfig | None = None) -> None:
        super().__init__(encoder, cfg, ssl)
        dims = [encoder.embed_dim, self.ssl.hidden_dim, self.proj_dim]
        self.projector = _mlp(dims, last_bn=False).to(encoder.device)
        self.train()

    def heads(self) -> list[nn.Module]:
        return [self.projector]

    def forward(self, x_t, x_tk=None, generator=None, *, masks=None) -> SSLOutput:
        """The NT-Xent loss of a batch. x_t, x_tk: float (B, 3, H, W) in [0, 1] or uint8 (B, H, W, 3)."""
        x_tk = self._check_pair(x_t, x_tk)
        (draws,) = self._check_masks(x_t.shape[0], masks, generator)
        v1, v2 = self.views(x_t, x_tk, draws)
        cls = self.encoder(torch.cat([v1, v2])).cls
        z = self.projector(cls)
        loss = nt_xent(*z.chunk(2), self.temperature)
        return SSLOutput(loss, {"loss_ssl": loss}, cls[: x_t.shape[0]])


class MoCoV3Model(_SelfSupervised):
    """MoCo v3 pretraining: predictor(projector(encoder)) queries against a momentum encoder's keys, symmetrised.

    Example:
        >>> model = MoCoV3Model(load_encoder("vit-micro-random"), SparkLossConfig())
        >>> optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4)
        >>> model(x_t, x_tk).loss.backward(); optimizer.step(); model.after_step(1, 1000)
    """

    name = "mocov3"
    default_temperature = 0.2
    default_momentum = 0.99
    default_proj_dim = 256

    def __init__(self, encoder: SparkEncoder, cfg: Any, ssl: SSLConfig | None = None) -> None:
        super().__init__(encoder, cfg, ssl)
        hidden, out = self.ssl.hidden_dim, self.proj_dim
        self.projector = _mlp([encoder.embed_dim, hidden, hidden, out], last_bn=True).to(encoder.device)
        self.predictor = _mlp([out, hidden, out], last_bn=True).to(encoder.device)
        self.momentum_encoder = copy.deepcopy(encoder)
        self.momentum_projector = copy.deepcopy(self.projector)
        for module in self.fixed_modules():
            module.requires_grad_(False)
        self.train()

    def heads(self) -> list[nn.Module]:
        return [self.projector, self.predictor]

    def fixed_modules(self) -> list[nn.Module]:
        return [self.momentum_encoder, self.momentum_projector]

    def forward(self, x_t, x_tk=None, generator=None, *, masks=None) -> SSLOutput:
        """The symmetric MoCo v3 loss ``ctr(q1, k2) + ctr(q2, k1)`` of a batch."""
        x_tk = self._check_pair(x_t, x_tk)
        (draws,) = self._check_masks(x_t.shape[0], masks, generator)
        views = torch.cat(self.views(x_t, x_tk, draws))
        cls = self.encoder(views).cls
        q1, q2 = self.predictor(self.projector(cls)).chunk(2)
        with torch.no_grad():
            k1, k2 = self.momentum_projector(self.momentum_encoder(views).cls).chunk(2)
        loss = moco_loss(q1, k2, self.temperature) + moco_loss(q2, k1, self.temperature)
        return SSLOutput(loss, {"loss_ssl": loss}, cls[: x_t.shape[0]])

    def after_step(self, step: int, total_steps: int) -> None:
        """EMA of encoder + projector into the momentum copy, with the cosine-raised momentum."""
        self.current_momentum = cosine_momentum(self.momentum, step, total_steps)
        ema_update(self.momentum_encoder, self.encoder, self.current_momentum)
        ema_update(self.momentum_projector, self.projector, self.current_momentum)

    def flops_per_sample(self) -> int:
        """Forward FLOPs per sample: the encoder and its momentum copy on both views, heads left out."""
        return 2 * 2 * self.num_views * encoder_macs(self.encoder, self.encoder.num_patches)

    def train_flops_per_sample(self) -> int:
        """The encoder forward and backward (3x) on both views, the momentum copy forward only."""
        return 2 * 4 * self.num_views * encoder_macs(self.encoder, self.encoder.num_patches)


class DINOModel(_SelfSupervised):
    """DINO pretraining: a student matches a momentum teacher's centred, sharpened prototype distribution.

    Example:
        >>> model = DINOModel(load_encoder("vit-micro-random"), SparkLossConfig(), SSLConfig(local_crops=2))
        >>> optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4)
        >>> model(x_t, x_tk).loss.backward(); optimizer.step(); model.after_step(1, 1000)
        >>> teacher = model.result_encoder()      # the teacher, the encoder a run saves
    """

    name = "dino"
    default_momentum = 0.996
    default_proj_dim = 256

    def __init__(self, encoder: SparkEncoder, cfg: Any, ssl: SSLConfig | None = None) -> None:
        super().__init__(encoder, cfg, ssl)
        self.head = DINOHead(encoder.embed_dim, self.ssl.hidden_dim, self.proj_dim, self.ssl.dino_out_dim)
        self.head.to(encoder.device)
        self.teacher = copy.deepcopy(encoder)
        self.teacher_head = copy.deepcopy(self.head)
        for module in self.fixed_modules():
            module.requires_grad_(False)
        self.register_buffer("center", torch.zeros(1, self.ssl.dino_out_dim, device=encoder.device))
        self.train()

    @property
    def num_views(self) -> int:
        return 2 + self.ssl.local_crops

    def view_scales(self) -> list[tuple[float, float]]:
        return [self.ssl.global_scale] * 2 + [self.ssl.local_scale] * self.ssl.local_crops

    def heads(self) -> list[nn.Module]:
        return [self.head]

    def fixed_modules(self) -> list[nn.Module]:
        return [self.teacher, self.teacher_head]

    def train(self, mode: bool = True) -> DINOModel:
        super().train(mode)
        self.teacher.eval()
        return self

    def result_encoder(self) -> SparkEncoder:
        """The teacher: the encoder DINO evaluates and a run saves."""
        return self.teacher

    def forward(self, x_t, x_tk=None, generator=None, *, masks=None) -> SSLOutput:
        """The DINO loss of a batch; updates the centre (no gradient) in training mode."""
        x_tk = self._check_pair(x_t, x_tk)
        batch = x_t.shape[0]
        (draws,) = self._check_masks(batch, masks, generator)
        views = self.views(x_t, x_tk, draws)
        cls = self.encoder(torch.cat(views)).cls
        student = list(self.head(cls).chunk(self.num_views))
        with torch.no_grad():
            teacher = list(self.teacher_head(self.teacher(torch.cat(views[:2])).cls).chunk(2))
        loss = dino_loss(student, teacher, self.center, self.ssl.student_temp, self.ssl.teacher_temp)
        if self.training:
            self._update_center(torch.cat(teacher))
        return SSLOutput(loss, {"loss_ssl": loss}, cls[:batch])

    @torch.no_grad()
    def _update_center(self, teacher: torch.Tensor) -> None:
        total = teacher.sum(dim=0, keepdim=True)
        count = torch.tensor(float(teacher.shape[0]), device=teacher.device)
        import torch.distributed as tdist

        if tdist.is_available() and tdist.is_initialized():
            tdist.all_reduce(total)
            tdist.all_reduce(count)
        m = self.ssl.center_momentum
        self.center.mul_(m).add_(total / count, alpha=1 - m)

    def after_step(self, step: int, total_steps: int) -> None:
        """EMA of the student (encoder + head) into the teacher, with the cosine-raised momentum."""
        self.current_momentum = cosine_momentum(self.momentum, step, total_steps)
        ema_update(self.teacher, self.encoder, self.current_momentum)
        ema_update(self.teacher_head, self.head, self.current_momentum)

    def flops_per_sample(self) -> int:
        return 2 * (self.num_views + 2) * encoder_macs(self.encoder, self.encoder.num_patches)

    def train_flops_per_sample(self) -> int:
        macs = encoder_macs(self.encoder, self.encoder.num_patches)
        return 2 * (3 * self.num_views + 2) * macs
