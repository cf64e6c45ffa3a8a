"""Batched image augmentations for the self-supervised objectives, driven by pre-drawn uniforms.

Each view of each sample is a function of ``DRAWS`` uniforms in [0, 1) (:func:`augment`). The trainer draws them for
the whole global batch from a generator seeded by (seed, step), exactly as it draws SPARK's masks, so resumed and
multi-process runs see the same views as one uninterrupted process. The recipe is SimCLR's / BYOL's, on tensors:
random resized crop, horizontal flip, colour jitter (brightness 0.4, contrast 0.4, saturation 0.2, applied with
probability 0.8) and grayscale (probability 0.2). Gaussian blur, solarisation and hue jitter are left out: at the
64 px the CPU models use, a blur of ImageNet's kernel size would erase most of the image.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["DRAWS", "augment"]

DRAWS = 10
"""Uniforms per view: area, aspect, centre x, centre y, flip, jitter?, brightness, contrast, saturation, gray?."""

_LUMA = (0.299, 0.587, 0.114)


def _gray(images: torch.Tensor) -> torch.Tensor:
    weights = images.new_tensor(_LUMA).view(1, 3, 1, 1)
    return (images * weights).sum(dim=1, keepdim=True)


def augment(
    images: torch.Tensor,
    draws: torch.Tensor,
    *,
    scale: tuple[float, float],
    ratio: tuple[float, float] = (3 / 4, 4 / 3),
    jitter: float = 0.8,
    grayscale: float = 0.2,
) -> torch.Tensor:
    """One augmented view per image.

    Args:
        images: float (B, 3, S, S) in [0, 1].
        draws: float (B, ``DRAWS``) uniforms in [0, 1), one row per image.
        scale: crop area as a share of the image, (low, high).
        ratio: crop aspect ratio width / height, (low, high), drawn log-uniformly.
        jitter: probability of colour jitter.
        grayscale: probability of converting to grayscale.

    Returns:
        float (B, 3, S, S) in [0, 1]: the crop resized back to S x S (bilinear), maybe flipped, jittered, gray.
    """
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be float (B, 3, S, S), got {tuple(images.shape)}")
    if draws.shape != (images.shape[0], DRAWS):
        raise ValueError(f"draws must be (B, {DRAWS}) = {(images.shape[0], DRAWS)}, got {tuple(draws.shape)}")
    u = draws.to(images.device, torch.float32)
    area = scale[0] + u[:, 0] * (scale[1] - scale[0])
    aspect = torch.exp(math.log(ratio[0]) + u[:, 1] * (math.log(ratio[1]) - math.log(ratio[0])))
    width = torch.sqrt(area * aspect).clamp(max=1.0)
    height = torch.sqrt(area / aspect).clamp(max=1.0)
    # Crop centre in [-1, 1] coordinates, chosen so the crop lies inside the image.
    cx = (1 - width) * (2 * u[:, 2] - 1)
    cy = (1 - height) * (2 * u[:, 3] - 1)
    flip = torch.where(u[:, 4] < 0.5, -1.0, 1.0)
    theta = torch.zeros(images.shape[0], 2, 3, device=images.device)
    theta[:, 0, 0] = width * flip
    theta[:, 0, 2] = cx
    theta[:, 1, 1] = height
    theta[:, 1, 2] = cy
    grid = F.affine_grid(theta, list(images.shape), align_corners=False)
    out = F.grid_sample(images.float(), grid, mode="bilinear", padding_mode="border", align_corners=False)

    on = (u[:, 5] < jitter).view(-1, 1, 1, 1)
    brightness = (1 + 0.4 * (2 * u[:, 6] - 1)).view(-1, 1, 1, 1)
    contrast = (1 + 0.4 * (2 * u[:, 7] - 1)).view(-1, 1, 1, 1)
    saturation = (1 + 0.2 * (2 * u[:, 8] - 1)).view(-1, 1, 1, 1)
    jittered = (out * brightness).clamp(0, 1)
    mean = _gray(jittered).mean(dim=(2, 3), keepdim=True)
    jittered = ((jittered - mean) * contrast + mean).clamp(0, 1)
    gray = _gray(jittered)
    jittered = ((jittered - gray) * saturation + gray).clamp(0, 1)
    out = torch.where(on, jittered, out)
    to_gray = (u[:, 9] < grayscale).view(-1, 1, 1, 1)
    return torch.where(to_gray, _gray(out).expand_as(out), out)
