"""What every post-training objective shares: the adapted encoder f_theta (and which of its parts train), a decoder,
one random visible/masked patch split per sample, and parameter bookkeeping.

Objectives (``SparkConfig.objective``):

* ``"spark"``: the paper's SPARK (:class:`~spark_gym.trainer.model.SparkModel`).
* ``"mae"``: masked-autoencoding post-training of the same encoder, MAE-style pixel reconstruction
  (:class:`~spark_gym.trainer.baselines.MAEModel`), the paper's Table 6 baseline.
* ``"siammae"``: correspondence post-training, SiamMAE-style: predict the masked future frame's pixels from its few
  visible patches and the whole past frame through a cross-attention decoder
  (:class:`~spark_gym.trainer.baselines.SiamMAEModel`), the other Table 6 baseline.

All three take the same ``(x_t, x_{t+k})`` pairs, optimiser and schedule, so they differ only in what is learned.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import nn

from spark_gym.encoders import SparkEncoder

if TYPE_CHECKING:
    from .model import SparkLossConfig

OBJECTIVES = ("spark", "mae", "siammae")
# Parameters of the backends' models that the encoder contract never runs (ViT's pooler, DINOv2's mask token for
# iBOT): they would sit in the optimizer without gradients, so they are frozen.
_UNUSED = ("pooler.", "embeddings.mask_token")
# Top-level backbone modules that run before the blocks; with trainable="last:<n>" they stay frozen.
_BEFORE_BLOCKS = ("embeddings", "pre_layrnorm")
_TRAINABLE = re.compile(r"last:(\d+)")


def check_objective(objective: str) -> str:
    if objective not in OBJECTIVES:
        raise ValueError(
            f"objective={objective!r} is unknown; use one of {', '.join(map(repr, OBJECTIVES))} ('spark' is the "
            "paper's method, 'mae' and 'siammae' its Table 6 post-training baselines)"
        )
    return objective


class PostTrainingObjective(nn.Module):
    """Base of the objectives: f_theta, its trainable parts, a decoder (set by the subclass) and mask sampling.

    Args:
        encoder: the encoder to adapt (f_theta), used in place; ``requires_grad`` is set per ``cfg.trainable``.
        cfg: the objective's hyper-parameters.
        num_visible: K, the visible patches of each masked frame (1 <= K <= N - 1).
        what: how K was computed, for the error when it is out of range (e.g. ``"visible_ratio=0.1 gives K = ..."``).

    Attributes:
        encoder: f_theta.
        decoder: the subclass's decoder.
        num_visible: K.
    """

    name: ClassVar[str] = ""
    decoder: nn.Module

    def __init__(self, encoder: SparkEncoder, cfg: SparkLossConfig, num_visible: int, what: str) -> None:
        super().__init__()
        num_patches = encoder.num_patches
        if not 0 < num_visible < num_patches:
            raise ValueError(
                f"{what} = {num_visible} visible patches of N = {num_patches}; K must be between 1 and "
                f"N - 1 = {num_patches - 1}: use a ratio that leaves at least one patch visible and one masked"
            )
        self.cfg = cfg
        self.num_visible = num_visible
        self.encoder = encoder
        self._set_trainable(cfg.last_blocks())

    def _set_trainable(self, last: int | None) -> None:
        backbone = self.encoder.backbone
        blocks = self.encoder.blocks
        if last is not None and last > len(blocks):
            raise ValueError(
                f"trainable='last:{last}' but the encoder has only {len(blocks)} blocks; use 'last:<n>' with "
                f"n <= {len(blocks)}, or 'all'"
            )
        if last is None:
            self.encoder.requires_grad_(True)
        else:
            self.encoder.requires_grad_(False)
            for block in list(blocks)[len(blocks) - last :]:
                block.requires_grad_(True)
            container = self.encoder.family.blocks_path[0]
            for name, child in backbone.named_children():
                if name not in _BEFORE_BLOCKS and name != container:
                    child.requires_grad_(True)
        for name, param in backbone.named_parameters():
            if name.startswith(_UNUSED):
                param.requires_grad_(False)

    @property
    def device(self) -> torch.device:
        return self.encoder.device

    def set_checkpointing(self, enabled: bool) -> None:
        """Activation checkpointing in f_theta's blocks and the decoder's: recompute activations in the backward
        pass (about a third more compute, far less activation memory)."""
        self.encoder.gradient_checkpointing = bool(enabled)
        self.decoder.checkpointing = bool(enabled)

    # -- masks ---------------------------------------------------------------------------------
    def sample_masks(self, batch: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw a random visible/masked split of the N patches for each sample.

        Args:
            batch: B.
            generator: optional torch generator for reproducible masks; the noise is drawn on its device.

        Returns:
            ``(visible_idx, masked_idx)``, int64 (B, K) and (B, M) on the model's device; per sample they partition
            ``range(N)`` (the first K and the last M entries of a random permutation).
        """
        device = generator.device if generator is not None else self.device
        noise = torch.rand(batch, self.encoder.num_patches, generator=generator, device=device)
        order = noise.argsort(dim=1).to(self.device)
        return order[:, : self.num_visible], order[:, self.num_visible :]

    def _check_masks(
        self, batch: int, masks: tuple[torch.Tensor, torch.Tensor] | None, generator: torch.Generator | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if masks is None:
            return self.sample_masks(batch, generator)
        visible_idx, masked_idx = (m.to(self.device, torch.int64) for m in masks)
        expected = ((batch, self.num_visible), (batch, self.encoder.num_patches - self.num_visible))
        if (tuple(visible_idx.shape), tuple(masked_idx.shape)) != expected:
            raise ValueError(
                f"masks must be (visible (B, K), masked (B, M)) = {expected}, got "
                f"{tuple(visible_idx.shape)} and {tuple(masked_idx.shape)}"
            )
        return visible_idx, masked_idx

    # -- bookkeeping -----------------------------------------------------------------------------
    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters to optimise: f_theta's trainable ones, then all of the decoder's (never a frozen copy's)."""
        params = [p for p in self.encoder.parameters() if p.requires_grad]
        return params + [p for p in self.decoder.parameters() if p.requires_grad]

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts: ``encoder_total``, ``encoder_trainable``, ``frozen`` (0 without a frozen copy),
        ``decoder``, and ``trainable`` (what :meth:`trainable_parameters` holds)."""
        encoder_trainable = sum(p.numel() for p in self.encoder.parameters() if p.requires_grad)
        decoder = sum(p.numel() for p in self.decoder.parameters())
        frozen = getattr(self, "frozen", None)
        return {
            "encoder_total": sum(p.numel() for p in self.encoder.parameters()),
            "encoder_trainable": encoder_trainable,
            "frozen": 0 if frozen is None else sum(p.numel() for p in frozen.parameters()),
            "decoder": decoder,
            "trainable": encoder_trainable + decoder,
        }

    def flops_per_sample(self) -> int:
        """Analytic forward FLOPs (2 x multiply-accumulates) of one training sample."""
        raise NotImplementedError

    def train_flops_per_sample(self) -> int:
        """FLOPs of one sample's training step: the backward pass costs about twice the forward of every part that
        needs gradients (all of them here; SPARK's frozen copy runs forward only)."""
        return 3 * self.flops_per_sample()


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


def build_model(encoder: SparkEncoder, objective: str, cfg: SparkLossConfig) -> PostTrainingObjective:
    """The model of ``objective`` (one of ``OBJECTIVES``) around ``encoder``."""
    check_objective(objective)
    if objective == "spark":
        from .model import SparkModel

        return SparkModel(encoder, cfg)
    from .baselines import MAEModel, SiamMAEModel

    return (MAEModel if objective == "mae" else SiamMAEModel)(encoder, cfg)
