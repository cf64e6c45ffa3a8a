"""The BC policy of both protocols: BatchNorm on the input, an MLP, a linear action head; trained with MSE. Token
features first pass a neck (:mod:`spark_gym.necks`)."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from spark_gym.necks.layers import build_neck


class BCPolicy(nn.Module):
    """``a = head(MLP(BatchNorm(neck(x))))``; without a neck, ``neck(x) = x``.

    Args:
        input_dim: F, the policy input width (features x history [+ proprio]).
        action_dim: A x chunk, the output width.
        hidden: hidden widths, e.g. (256, 256, 256).
        activation: ``"relu"`` or ``"tanh"``.
        batchnorm: BatchNorm1d on the input (running statistics are used in eval mode).
        last_layer_scale: the action head's initial weights and bias are multiplied by this (mjrl's
            ``BatchNormMLP``, which R3M and CortexBench train, uses 1e-2: the policy starts near zero actions).
        neck: ``"none"``, ``"conv"`` (CortexBench's compression layer over each token grid) or ``"attention"``.
        neck_layout: the input's ``FeatureLayout.to_dict()``, for a neck.
        neck_options: the neck's own options (``flat_size``, ``norm``; ``heads``).

    Example:
        >>> policy = BCPolicy(192 * 3 + 4, 4, (256, 256, 256))
        >>> policy.eval()(torch.zeros(8, 580)).shape
        torch.Size([8, 4])
    """

    def __init__(
        self,
        input_dim: int,
        action_dim: int,
        hidden: tuple[int, ...],
        activation: str = "relu",
        batchnorm: bool = True,
        last_layer_scale: float = 1e-2,
        neck: str = "none",
        neck_layout: dict[str, Any] | None = None,
        neck_options: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        act = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
        self.neck = None if neck == "none" else build_neck(neck, dict(neck_layout or {}), **dict(neck_options or {}))
        if self.neck is not None and self.neck.input_dim != input_dim:
            raise ValueError(f"BCPolicy: the neck reads {self.neck.input_dim} inputs, but input_dim={input_dim}")
        width = input_dim if self.neck is None else self.neck.output_dim
        layers: list[nn.Module] = [nn.BatchNorm1d(width)] if batchnorm else []
        for size in hidden:
            layers += [nn.Linear(width, size), act()]
            width = size
        head = nn.Linear(width, action_dim)
        with torch.no_grad():
            head.weight.mul_(last_layer_scale)
            head.bias.mul_(last_layer_scale)
        layers.append(head)
        self.net = nn.Sequential(*layers)
        self.input_dim, self.action_dim = input_dim, action_dim
        # What rebuilds this architecture (BCAgent saves it; last_layer_scale only shapes the initial weights).
        self.settings: dict[str, Any] = {"hidden": list(hidden), "activation": activation, "batchnorm": batchnorm}
        if self.neck is not None:
            self.settings.update(neck=neck, neck_layout=dict(neck_layout or {}), neck_options=dict(neck_options or {}))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """float32 (B, F) -> float32 (B, A x chunk)."""
        if x.ndim != 2 or x.shape[1] != self.input_dim:
            raise ValueError(f"BCPolicy expects inputs (B, {self.input_dim}), got {tuple(x.shape)}")
        return self.net(x if self.neck is None else self.neck(x))
