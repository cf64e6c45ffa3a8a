"""The decoders of the post-training objectives, spark-gym's own modules (not a backend's).

* :class:`SparkDecoder`: SPARK's d_phi, a small pre-norm ViT over [CLS, hints, mask tokens] that predicts masked
  target tokens (MAE's decoder layout: project the encoder width D down to the decoder width, add fixed 2-D sin-cos
  position embeddings, run ``depth`` blocks, project to the output width). With ``out_dim = 3 p^2`` it is MAE's
  pixel decoder.
* :class:`CrossDecoder`: SiamMAE's decoder: the future frame's [CLS, visible tokens, mask tokens] attend to each
  other and, in every block, to all tokens of the past frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
import torch.utils.checkpoint
from torch import nn

if TYPE_CHECKING:
    from .config import SparkLossConfig


def sincos_pos_embed_2d(width: int, grid_size: int) -> torch.Tensor:
    """Fixed 2-D sin-cos position embeddings over a ``grid_size`` x ``grid_size`` raster (MAE's recipe).

    Args:
        width: embedding width; a multiple of 4 (half of it encodes rows, half columns, each as sin and cos).
        grid_size: patches per side.

    Returns:
        float32 (grid_size**2, width), row ``i * grid_size + j`` for the patch in row ``i``, column ``j``.
    """
    if width % 4:
        raise ValueError(f"sin-cos position embeddings need a width divisible by 4, got {width}")
    omega = 1.0 / 10000 ** (np.arange(width // 4, dtype=np.float64) / (width / 4.0))
    rows, cols = np.meshgrid(
        np.arange(grid_size, dtype=np.float64), np.arange(grid_size, dtype=np.float64), indexing="ij"
    )

    def encode(pos: np.ndarray) -> np.ndarray:
        angles = np.outer(pos.reshape(-1), omega)
        return np.concatenate([np.sin(angles), np.cos(angles)], axis=1)

    table = np.concatenate([encode(rows), encode(cols)], axis=1)
    return torch.from_numpy(table).float()


def _split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """(B, T, W) -> (B, heads, T, W / heads)."""
    batch, length, width = x.shape
    return x.view(batch, length, heads, width // heads).transpose(1, 2)


def _merge_heads(x: torch.Tensor) -> torch.Tensor:
    """(B, heads, T, W / heads) -> (B, T, W)."""
    batch, heads, length, part = x.shape
    return x.transpose(1, 2).reshape(batch, length, heads * part)


class DecoderBlock(nn.Module):
    """Pre-norm transformer block: x + attn(LN(x)), then x + MLP(LN(x)); bidirectional attention, no dropout.

    Args:
        width: token width W.
        heads: attention heads; must divide ``width``.
        mlp_ratio: hidden width of the MLP as a multiple of ``width``.
    """

    def __init__(self, width: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.heads = heads
        hidden = int(width * mlp_ratio)
        self.norm1 = nn.LayerNorm(width, eps=1e-6)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width, eps=1e-6)
        self.fc1 = nn.Linear(width, hidden)
        self.fc2 = nn.Linear(hidden, width)

    def attend(self, x: torch.Tensor) -> torch.Tensor:
        """x + self-attention(LN(x)), float (B, T, W)."""
        q, k, v = (_split_heads(part, self.heads) for part in self.qkv(self.norm1(x)).chunk(3, dim=-1))
        return x + self.proj(_merge_heads(F.scaled_dot_product_attention(q, k, v)))

    def mlp(self, x: torch.Tensor) -> torch.Tensor:
        """x + MLP(LN(x)), float (B, T, W)."""
        return x + self.fc2(F.gelu(self.fc1(self.norm2(x))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """float (B, T, W) -> float (B, T, W)."""
        return self.mlp(self.attend(x))


class CrossDecoderBlock(DecoderBlock):
    """Self-attention, then cross-attention to a context, then the MLP; each pre-norm and residual (SiamMAE).

    Args:
        width, heads, mlp_ratio: as :class:`DecoderBlock`.
    """

    def __init__(self, width: int, heads: int, mlp_ratio: float) -> None:
        super().__init__(width, heads, mlp_ratio)
        self.norm_cross = nn.LayerNorm(width, eps=1e-6)
        self.norm_context = nn.LayerNorm(width, eps=1e-6)
        self.q_cross = nn.Linear(width, width)
        self.kv_cross = nn.Linear(width, 2 * width)
        self.proj_cross = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """x float (B, T, W), context float (B, C, W) -> float (B, T, W)."""
        if context is None:
            raise ValueError("CrossDecoderBlock needs the context tokens (B, C, W) to attend to")
        x = self.attend(x)
        q = _split_heads(self.q_cross(self.norm_cross(x)), self.heads)
        k, v = (_split_heads(part, self.heads) for part in self.kv_cross(self.norm_context(context)).chunk(2, dim=-1))
        x = x + self.proj_cross(_merge_heads(F.scaled_dot_product_attention(q, k, v)))
        return self.mlp(x)


def run_blocks(
    blocks: nn.ModuleList, x: torch.Tensor, checkpointing: bool, context: torch.Tensor | None = None
) -> torch.Tensor:
    """Apply ``blocks`` in turn; with ``checkpointing`` (and gradients on) each block's activations are recomputed
    in the backward pass, trading about one more forward for the memory of all but one block."""
    for block in blocks:
        args = (x,) if context is None else (x, context)
        if checkpointing and torch.is_grad_enabled():
            x = torch.utils.checkpoint.checkpoint(block, *args, use_reentrant=False)
        else:
            x = block(*args)
    return x


def init_weights(module: nn.Module) -> None:
    """MAE's initialisation: xavier-uniform linears, zero biases, unit norms."""
    for child in module.modules():
        if isinstance(child, nn.Linear):
            nn.init.xavier_uniform_(child.weight)
            nn.init.zeros_(child.bias)
        elif isinstance(child, nn.LayerNorm):
            nn.init.ones_(child.weight)
            nn.init.zeros_(child.bias)


class SparkDecoder(nn.Module):
    """d_phi: predicts the frozen encoder's tokens at masked target patches from the CLS feature and a few hints.

    The token sequence is ``[CLS, hints at their positions, mask tokens at their positions]``. Attention is
    permutation-equivariant and every token carries its own position embedding, so the hints and mask tokens need
    not be put back into raster order (as MAE does); predictions are read straight from the mask-token slots.

    Args:
        embed_dim: encoder width D (of ``cls``, ``hints`` and the predictions).
        num_patches: N, patches per frame (``grid_size ** 2``).
        grid_size: patches per side.
        cfg: the loss config; uses ``decoder_width``, ``decoder_depth``, ``decoder_heads``, ``decoder_mlp_ratio``.
        out_dim: width of each prediction; default D (token targets). MAE's pixel targets use ``3 * patch_size**2``.

    Attributes:
        checkpointing: recompute each block's activations in the backward pass instead of storing them.
    """

    block_type: type[DecoderBlock] = DecoderBlock

    def __init__(
        self, embed_dim: int, num_patches: int, grid_size: int, cfg: SparkLossConfig, *, out_dim: int | None = None
    ) -> None:
        super().__init__()
        if grid_size * grid_size != num_patches:
            raise ValueError(f"num_patches={num_patches} is not grid_size**2 = {grid_size**2}; the grid must be square")
        width = cfg.decoder_width
        self.embed_dim = embed_dim
        self.out_dim = embed_dim if out_dim is None else int(out_dim)
        self.checkpointing = False
        self.num_patches = num_patches
        self.grid_size = grid_size
        self.width = width
        self.depth = cfg.decoder_depth
        self.mlp_hidden = int(width * cfg.decoder_mlp_ratio)
        self.embed = nn.Linear(embed_dim, width)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, width))
        # The CLS slot has no grid position, so it gets a learned embedding instead of a sin-cos one.
        self.cls_pos = nn.Parameter(torch.zeros(1, 1, width))
        # Fixed, so not saved: rebuilt from (width, grid_size) and moved with the module.
        self.register_buffer("pos_embed", sincos_pos_embed_2d(width, grid_size), persistent=False)
        self.blocks = nn.ModuleList(
            self.block_type(width, cfg.decoder_heads, cfg.decoder_mlp_ratio) for _ in range(cfg.decoder_depth)
        )
        self.norm = nn.LayerNorm(width, eps=1e-6)
        self.head = nn.Linear(width, self.out_dim)
        self._init_weights()

    def _init_weights(self) -> None:
        init_weights(self)
        # Small normal learned tokens, as MAE.
        nn.init.normal_(self.mask_token, std=0.02)
        nn.init.normal_(self.cls_pos, std=0.02)

    def forward(
        self,
        cls: torch.Tensor,
        hints: torch.Tensor,
        visible_idx: torch.Tensor,
        masked_idx: torch.Tensor,
    ) -> torch.Tensor:
        """Predict the target tokens at ``masked_idx``.

        Args:
            cls: float (B, D), the compact feature of the reference frame.
            hints: float (B, K, D), the adapted encoder's tokens at the visible target patches, in ``visible_idx``
                order.
            visible_idx: int64 (B, K), raster indices of the visible patches.
            masked_idx: int64 (B, M), raster indices of the masked patches.

        Returns:
            float (B, M, out_dim) predictions, in ``masked_idx`` order.
        """
        x, count = self._tokens(cls, hints, visible_idx, masked_idx)
        return self._read(run_blocks(self.blocks, x, self.checkpointing), count)

    def _tokens(
        self, cls: torch.Tensor, hints: torch.Tensor, visible_idx: torch.Tensor, masked_idx: torch.Tensor
    ) -> tuple[torch.Tensor, int]:
        """Validate the inputs; build [CLS, hints, mask tokens] (B, 1 + K + M, W) and return it with M."""
        batch = cls.shape[0]
        if cls.ndim != 2 or cls.shape[1] != self.embed_dim:
            raise ValueError(f"cls must be (B, {self.embed_dim}), got shape {tuple(cls.shape)}")
        if hints.ndim != 3 or hints.shape[0] != batch or hints.shape[2] != self.embed_dim:
            raise ValueError(f"hints must be (B={batch}, K, {self.embed_dim}), got shape {tuple(hints.shape)}")
        if visible_idx.shape != hints.shape[:2]:
            raise ValueError(
                f"visible_idx {tuple(visible_idx.shape)} must match hints' (B, K) {tuple(hints.shape[:2])}"
            )
        if masked_idx.ndim != 2 or masked_idx.shape[0] != batch:
            raise ValueError(f"masked_idx must be (B={batch}, M), got shape {tuple(masked_idx.shape)}")
        count = masked_idx.shape[1]
        # One projection for CLS and hints (as MAE's decoder_embed); the CLS slot's own embedding tells them apart.
        projected = self.embed(torch.cat([cls.unsqueeze(1), hints], dim=1))
        cls_tok = projected[:, :1] + self.cls_pos
        hint_tok = projected[:, 1:] + self.pos_embed[visible_idx]
        mask_tok = self.mask_token.expand(batch, count, -1) + self.pos_embed[masked_idx]
        return torch.cat([cls_tok, hint_tok, mask_tok], dim=1), count

    def _read(self, x: torch.Tensor, count: int) -> torch.Tensor:
        # Only the mask slots are read, so only they pass the final norm and the output projection.
        return self.head(self.norm(x[:, x.shape[1] - count :]))

    def flops(self, num_visible: int) -> int:
        """Forward FLOPs (2 x multiply-accumulates) for one sample with ``num_visible`` hints.

        Per block over T = 1 + N tokens of width W with MLP hidden F: qkv 3TW^2, scores T^2W, attention-times-values
        T^2W, output projection TW^2, MLP 2TWF. Plus the input projection (1 + K) D W and the output projection
        M W D. Norms, softmax, GELU and additions are linear in T W and left out (a few percent at most).
        """
        tokens, width = 1 + self.num_patches, self.width
        per_block = tokens * (4 * width * width + 2 * width * self.mlp_hidden) + 2 * tokens * tokens * width
        masked = self.num_patches - num_visible
        macs = self.depth * per_block + (1 + num_visible) * self.embed_dim * width + masked * width * self.out_dim
        return 2 * macs


