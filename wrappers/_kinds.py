"""Which part of an encoder's output becomes the feature of one frame: ``cls``, ``mean``, ``cls+mean``, ``tokens:KxK``.

What each kind means per family (the encoder contract's ``cls`` and ``patches``, after the final norm):

- ``cls``: CLIP, DINOv2, ViT and Theia's DeiT: the CLS token. SigLIP has no CLS token: its attention-pooling head's
  output (the image embedding SigLIP was trained on). Theia distils only spatial tokens, so its CLS token was never a
  distillation target: ``mean`` or ``tokens`` carry what it learnt.
- ``mean``: the average of the patch tokens (for SigLIP: of the tokens its pooling head reads).
- ``cls+mean``: both, concatenated: ``[cls, mean]``, 2 x D.
- ``tokens:KxK``: the S/P x S/P patch grid average-pooled to K x K cells (K must divide the grid), laid out
  channels-first ``(D, K, K)`` and flattened, so a neck reshapes it into a conv input (CortexBench's ``use_cls=False``
  compression layer, Theia's CortexBench heads, lerobot's spatial softmax all read this grid).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

NAMES = ("cls", "mean", "cls+mean")
SPEC_HELP = "'cls', 'mean', 'cls+mean' or 'tokens:KxK' (patch tokens average-pooled to a K x K grid, e.g. 'tokens:4x4')"
_TOKENS = re.compile(r"^tokens:(\d+)x(\d+)$")


@dataclass(frozen=True)
class FeatureKind:
    """A parsed ``features=`` option.

    Attributes:
        name: ``"cls"``, ``"mean"``, ``"cls+mean"`` or ``"tokens"``.
        grid: K for ``tokens`` (0 otherwise).

    Example:
        >>> kind = FeatureKind.parse("tokens:2x2")
        >>> kind.dim(64), kind.shape(64), kind.spec
        (256, (64, 2, 2), 'tokens:2x2')
    """

    name: str
    grid: int = 0

    @classmethod
    def parse(cls, spec: Any, owner: str = "features") -> FeatureKind:
        """``"cls" | "mean" | "cls+mean" | "tokens:KxK"`` -> a ``FeatureKind``; ``ValueError`` naming the options."""
        if isinstance(spec, FeatureKind):
            return spec
        if not isinstance(spec, str):
            raise TypeError(f"{owner}: features must be a string, {SPEC_HELP}; got {type(spec).__name__}")
        if spec in NAMES:
            return cls(spec)
        match = _TOKENS.match(spec)
        if match is None:
            raise ValueError(f"{owner}: features={spec!r} is unknown; use {SPEC_HELP}")
        rows, cols = int(match.group(1)), int(match.group(2))
        if rows != cols or rows < 1:
            raise ValueError(
                f"{owner}: features={spec!r}: the token grid must be square with K >= 1 (patch grids are square), "
                f"e.g. 'tokens:{max(rows, 1)}x{max(rows, 1)}'"
            )
        return cls("tokens", rows)

    @property
    def spec(self) -> str:
        """The option string this kind parses from."""
        return f"tokens:{self.grid}x{self.grid}" if self.name == "tokens" else self.name

    @property
    def is_tokens(self) -> bool:
        return self.name == "tokens"

    def shape(self, embed_dim: int) -> tuple[int, ...]:
        """One frame's feature shape: ``(D,)``, ``(2 D,)`` or ``(D, K, K)``."""
        if self.name == "tokens":
            return (embed_dim, self.grid, self.grid)
        return (2 * embed_dim,) if self.name == "cls+mean" else (embed_dim,)

    def dim(self, embed_dim: int) -> int:
        """One frame's feature width, the product of :meth:`shape`."""
        width = 1
        for side in self.shape(embed_dim):
            width *= side
        return width

    def check_encoder(self, encoder: Any, owner: str) -> None:
        """Raise ``ValueError`` naming the fix when ``encoder``'s patch grid cannot give this kind."""
        if self.name == "cls":
            return
        grid = int(getattr(encoder, "grid_size", 0))
        if grid < 1:
            raise ValueError(
                f"{owner}: features={self.spec!r} reads patch tokens, but this encoder has none "
                f"(grid {grid} x {grid}); use features='cls'"
            )
        if self.name != "tokens":
            return
        if self.grid > grid:
            raise ValueError(
                f"{owner}: features={self.spec!r}: K = {self.grid} is larger than the encoder's {grid} x {grid} patch "
                f"grid ({encoder.image_size} px / {encoder.patch_size} px patches); use a K that divides {grid}: "
                f"{_divisors(grid)}"
            )
        if grid % self.grid:
            raise ValueError(
                f"{owner}: features={self.spec!r}: K = {self.grid} does not divide the encoder's {grid} x {grid} "
                f"patch grid, so the cells would be unequal; use one of {_divisors(grid)}"
            )

    def extract(self, output: Any) -> Any:
        """An ``EncoderOutput`` (``cls`` (B, D), ``patches`` (B, N, D), raster order) -> float (B, :meth:`dim`)."""
        import torch
        import torch.nn.functional as F

        if self.name == "cls":
            return output.cls
        patches = output.patches
        count = int(patches.shape[1])
        side = round(count**0.5)
        if count == 0 or side * side != count:
            raise ValueError(
                f"features={self.spec!r} needs a square grid of patch tokens, but the encoder returned {count}; "
                "use features='cls'"
            )
        if self.name == "mean":
            return patches.mean(dim=1)
        if self.name == "cls+mean":
            return torch.cat([output.cls, patches.mean(dim=1)], dim=1)
        if side % self.grid:
            raise ValueError(f"features={self.spec!r}: K = {self.grid} does not divide the {side} x {side} patch grid")
        batch, _, width = patches.shape
        grid = patches.transpose(1, 2).reshape(batch, width, side, side)
        cell = side // self.grid
        return F.avg_pool2d(grid, kernel_size=cell, stride=cell).flatten(1)


def _divisors(value: int) -> list[int]:
    return [k for k in range(1, value + 1) if value % k == 0]


@dataclass(frozen=True)
class FeatureLayout:
    """How a policy input is arranged, for a neck that reshapes it: ``views`` frame features oldest first (the
    history, each step's cameras in order), each of shape ``FeatureKind.parse(kind).shape(dim)``, then
    ``proprio_dim`` proprioceptive values.

    Attributes:
        kind: the feature kind's spec (``"cls"``, ``"tokens:4x4"``, ...).
        dim: D, the encoder's token width.
        views: frame features per input (``frame_stack`` x cameras, or ``frame_stack`` with camera mean fusion).
        proprio_dim: P (0: none).
    """

    kind: str
    dim: int
    views: int
    proprio_dim: int = 0

    @property
    def view_shape(self) -> tuple[int, ...]:
        return FeatureKind.parse(self.kind).shape(self.dim)

    @property
    def features_dim(self) -> int:
        """The width of the feature part, ``views`` x one view's size."""
        return self.views * FeatureKind.parse(self.kind).dim(self.dim)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "dim": self.dim, "views": self.views, "proprio_dim": self.proprio_dim}
