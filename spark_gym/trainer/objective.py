"""What every post-training objective shares: the adapted encoder f_theta (and which of its parts train), a decoder,
one random visible/masked patch split per sample, and parameter bookkeeping.

Objectives (``SparkConfig.objective``):

* ``"spark"``: the paper's SPARK (:class:`~spark_gym.trainer.model.SparkModel`).
* ``"mae"``: masked-autoencoding post-training of the same encoder, MAE-style pixel reconstruction
  (:class:`~spark_gym.trainer.baselines.MAEModel`), the paper's Table 6 baseline.
* ``"siammae"``: correspondence post-training, SiamMAE-style: predict the masked future frame's pixels from its few
  visible patches and the whole past frame through a cross-attention decoder
  (:class:`~spark_gym.trainer.baselines.SiamMAEModel`), the other Table 6 baseline.
* ``"dino"``, ``"mocov3"``, ``"simclr"``: the self-supervised methods of Table 4 (:mod:`spark_gym.trainer.ssl`),
  for pretraining from scratch; with ``"mae"`` and ``"siammae"`` from a random-weight preset they are Table 4's rows.

All take the same ``(x_t, x_{t+k})`` pairs, optimiser and schedule, so they differ only in what is learned.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import nn

from spark_gym.encoders import SparkEncoder

if TYPE_CHECKING:
    from .model import SparkLossConfig
    from .ssl import SSLConfig

OBJECTIVES = ("spark", "mae", "siammae", "dino", "mocov3", "simclr")
SSL_OBJECTIVES = ("dino", "mocov3", "simclr")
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
            "paper's method, 'mae' and 'siammae' its Table 6 post-training baselines, 'dino', 'mocov3' and 'simclr' "
            "with them its Table 4 pretraining methods)"
        )
    return objective


class PostTrainingObjective(nn.Module):
    """Base of the objectives: f_theta, its trainable parts, a decoder (set by the subclass) and mask sampling.

    Args:
        encoder: the encoder to adapt (f_theta), used in place; ``requires_grad`` is set per ``cfg.trainable``.
        cfg: the objective's hyper-parameters.
        num_visible: K, the visible patches of each masked frame (1 <= K <= N - 1); ``None`` for objectives that
            mask nothing (the self-supervised ones).
        what: how K was computed, for the error when it is out of range (e.g. ``"visible_ratio=0.1 gives K = ..."``).

    Attributes:
        encoder: f_theta.
        decoder: the subclass's decoder.
        num_visible: K.
    """

    name: ClassVar[str] = ""
    decoder: nn.Module

    def __init__(self, encoder: SparkEncoder, cfg: SparkLossConfig, num_visible: int | None, what: str) -> None:
        super().__init__()
        num_patches = encoder.num_patches
        if num_visible is not None and not 0 < num_visible < num_patches:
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

    def after_step(self, step: int, total_steps: int) -> None:
        """Called by the trainer after optimizer step ``step`` (1-based) of ``total_steps``: momentum encoders update
        here."""

    def result_encoder(self) -> SparkEncoder:
        """The encoder a run saves (f_theta; DINO's teacher)."""
        return self.encoder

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
    def heads(self) -> list[nn.Module]:
        """The trained modules besides f_theta: the decoder (the self-supervised objectives: their heads)."""
        return [self.decoder]

    def fixed_modules(self) -> list[nn.Module]:
        """Copies that are never optimised: SPARK's frozen f_theta0, the momentum encoders (empty otherwise)."""
        frozen = getattr(self, "frozen", None)
        return [] if frozen is None else [frozen]

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters to optimise: f_theta's trainable ones, then the heads' (never a fixed copy's)."""
        params = [p for p in self.encoder.parameters() if p.requires_grad]
        return params + [p for head in self.heads() for p in head.parameters() if p.requires_grad]

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts: ``encoder_total``, ``encoder_trainable``, ``frozen`` (the fixed copies, 0 without one),
        ``decoder`` (the heads), and ``trainable`` (what :meth:`trainable_parameters` holds)."""
        encoder_trainable = sum(p.numel() for p in self.encoder.parameters() if p.requires_grad)
        heads = sum(p.numel() for head in self.heads() for p in head.parameters())
        return {
            "encoder_total": sum(p.numel() for p in self.encoder.parameters()),
            "encoder_trainable": encoder_trainable,
            "frozen": sum(p.numel() for module in self.fixed_modules() for p in module.parameters()),
            "decoder": heads,
            "trainable": encoder_trainable + heads,
        }

    def flops_per_sample(self) -> int:
        """Analytic forward FLOPs (2 x multiply-accumulates) of one training sample."""
        raise NotImplementedError

    def train_flops_per_sample(self) -> int:
        """FLOPs of one sample's training step: the backward pass costs about twice the forward of every part that
        needs gradients (all of them here; SPARK's frozen copy runs forward only)."""
        return 3 * self.flops_per_sample()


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


def build_model(
    encoder: SparkEncoder, objective: str, cfg: SparkLossConfig, ssl: SSLConfig | None = None
) -> PostTrainingObjective:
    """The model of ``objective`` (one of ``OBJECTIVES``) around ``encoder``; ``ssl`` configures the
    self-supervised objectives (``check_views`` says which views fit which objective)."""
    check_objective(objective)
    check_views(objective, ssl)
    if objective in SSL_OBJECTIVES:
        from .ssl import DINOModel, MoCoV3Model, SimCLRModel

        model_cls = {"dino": DINOModel, "mocov3": MoCoV3Model, "simclr": SimCLRModel}[objective]
        return model_cls(encoder, cfg, ssl)
    if objective == "spark":
        from .model import SparkModel

        return SparkModel(encoder, cfg)
    from .baselines import MAEModel, SiamMAEModel

    return (MAEModel if objective == "mae" else SiamMAEModel)(encoder, cfg)
