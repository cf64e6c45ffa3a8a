"""The SPARK objective (paper section 3.2): the adapted encoder, its frozen copy, the decoder and the two losses.

Given a reference frame x_t and a target frame x_{t+k}:

* the frozen copy f_theta0 encodes both frames: v_t, v_{t+k} (B, N, D), without gradients;
* the adapted encoder f_theta encodes x_t: patch tokens u_t (B, N, D) and the compact feature u_t^[CLS] (B, D);
* f_theta encodes only K = floor(r N) visible patches of x_{t+k}: the hints (B, K, D);
* the decoder d_phi predicts the M = N - K masked target tokens from [CLS, hints, mask tokens];
* L_DA = mean over batch and masked patches of d(pred, v_{t+k}); L_R = mean over batch and all patches of
  d'(u_t, v_t); L = L_DA + alpha L_R.

The paper writes L_DA and L_R as sums over patches; we take means, so alpha, the learning rate and the loss scale do
not depend on N (the resolution or patch size) or on the visible ratio.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from spark_gym.encoders import SparkEncoder

from .decoder import SparkDecoder
from .objective import PostTrainingObjective, last_blocks

__all__ = ["DISTANCES", "SparkDecoder", "SparkLossConfig", "SparkModel", "SparkOutput", "patch_distance"]

DISTANCES = ("mse", "cosine", "smooth_l1")
FROZEN_DTYPES = ("float32", "bfloat16")


@dataclass
class SparkLossConfig:
    """Hyper-parameters of the SPARK objective and its decoder.

    Attributes:
        visible_ratio: r in (0, 1), the share of target patches given to the decoder as hints (the paper masks 90%).
        alpha: weight of the retention loss L_R, >= 0. The paper only asks alpha > 0; 1.0 weighs the two per-patch
            means equally, which with ``normalize_targets`` puts both on the same unit-variance scale.
        distance_da: d, the per-patch distance of L_DA, one of ``DISTANCES``.
        distance_r: d', the per-patch distance of L_R, one of ``DISTANCES``.
        normalize_targets: layer-norm (no affine, eps 1e-6) each frozen token over D before the distance, as MAE's
            ``norm_pix_loss``: targets become scale-free, so the loss scale does not depend on the backbone (CLIP and
            DINOv2 tokens have a few very large channels). For L_R both sides are normalised the same way, so L_R is
            exactly 0 where f_theta equals f_theta0.
        decoder_width: width of the decoder's tokens (MAE's default 512); divisible by ``decoder_heads`` and by 4.
        decoder_depth: decoder blocks (the paper: eight ViT blocks).
        decoder_heads: attention heads per decoder block.
        decoder_mlp_ratio: decoder MLP hidden width as a multiple of ``decoder_width``.
        trainable: ``"all"`` trains every encoder parameter the contract uses; ``"last:<n>"`` trains only the last n
            blocks and the modules after them (final norm, SigLIP's pooling head); embeddings stay frozen.
        frozen_dtype: ``"float32"``, or ``"bfloat16"`` to run f_theta0 under bf16 autocast (its outputs are cast
            back to float32).
        mask_ratio: the masked share of the frame for the Table 6 baselines (``objective="mae"``: of x_t,
            ``"siammae"``: of x_{t+k}); ``None`` takes each method's own default, MAE 0.75 and SiamMAE 0.95. SPARK
            uses ``visible_ratio`` instead. The baselines reconstruct the encoder's normalised input pixels, per
            patch layer-normed when ``normalize_targets`` (MAE's ``norm_pix_loss``), with ``distance_da``.
    """

    visible_ratio: float = 0.1
    alpha: float = 1.0
    distance_da: str = "mse"
    distance_r: str = "mse"
    normalize_targets: bool = True
    decoder_width: int = 512
    decoder_depth: int = 8
    decoder_heads: int = 16
    decoder_mlp_ratio: float = 4.0
    trainable: str = "all"
    frozen_dtype: str = "float32"
    mask_ratio: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.visible_ratio < 1.0:
            raise ValueError(
                f"visible_ratio={self.visible_ratio!r} must lie strictly between 0 and 1 (the paper uses 0.1: 90% of "
                "the target patches masked)"
            )
        if not self.alpha >= 0.0:
            raise ValueError(f"alpha={self.alpha!r} must be >= 0 (the weight of the retention loss L_R; default 1.0)")
        for name in ("distance_da", "distance_r"):
            value = getattr(self, name)
            if value not in DISTANCES:
                raise ValueError(f"{name}={value!r} is not a distance; use one of {', '.join(map(repr, DISTANCES))}")
        if self.decoder_depth < 1:
            raise ValueError(f"decoder_depth={self.decoder_depth!r} must be >= 1 (the paper uses 8 blocks)")
        if self.decoder_heads < 1 or self.decoder_width < 1:
            raise ValueError(
                f"decoder_width={self.decoder_width!r} and decoder_heads={self.decoder_heads!r} must both be >= 1"
            )
        if self.decoder_width % self.decoder_heads:
            raise ValueError(
                f"decoder_width={self.decoder_width} is not divisible by decoder_heads={self.decoder_heads}; pick a "
                f"width that is a multiple of the heads (e.g. {self.decoder_heads * 32})"
            )
        if self.decoder_width % 4:
            raise ValueError(
                f"decoder_width={self.decoder_width} must be a multiple of 4 (the 2-D sin-cos position embeddings "
                "split it into row/column sin/cos quarters)"
            )
        if not self.decoder_mlp_ratio > 0:
            raise ValueError(f"decoder_mlp_ratio={self.decoder_mlp_ratio!r} must be > 0 (default 4.0)")
        self.last_blocks()  # validates the trainable string
        if self.mask_ratio is not None and not 0.0 < self.mask_ratio < 1.0:
            raise ValueError(
                f"mask_ratio={self.mask_ratio!r} must lie strictly between 0 and 1, or be None for the method's own "
                "default (MAE 0.75, SiamMAE 0.95)"
            )
        if self.frozen_dtype not in FROZEN_DTYPES:
            raise ValueError(
                f"frozen_dtype={self.frozen_dtype!r} is not supported; use one of {', '.join(map(repr, FROZEN_DTYPES))}"
            )

    def last_blocks(self) -> int | None:
        """``None`` for ``trainable="all"``, else the n of ``"last:<n>"``; ``ValueError`` for anything else."""
        return last_blocks(self.trainable)

    def num_visible(self, num_patches: int) -> int:
        """K = floor(r N), with a 1e-9 guard so that e.g. 0.29 * 100 gives 29, not 28."""
        return math.floor(self.visible_ratio * num_patches + 1e-9)


@dataclass
class SparkOutput:
    """What :meth:`SparkModel.forward` returns.

    Attributes:
        loss: float32 scalar, ``loss_da + alpha * loss_r`` (the one to back-propagate).
        loss_da: float32 scalar, L_DA (mean over batch and masked patches).
        loss_r: float32 scalar, L_R (mean over batch and all patches).
        visible_idx: int64 (B, K), the hint patches of x_{t+k}.
        masked_idx: int64 (B, M), the predicted patches of x_{t+k}.
        pred: float (B, M, D), the decoder's predictions in ``masked_idx`` order.
        target: float32 (B, M, D), the frozen targets ``pred`` was compared with (normalised if configured).
        cls: float (B, D), the adapted encoder's compact feature of x_t.
    """

    loss: torch.Tensor
    loss_da: torch.Tensor
    loss_r: torch.Tensor
    visible_idx: torch.Tensor
    masked_idx: torch.Tensor
    pred: torch.Tensor
    target: torch.Tensor
    cls: torch.Tensor

    @property
    def terms(self) -> dict[str, torch.Tensor]:
        """The loss terms the trainer logs beside ``loss``."""
        return {"loss_da": self.loss_da, "loss_r": self.loss_r}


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


def _gather(tokens: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """tokens (B, N, D), index int64 (B, K) -> (B, K, D)."""
    return torch.gather(tokens, 1, index.unsqueeze(-1).expand(-1, -1, tokens.shape[-1]))


def _normalize(tokens: torch.Tensor) -> torch.Tensor:
    return F.layer_norm(tokens.float(), (tokens.shape[-1],), eps=1e-6)


class SparkModel(PostTrainingObjective):
    """f_theta, f_theta0 and d_phi together, returning the SPARK loss for a batch of frame pairs.

    Args:
        encoder: the encoder to adapt (f_theta); used in place, its ``requires_grad`` flags are set per
            ``cfg.trainable``. f_theta0 is a deep copy made here, before any training.
        cfg: the objective's hyper-parameters (defaults: ``SparkLossConfig()``).

    Attributes:
        encoder: f_theta.
        frozen: f_theta0, always in eval mode, every parameter ``requires_grad=False``; never give it to an optimizer.
        decoder: d_phi.
        num_visible: K, hints per target frame.

    Example:
        >>> model = SparkModel(load_encoder("vit-micro-random"), SparkLossConfig(decoder_width=64, decoder_heads=4))
        >>> opt = torch.optim.AdamW(model.trainable_parameters(), lr=1e-4)
        >>> out = model(x_t, x_tk)          # float (B, 3, H, W) in [0, 1]
        >>> out.loss.backward(); opt.step()
    """

    name = "spark"

    def __init__(self, encoder: SparkEncoder, cfg: SparkLossConfig | None = None) -> None:
        cfg = SparkLossConfig() if cfg is None else cfg
        visible = cfg.num_visible(encoder.num_patches)
        what = f"visible_ratio={cfg.visible_ratio} gives K = floor({cfg.visible_ratio} * {encoder.num_patches})"
        super().__init__(encoder, cfg, visible, what)
        self.frozen = copy.deepcopy(encoder)
        self.frozen.requires_grad_(False)
        self.frozen.eval()
        self.decoder = SparkDecoder(encoder.embed_dim, encoder.num_patches, encoder.grid_size, cfg).to(encoder.device)
        self.train()

    def train(self, mode: bool = True) -> SparkModel:
        """Set train/eval mode on f_theta and d_phi; f_theta0 stays in eval mode (it is a fixed target)."""
        super().train(mode)
        self.frozen.eval()
        return self

    # -- the objective ---------------------------------------------------------------------------
    def forward(
        self,
        x_t: torch.Tensor,
        x_tk: torch.Tensor,
        generator: torch.Generator | None = None,
        *,
        masks: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> SparkOutput:
        """The SPARK loss for a batch of (reference, target) frame pairs.

        Args:
            x_t: reference frames, float (B, 3, H, W) in [0, 1] (or uint8 (B, H, W, 3)); the encoder resizes and
                normalises them.
            x_tk: target frames x_{t+k}, same form and batch size.
            generator: optional generator for :meth:`sample_masks`.
            masks: optional ``(visible_idx (B, K), masked_idx (B, M))`` to use instead of sampling (evaluation,
                tests); K must equal ``self.num_visible``.

        Returns:
            :class:`SparkOutput`.
        """
        batch = x_t.shape[0]
        if x_tk.shape[0] != batch:
            raise ValueError(f"x_t and x_tk must hold the same number of frames, got {batch} and {x_tk.shape[0]}")
        visible_idx, masked_idx = self._check_masks(batch, masks, generator)
        with torch.no_grad():
            v_t = self.frozen(x_t, dtype=self.cfg.frozen_dtype).patches.float()
            v_tk = self.frozen(x_tk, dtype=self.cfg.frozen_dtype).patches.float()
        out_t = self.encoder(x_t)
        hints = self.encoder.forward_tokens(self.encoder.embed(x_tk), keep=visible_idx).patches
        pred = self.decoder(out_t.cls, hints, visible_idx, masked_idx)

        target = _gather(v_tk, masked_idx)
        u_t = out_t.patches
        if self.cfg.normalize_targets:
            target, u_t, v_t = _normalize(target), _normalize(u_t), _normalize(v_t)
        loss_da = patch_distance(pred, target, self.cfg.distance_da).mean()
        loss_r = patch_distance(u_t, v_t, self.cfg.distance_r).mean()
        loss = loss_da + self.cfg.alpha * loss_r
        return SparkOutput(loss, loss_da, loss_r, visible_idx, masked_idx, pred, target, out_t.cls)

    def flops_per_sample(self) -> int:
        """Analytic forward FLOPs (2 x multiply-accumulates) of one training sample.

        Sum of: f_theta0 on x_t and on x_{t+k} (N patches each), f_theta on x_t (N patches), f_theta on the K hint
        patches, and the decoder on 1 + N tokens (:meth:`SparkDecoder.flops`). An encoder pass over P patches counts
        the patch embedding N * 3 p^2 D (always over all N), and per block over T = P + 1 tokens (P for CLS-free
        SigLIP) of width D with MLP hidden F: 4TD^2 (q, k, v, output projections) + 2T^2 D (scores and
        attention-times-values) + 2TDF (MLP; 3TDF for SwiGLU); SigLIP's pooling head adds its one-query attention and
        MLP. Norms, softmax, activations and the loss are left out. A training step: :meth:`train_flops_per_sample`.
        """
        return self._frozen_flops() + self._learned_flops()

    def train_flops_per_sample(self) -> int:
        """FLOPs of one sample's training step: f_theta0 forward only, f_theta and d_phi forward and backward
        (backward ~ 2 x forward)."""
        return self._frozen_flops() + 3 * self._learned_flops()

    def _frozen_flops(self) -> int:
        return 2 * 2 * _encoder_macs(self.frozen, self.encoder.num_patches)

    def _learned_flops(self) -> int:
        adapted = _encoder_macs(self.encoder, self.encoder.num_patches) + _encoder_macs(self.encoder, self.num_visible)
        return 2 * adapted + self.decoder.flops(self.num_visible)


def _encoder_macs(encoder: SparkEncoder, kept: int) -> int:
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
