"""Necks: the small trained layers between token-grid features and a policy's MLP (BC) or SB3's networks.

A policy input holding ``tokens:KxK`` features is ``views`` frame features of shape (D, K, K) side by side (the
history and the cameras, see :class:`spark_gym.wrappers.FeatureLayout`), then the proprio. A neck reads each view's
grid with shared weights and returns one flat vector per input, the proprio appended unchanged.

- ``conv``: CortexBench's compression layer (eai-vc ``vc_models/models/compression_layer.py``: a 3 x 3 conv from D
  to ``round(flat_size / K^2)`` channels without bias, a norm, ReLU, flatten), the shape Theia's CortexBench heads
  use on its spatial tokens. eai-vc normalises with ``GroupNorm(1, C)``; ``norm="batch"`` (our default) uses
  BatchNorm2d, whose running statistics freeze at evaluation like the BC policy's input BatchNorm.
- ``attention``: one learned query attends over each view's K^2 tokens (multi-head attention, then LayerNorm):
  D values per view, whatever K is.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import lazy_loader

if TYPE_CHECKING:
    from .layers import TokenAttentionPool, TokenConvNeck, build_neck

# The modules load torch on first use (PEP 562): protocols and configs name a neck without it.
__getattr__, __dir__, _ = lazy_loader.attach(
    __name__, submod_attrs={"layers": ["TokenAttentionPool", "TokenConvNeck", "build_neck"]}
)

__all__ = ["NECKS", "TokenAttentionPool", "TokenConvNeck", "build_neck", "check_neck", "resolve_neck"]

NECKS = ("none", "conv", "attention")


def check_neck(neck: Any, owner: str) -> str:
    """``neck`` if it is one of :data:`NECKS` or ``"auto"``; ``ValueError`` naming the options otherwise."""
    if neck not in (*NECKS, "auto"):
        raise ValueError(
            f"{owner}: neck={neck!r} is unknown; use 'auto' (conv for token features, none otherwise), 'none', "
            "'conv' (CortexBench's compression layer) or 'attention' (a learned query per view)"
        )
    return str(neck)


def resolve_neck(neck: str, kind: str, owner: str) -> str:
    """The neck a policy on ``kind`` features gets: ``auto`` is ``conv`` for tokens, ``none`` otherwise; a conv or
    attention neck on non-token features is an error."""
    check_neck(neck, owner)
    tokens = kind.startswith("tokens:")
    if neck == "auto":
        return "conv" if tokens else "none"
    if neck != "none" and not tokens:
        raise ValueError(
            f"{owner}: neck={neck!r} reads a token grid, but the features are {kind!r}; use features='tokens:KxK' "
            "or neck='none'"
        )
    return neck
