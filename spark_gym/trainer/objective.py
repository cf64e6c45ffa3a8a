"""What every post-training objective shares: the base class :class:`PostTrainingObjective` (the adapted encoder
f_theta and which of its parts train, a decoder, one random visible/masked patch split per sample, parameter
bookkeeping) and the tensor helpers the objectives compute with (:func:`gather_tokens`, :func:`patch_distance`,
:func:`encoder_macs`).

Objectives (``SparkConfig.objective``; the names and their checks are plain config, in
:mod:`spark_gym.trainer.config`, and :func:`~spark_gym.trainer.factory.build_model` builds one by name):

* ``"spark"``: the paper's SPARK (:class:`~spark_gym.trainer.model.SparkModel`).
* ``"mae"``: masked-autoencoding post-training of the same encoder, MAE-style pixel reconstruction
  (:class:`~spark_gym.trainer.baselines.MAEModel`), the paper's Table 6 baseline.
* ``"siammae"``: correspondence post-training, SiamMAE-style: predict the masked future frame's pixels from its few
  visible patches and the whole past frame through a cross-attention decoder
  (:class:`~spark_gym.trainer.baselines.SiamMAEModel`), the other Table 6 baseline.
* ``"dino"``, ``"mocov3"``, ``"simclr"``: the self-supervised methods of Table 4 (:mod:`spark_gym.trainer.ssl`),
  for pretraining from scratch; with ``"mae"`` and ``"siammae"`` from a random-weight preset they are Table 4's rows.

All take the same ``(x_t, x_{t+k})`` pairs, optimiser and schedule, so they differ only in what is learned. The
objectives' modules import this one, never the reverse, so the package has no import cycle.
"""

from __future__ import annotations

from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from spark_gym.encoders import SparkEncoder

# OBJECTIVES, SSL_OBJECTIVES, check_objective, check_views and last_blocks are re-exported: they were defined here
# before the plain configs moved to config.py, and callers still import them from here.
from .config import DISTANCES, OBJECTIVES, SSL_OBJECTIVES, SparkLossConfig, check_objective, check_views, last_blocks

__all__ = [
    "OBJECTIVES",
    "SSL_OBJECTIVES",
    "PostTrainingObjective",
    "check_objective",
    "check_views",
    "encoder_macs",
    "gather_tokens",
    "last_blocks",
    "patch_distance",
]

# Parameters of the backends' models that the encoder contract never runs (ViT's pooler, DINOv2's mask token for
# iBOT): they would sit in the optimizer without gradients, so they are frozen.
_UNUSED = ("pooler.", "embeddings.mask_token")
# Top-level backbone modules that run before the blocks; with trainable="last:<n>" they stay frozen.
_BEFORE_BLOCKS = ("embeddings", "pre_layrnorm")


def gather_tokens(tokens: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """The tokens ``index`` picks per sample: tokens (B, N, D), index int64 (B, K) -> (B, K, D)."""
    return torch.gather(tokens, 1, index.unsqueeze(-1).expand(-1, -1, tokens.shape[-1]))


def patch_distance(pred: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """Per-patch distance between two token sets, computed in float32.

    Args:
        pred: float (B, K, D).
        target: float (B, K, D).
        kind: ``"mse"`` (mean over D of the squared error), ``"cosine"`` (1 - cosine similarity over D) or
            ``"smooth_l1"`` (mean over D of the Huber loss with beta 1.0).

    Returns:
        float32 (B, K).
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} must have the same shape")
    pred, target = pred.float(), target.float()
    if kind == "mse":
        return (pred - target).pow(2).mean(dim=-1)
    if kind == "cosine":
        return 1.0 - F.cosine_similarity(pred, target, dim=-1, eps=1e-8)
    if kind == "smooth_l1":
        return F.smooth_l1_loss(pred, target, reduction="none", beta=1.0).mean(dim=-1)
    raise ValueError(f"distance kind={kind!r} is unknown; use one of {', '.join(map(repr, DISTANCES))}")


def encoder_macs(encoder: SparkEncoder, kept: int) -> int:
    """Multiply-accumulates of one encoder pass that embeds all N patches and runs the blocks on ``kept`` of them."""
    config = encoder.backbone.config
    width, depth = encoder.embed_dim, len(encoder.blocks)
    if getattr(config, "intermediate_size", None):
        mlp = 2 * width * int(config.intermediate_size)
    elif getattr(config, "use_swiglu_ffn", False):
        hidden = (int(width * config.mlp_ratio * 2 / 3) + 7) // 8 * 8
        mlp = 3 * width * hidden
    else:
        mlp = 2 * width * int(width * config.mlp_ratio)
    tokens = kept + (1 if encoder.family.has_cls else 0)
    macs = encoder.num_patches * 3 * encoder.patch_size**2 * width
    macs += depth * (tokens * (4 * width * width + mlp) + 2 * tokens * tokens * width)
    backbone = encoder.backbone
    if encoder.family.name == "siglip" and getattr(config, "vision_use_head", True) and hasattr(backbone, "head"):
        # One probe query attending over the tokens: k and v projections over T, q and output for one token, MLP once.
        macs += 2 * tokens * width * width + 2 * width * width + 2 * tokens * width + mlp
    return macs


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
