"""The BC policy of both protocols: BatchNorm on the input, an MLP, a linear action head; trained with MSE."""

from __future__ import annotations

import torch
from torch import nn


class BCPolicy(nn.Module):
    """``a = head(MLP(BatchNorm(x)))``.

    Args:
        input_dim: F, the policy input width (features x history [+ proprio]).
        action_dim: A x chunk, the output width.
        hidden: hidden widths, e.g. (256, 256, 256).
        activation: ``"relu"`` or ``"tanh"``.
        batchnorm: BatchNorm1d on the input (running statistics are used in eval mode).
        last_layer_scale: the action head's initial weights and bias are multiplied by this (mjrl's
            ``BatchNormMLP``, which R3M and CortexBench train, uses 1e-2: the policy starts near zero actions).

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
    ) -> None:
        super().__init__()
        act = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
        layers: list[nn.Module] = [nn.BatchNorm1d(input_dim)] if batchnorm else []
        width = input_dim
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
        self.settings = {"hidden": list(hidden), "activation": activation, "batchnorm": batchnorm}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """float32 (B, F) -> float32 (B, A x chunk)."""
        if x.ndim != 2 or x.shape[1] != self.input_dim:
            raise ValueError(f"BCPolicy expects inputs (B, {self.input_dim}), got {tuple(x.shape)}")
        return self.net(x)
