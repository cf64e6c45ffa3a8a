"""The paper's Table 6 post-training baselines, as other objectives of the same trainer.

* :class:`MAEModel` (``objective="mae"``): masked autoencoding of the reference frame x_t. f_theta sees K visible
  patches (MAE's 25%), the decoder (the same ViT decoder SPARK uses, with a pixel head) reconstructs the others.
* :class:`SiamMAEModel` (``objective="siammae"``): correspondence. f_theta encodes the whole past frame x_t and
  K visible patches (SiamMAE's 5%) of the future frame x_{t+k}; a cross-attention decoder predicts the masked
  future patches from the visible ones and the past frame.

Both reconstruct the encoder's own normalised input pixels (``encoder.pixel_values``, so every backbone's
resolution and statistics apply), per patch layer-normed when ``normalize_targets`` (MAE's ``norm_pix_loss``),
with ``distance_da`` averaged over the masked patches. Unlike SPARK there is no frozen copy and no retention term:
that is exactly what Table 6 compares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from spark_gym.encoders import SparkEncoder

from .config import SparkLossConfig
from .decoder import CrossDecoder, SparkDecoder
from .objective import PostTrainingObjective, encoder_macs, gather_tokens, patch_distance

__all__ = ["MAEModel", "ReconstructionOutput", "SiamMAEModel", "patchify"]


def patchify(pixels: torch.Tensor, patch_size: int) -> torch.Tensor:
    """Cut images into raster-ordered, flattened patches.

    Args:
        pixels: float (B, C, S, S) with S a multiple of ``patch_size``.
        patch_size: p, pixels per patch side.

    Returns:
        float (B, N, p * p * C), N = (S / p)^2; patch ``i * (S / p) + j`` is row ``i``, column ``j``, flattened in
        (row, column, channel) order within the patch.
    """
    batch, channels, height, width = pixels.shape
    if height != width or height % patch_size:
        raise ValueError(f"pixels must be square with a side divisible by {patch_size}, got {tuple(pixels.shape)}")
    grid = height // patch_size
    x = pixels.reshape(batch, channels, grid, patch_size, grid, patch_size)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(batch, grid * grid, patch_size * patch_size * channels)


@dataclass
class ReconstructionOutput:
    """What the baselines' ``forward`` returns.

    Attributes:
        loss: float32 scalar, the reconstruction loss (mean over batch and masked patches).
        visible_idx: int64 (B, K), the visible patches of the reconstructed frame.
        masked_idx: int64 (B, M), the reconstructed patches.
        pred: float (B, M, 3 p^2), the decoder's pixel predictions in ``masked_idx`` order.
        target: float32 (B, M, 3 p^2), the pixel targets (normalised if configured).
        cls: float (B, D), f_theta's compact feature of x_t.
    """

    loss: torch.Tensor
    visible_idx: torch.Tensor
    masked_idx: torch.Tensor
    pred: torch.Tensor
    target: torch.Tensor
    cls: torch.Tensor

    @property
    def terms(self) -> dict[str, torch.Tensor]:
        """The loss terms the trainer logs beside ``loss``."""
        return {"loss_rec": self.loss}


class _PixelReconstruction(PostTrainingObjective):
    """Shared by the baselines: the mask ratio, a pixel-predicting decoder, pixel targets and the loss."""

    default_mask_ratio = 0.75
    decoder_type: type[SparkDecoder] = SparkDecoder

    def __init__(self, encoder: SparkEncoder, cfg: SparkLossConfig | None = None) -> None:
        cfg = SparkLossConfig() if cfg is None else cfg
        ratio = self.default_mask_ratio if cfg.mask_ratio is None else cfg.mask_ratio
        patches = encoder.num_patches
        visible = math.floor((1.0 - ratio) * patches + 1e-9)
        what = f"mask_ratio={ratio} ({self.name}) gives K = floor((1 - {ratio}) * {patches})"
        super().__init__(encoder, cfg, visible, what)
        self.mask_ratio = ratio
        self.pixels_per_patch = 3 * encoder.patch_size**2
        self.decoder = self.decoder_type(
            encoder.embed_dim, encoder.num_patches, encoder.grid_size, cfg, out_dim=self.pixels_per_patch
        ).to(encoder.device)
        self.train()

    def _loss(self, images: torch.Tensor, masked_idx: torch.Tensor, pred: torch.Tensor) -> tuple[torch.Tensor, ...]:
        with torch.no_grad():
            pixels = patchify(self.encoder.pixel_values(images).float(), self.encoder.patch_size)
            target = gather_tokens(pixels, masked_idx)
            if self.cfg.normalize_targets:
                target = F.layer_norm(target, (target.shape[-1],), eps=1e-6)
        return patch_distance(pred, target, self.cfg.distance_da).mean(), target


class MAEModel(_PixelReconstruction):
    """MAE post-training of an encoder: reconstruct x_t's masked patches (pixels) from its visible ones.

    Args:
        encoder: the encoder to adapt, used in place.
        cfg: uses ``mask_ratio`` (default 0.75), ``normalize_targets``, ``distance_da``, ``trainable`` and the
            decoder fields.

    Example:
        >>> model = MAEModel(load_encoder("vit-micro-random"), SparkLossConfig(decoder_width=64, decoder_heads=4))
        >>> model(x_t, x_tk).loss.backward()      # x_tk is accepted and unused
    """

    name = "mae"
    default_mask_ratio = 0.75

    def forward(
        self,
        x_t: torch.Tensor,
        x_tk: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        *,
        masks: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> ReconstructionOutput:
        """The MAE loss on the reference frames.

        Args:
            x_t: float (B, 3, H, W) in [0, 1] or uint8 (B, H, W, 3).
            x_tk: ignored (the pair's other frame; MAE sees single frames).
            generator, masks: as :meth:`SparkModel.forward`, over x_t's patches.
        """
        visible_idx, masked_idx = self._check_masks(x_t.shape[0], masks, generator)
        out = self.encoder.forward_tokens(self.encoder.embed(x_t), keep=visible_idx)
        pred = self.decoder(out.cls, out.patches, visible_idx, masked_idx)
        loss, target = self._loss(x_t, masked_idx, pred)
        return ReconstructionOutput(loss, visible_idx, masked_idx, pred, target, out.cls)

    def flops_per_sample(self) -> int:
        """Forward FLOPs per sample: f_theta on K patches plus the decoder (see :meth:`SparkModel.flops_per_sample`)."""
        return 2 * encoder_macs(self.encoder, self.num_visible) + self.decoder.flops(self.num_visible)


class SiamMAEModel(_PixelReconstruction):
    """SiamMAE post-training: predict x_{t+k}'s masked patches (pixels) from its visible ones and all of x_t.

    Args:
        encoder: the encoder to adapt, used in place (one f_theta for both frames: a siamese encoder).
        cfg: uses ``mask_ratio`` (default 0.95), ``normalize_targets``, ``distance_da``, ``trainable`` and the
            decoder fields (blocks become self-attention + cross-attention + MLP).

    Example:
        >>> model = SiamMAEModel(load_encoder("vit-tiny-random"), SparkLossConfig(decoder_width=64, decoder_heads=4))
        >>> model(x_t, x_tk).loss.backward()
    """

    name = "siammae"
    default_mask_ratio = 0.95
    decoder_type = CrossDecoder

    def forward(
        self,
        x_t: torch.Tensor,
        x_tk: torch.Tensor,
        generator: torch.Generator | None = None,
        *,
        masks: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> ReconstructionOutput:
        """The SiamMAE loss for (past, future) pairs.

        Args:
            x_t: past frames, float (B, 3, H, W) in [0, 1] or uint8 (B, H, W, 3).
            x_tk: future frames, same form and batch size.
            generator, masks: as :meth:`SparkModel.forward`, over x_{t+k}'s patches.
        """
        batch = x_t.shape[0]
        if x_tk.shape[0] != batch:
            raise ValueError(f"x_t and x_tk must hold the same number of frames, got {batch} and {x_tk.shape[0]}")
        visible_idx, masked_idx = self._check_masks(batch, masks, generator)
        past = self.encoder(x_t)
        future = self.encoder.forward_tokens(self.encoder.embed(x_tk), keep=visible_idx)
        pred = self.decoder(future.cls, future.patches, visible_idx, masked_idx, past.cls, past.patches)
        loss, target = self._loss(x_tk, masked_idx, pred)
        return ReconstructionOutput(loss, visible_idx, masked_idx, pred, target, past.cls)

    def flops_per_sample(self) -> int:
        """Forward FLOPs per sample: f_theta on all N patches of x_t and K of x_{t+k}, plus the cross decoder."""
        patches = self.encoder.num_patches
        encoders = encoder_macs(self.encoder, patches) + encoder_macs(self.encoder, self.num_visible)
        return 2 * encoders + self.decoder.flops(self.num_visible)
