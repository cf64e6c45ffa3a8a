"""The losses of the self-supervised objectives, as their papers write them, plus the momentum schedule and the
EMA update. Under DDP, SimCLR's negatives and MoCo v3's keys are gathered from every process, so N processes see the
same batch of negatives as one process with the global batch."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["cosine_momentum", "dino_loss", "ema_update", "moco_loss", "nt_xent"]


def _gather_all(x: torch.Tensor, *, grad: bool) -> torch.Tensor:
    """x from every process, concatenated in rank order (gradients flow to the local part when ``grad``)."""
    import torch.distributed as tdist

    if not (tdist.is_available() and tdist.is_initialized()) or tdist.get_world_size() == 1:
        return x
    if grad:
        from torch.distributed.nn.functional import all_gather

        return torch.cat(all_gather(x), dim=0)
    parts = [torch.empty_like(x) for _ in range(tdist.get_world_size())]
    tdist.all_gather(parts, x.contiguous())
    return torch.cat(parts, dim=0)


def _rank() -> int:
    import torch.distributed as tdist

    return tdist.get_rank() if tdist.is_available() and tdist.is_initialized() else 0


def nt_xent(z1: torch.Tensor, z2: torch.Tensor, temperature: float) -> torch.Tensor:
    """SimCLR's NT-Xent loss (its eq. 1, averaged over all 2B anchors).

    Args:
        z1, z2: float (B, P), the two views' projections (normalised here); row i of z1 and of z2 are a positive pair.
        temperature: tau.

    Returns:
        float32 scalar: mean over anchors a of -log( exp(s(a, a+)/tau) / sum_{b != a} exp(s(a, b)/tau) ), s the
        cosine similarity, the sum over the other 2B - 1 views (across processes under DDP).
    """
    z1, z2 = F.normalize(z1.float(), dim=1), F.normalize(z2.float(), dim=1)
    local = torch.cat([z1, z2])
    everyone = torch.cat([_gather_all(z1, grad=True), _gather_all(z2, grad=True)])
    batch, total = z1.shape[0], everyone.shape[0] // 2
    offset = _rank() * batch
    rows = torch.arange(2 * batch, device=z1.device)
    own = torch.cat([rows[:batch] + offset, rows[:batch] + offset + total])  # each local row in `everyone`
    positive = torch.cat([own[batch:], own[:batch]])
    logits = local @ everyone.T / temperature
    logits[rows, own] = float("-inf")
    return F.cross_entropy(logits, positive)


def moco_loss(q: torch.Tensor, k: torch.Tensor, temperature: float) -> torch.Tensor:
    """MoCo v3's ``ctr(q, k)``: ``2 tau * CE(q k^T / tau, labels = own index)`` over the (gathered) keys.

    Args:
        q: float (B, P) queries (predictor outputs), normalised here.
        k: float (B, P) keys from the momentum encoder (no gradient), normalised here.
        temperature: tau.
    """
    q, k = F.normalize(q.float(), dim=1), F.normalize(k.float(), dim=1)
    keys = _gather_all(k.detach(), grad=False)
    labels = torch.arange(q.shape[0], device=q.device) + _rank() * q.shape[0]
    return 2 * temperature * F.cross_entropy(q @ keys.T / temperature, labels)


def dino_loss(
    student: list[torch.Tensor], teacher: list[torch.Tensor], center: torch.Tensor, student_temp: float,
    teacher_temp: float,
) -> torch.Tensor:  # fmt: skip
    """DINO's loss: the mean over pairs (teacher view a, student view b != a) of
    ``-sum_K softmax((t_a - C) / tau_t) * log_softmax(s_b / tau_s)``, averaged over the batch.

    Args:
        student: float (B, K) logits per student view (global views first).
        teacher: float (B, K) logits per teacher view (the global views, in the same order).
        center: float (1, K), C.
        student_temp, teacher_temp: tau_s, tau_t.
    """
    targets = [F.softmax((t.float() - center) / teacher_temp, dim=-1).detach() for t in teacher]
    logs = [F.log_softmax(s.float() / student_temp, dim=-1) for s in student]
    total, pairs = 0.0, 0
    for a, target in enumerate(targets):
        for b, log_prob in enumerate(logs):
            if a == b:
                continue
            total = total + (-target * log_prob).sum(dim=-1).mean()
            pairs += 1
    return total / pairs


def cosine_momentum(base: float, step: int, total: int) -> float:
    """The momentum after ``step`` of ``total`` steps: ``1 - (1 - base) (cos(pi step / total) + 1) / 2``."""
    return 1 - (1 - base) * (math.cos(math.pi * min(step, total) / max(total, 1)) + 1) / 2


@torch.no_grad()
def ema_update(target: nn.Module, source: nn.Module, momentum: float) -> None:
    """``target <- momentum * target + (1 - momentum) * source``, parameter by parameter (buffers copied)."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.mul_(momentum).add_(s.detach(), alpha=1 - momentum)
    for t, s in zip(target.buffers(), source.buffers(), strict=True):
        t.copy_(s)