class CrossDecoder(SparkDecoder):
    """SiamMAE's decoder: [CLS, visible, mask tokens] of the future frame attend to each other and, in every block,
    to all tokens of the past frame (projected to the decoder width, with the same position embeddings).

    Args:
        embed_dim, num_patches, grid_size, cfg, out_dim: as :class:`SparkDecoder`.
    """

    block_type = CrossDecoderBlock

    def __init__(
        self, embed_dim: int, num_patches: int, grid_size: int, cfg: SparkLossConfig, *, out_dim: int | None = None
    ) -> None:
        super().__init__(embed_dim, num_patches, grid_size, cfg, out_dim=out_dim)
        self.context_embed = nn.Linear(embed_dim, self.width)
        init_weights(self.context_embed)

    def forward(  # type: ignore[override]
        self,
        cls: torch.Tensor,
        hints: torch.Tensor,
        visible_idx: torch.Tensor,
        masked_idx: torch.Tensor,
        context_cls: torch.Tensor,
        context_patches: torch.Tensor,
    ) -> torch.Tensor:
        """Predict the future frame at ``masked_idx``.

        Args:
            cls, hints, visible_idx, masked_idx: the future frame, as :meth:`SparkDecoder.forward`.
            context_cls: float (B, D), the past frame's compact feature.
            context_patches: float (B, N, D), all patch tokens of the past frame, in raster order.

        Returns:
            float (B, M, out_dim) predictions, in ``masked_idx`` order.
        """
        if context_patches.shape[1:] != (self.num_patches, self.embed_dim):
            raise ValueError(
                f"context_patches must be (B, {self.num_patches}, {self.embed_dim}), got {tuple(context_patches.shape)}"
            )
        x, count = self._tokens(cls, hints, visible_idx, masked_idx)
        projected = self.context_embed(torch.cat([context_cls.unsqueeze(1), context_patches], dim=1))
        context = torch.cat([projected[:, :1] + self.cls_pos, projected[:, 1:] + self.pos_embed], dim=1)
        return self._read(run_blocks(self.blocks, x, self.checkpointing, context), count)

    def flops(self, num_visible: int) -> int:
        """:meth:`SparkDecoder.flops` plus, per block, cross-attention of T = 1 + N queries over C = 1 + N context
        tokens (q and output projections 2TW^2, k and v 2CW^2, scores and values 2TCW) and the context projection."""
        tokens, width = 1 + self.num_patches, self.width
        cross = 4 * tokens * width * width + 2 * tokens * tokens * width
        return super().flops(num_visible) + 2 * (self.depth * cross + tokens * self.embed_dim * width)
