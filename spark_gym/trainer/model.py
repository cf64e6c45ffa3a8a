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

Its hyper-parameters are :class:`SparkLossConfig`, a plain, torch-free config kept in
:mod:`spark_gym.trainer.objective_config`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from spark_gym.encoders import SparkEncoder

from .config import DISTANCES, FROZEN_DTYPES, SparkLossConfig
from .decoder import SparkDecoder
from .objective import PostTrainingObjective, encoder_macs, gather_tokens, patch_distance

# DISTANCES, FROZEN_DTYPES, SparkLossConfig (config.py) and patch_distance (objective.py) are re-exported: they were
# defined here, and callers still import them from here.
__all__ = [
    "DISTANCES",
    "FROZEN_DTYPES",
    "SparkDecoder",
    "SparkLossConfig",
    "SparkModel",
    "SparkOutput",
    "patch_distance",
]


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

        target = gather_tokens(v_tk, masked_idx)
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
        return 2 * 2 * encoder_macs(self.frozen, self.encoder.num_patches)

    def _learned_flops(self) -> int:
        adapted = encoder_macs(self.encoder, self.encoder.num_patches) + encoder_macs(self.encoder, self.num_visible)
        return 2 * adapted + self.decoder.flops(self.num_visible)
