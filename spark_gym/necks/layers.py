"""The neck modules (torch): :class:`TokenConvNeck`, :class:`TokenAttentionPool`, :func:`build_neck`."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

DEFAULT_FLAT_SIZE = 2048  # eai-vc's after_compression_flat_size
NORMS = ("batch", "group")


class _TokenNeck(nn.Module):
    """Splits a policy input into ``views`` (D, K, K) grids and the proprio; subclasses encode one grid."""

    def __init__(self, views: int, dim: int, grid: int, proprio_dim: int) -> None:
        super().__init__()
        for name, value in (("views", views), ("dim", dim), ("grid", grid)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{type(self).__name__}: {name}={value!r} must be an int >= 1")
        if isinstance(proprio_dim, bool) or not isinstance(proprio_dim, int) or proprio_dim < 0:
            raise ValueError(f"{type(self).__name__}: proprio_dim={proprio_dim!r} must be an int >= 0")
        self.views, self.dim, self.grid, self.proprio_dim = views, dim, grid, proprio_dim
        self.input_dim = views * dim * grid * grid + proprio_dim

    def encode_views(self, grids: torch.Tensor) -> torch.Tensor:
        """(B * views, D, K, K) -> (B * views, width)."""
        raise NotImplementedError

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """float (B, views * D * K * K + P) -> float (B, ``output_dim``)."""
        if x.ndim != 2 or x.shape[1] != self.input_dim:
            raise ValueError(
                f"{type(self).__name__} expects inputs (B, {self.input_dim}) ({self.views} views of "
                f"({self.dim}, {self.grid}, {self.grid}) + {self.proprio_dim} proprio), got {tuple(x.shape)}"
            )
        batch = x.shape[0]
        tokens = x[:, : self.input_dim - self.proprio_dim]
        grids = tokens.reshape(batch * self.views, self.dim, self.grid, self.grid)
        encoded = self.encode_views(grids).reshape(batch, -1)
        if not self.proprio_dim:
            return encoded
        return torch.cat([encoded, x[:, self.input_dim - self.proprio_dim :]], dim=1)


class TokenConvNeck(_TokenNeck):
    """CortexBench's compression layer per view: Conv2d(D, C, 3, padding=1, bias=False) -> norm -> ReLU -> flatten.

    Args:
        views, dim, grid, proprio_dim: the input's layout (``FeatureLayout.views``, D, K, P).
        flat_size: C x K x K per view; C = ``round(flat_size / K^2)`` (eai-vc: 2048).
        norm: ``"batch"`` (BatchNorm2d) or ``"group"`` (eai-vc's GroupNorm(1, C)).

    Example:
        >>> neck = TokenConvNeck(views=3, dim=64, grid=2, proprio_dim=4, flat_size=128)
        >>> neck.eval()(torch.zeros(5, 3 * 64 * 4 + 4)).shape, neck.output_dim
        (torch.Size([5, 388]), 388)
    """

    def __init__(
        self, views: int, dim: int, grid: int, proprio_dim: int = 0, *, flat_size: int = DEFAULT_FLAT_SIZE,
        norm: str = "batch",
    ) -> None:  # fmt: skip
        super().__init__(views, dim, grid, proprio_dim)
        if isinstance(flat_size, bool) or not isinstance(flat_size, int) or flat_size < 1:
            raise ValueError(f"TokenConvNeck: flat_size={flat_size!r} must be an int >= 1 (eai-vc: 2048)")
        if norm not in NORMS:
            raise ValueError(f"TokenConvNeck: norm={norm!r} is unknown; use 'batch' or 'group' (eai-vc's)")
        channels = max(1, round(flat_size / grid**2))
        self.channels = channels
        self.layers = nn.Sequential(
            nn.Conv2d(dim, channels, kernel_size=3, padding=1, bias=False),
            nn.BatchNorm2d(channels) if norm == "batch" else nn.GroupNorm(1, channels),
            nn.ReLU(),
            nn.Flatten(),
        )
        self.output_dim = views * channels * grid * grid + proprio_dim

    def encode_views(self, grids: torch.Tensor) -> torch.Tensor:
        return self.layers(grids)


class TokenAttentionPool(_TokenNeck):
    """A learned query attends over each view's K^2 tokens: D values per view (then LayerNorm).

    Args:
        views, dim, grid, proprio_dim: the input's layout.
        heads: attention heads (must divide D); default 4 when it does, else 1.

    Example:
        >>> pool = TokenAttentionPool(views=2, dim=64, grid=4)
        >>> pool(torch.zeros(3, 2 * 64 * 16)).shape
        torch.Size([3, 128])
    """

    def __init__(self, views: int, dim: int, grid: int, proprio_dim: int = 0, *, heads: int | None = None) -> None:
        super().__init__(views, dim, grid, proprio_dim)
        heads = (4 if dim % 4 == 0 else 1) if heads is None else heads
        if isinstance(heads, bool) or not isinstance(heads, int) or heads < 1 or dim % heads:
            raise ValueError(f"TokenAttentionPool: heads={heads!r} must be an int >= 1 that divides D = {dim}")
        self.query = nn.Parameter(torch.randn(1, 1, dim) * dim**-0.5)
        self.attention = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm = nn.LayerNorm(dim)
        self.output_dim = views * dim + proprio_dim

    def encode_views(self, grids: torch.Tensor) -> torch.Tensor:
        tokens = grids.flatten(2).transpose(1, 2)  # (B * views, K^2, D)
        pooled, _ = self.attention(self.query.expand(len(tokens), -1, -1), tokens, tokens, need_weights=False)
        return self.norm(pooled[:, 0])


def build_neck(neck: str, layout: dict[str, Any], **options: Any) -> nn.Module | None:
    """The neck module for a :class:`~spark_gym.wrappers.FeatureLayout` (as ``to_dict()``); ``None`` for ``none``.

    Args:
        neck: ``"none"``, ``"conv"`` or ``"attention"`` (resolved: see :func:`resolve_neck`).
        layout: ``{"kind": "tokens:KxK", "dim": D, "views": V, "proprio_dim": P}``.
        options: ``flat_size`` / ``norm`` (conv) or ``heads`` (attention).
    """
    if neck == "none":
        return None
    kind = str(layout["kind"])
    if not kind.startswith("tokens:"):
        raise ValueError(f"neck={neck!r} reads a token grid, but the features are {kind!r}")
    grid = int(kind.split(":", 1)[1].split("x", 1)[0])
    args = (int(layout["views"]), int(layout["dim"]), grid, int(layout.get("proprio_dim", 0)))
    if neck == "conv":
        return TokenConvNeck(*args, **options)
    if neck == "attention":
        return TokenAttentionPool(*args, **options)
    raise ValueError(f"neck={neck!r} is unknown; use 'conv' or 'attention'")
