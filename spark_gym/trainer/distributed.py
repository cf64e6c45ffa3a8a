"""The processes of a run: one alone, or several under ``torchrun`` (DDP through the env:// rendezvous torchrun sets
up; gloo on CPU; on GPUs nccl for CUDA tensors, gloo beside it for CPU ones). :class:`Dist` says which process this
is; the helpers do nothing for a lone process."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch

__all__ = ["Dist", "all_gather_int", "all_reduce_mean", "barrier", "init_distributed", "process_device"]

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class Dist:
    """This process's place in the run: ``rank`` of ``world`` processes, ``local_rank`` on its machine."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """Whether this is the process that writes the run's files (rank 0)."""
        return self.rank == 0


def init_distributed(device: str) -> Dist:
    """Join the process group torchrun set up (env:// rendezvous), or run alone."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Dist()
    import torch.distributed as tdist

    if not tdist.is_initialized():
        # On GPUs, nccl for the gradients and gloo beside it for the few CPU tensors the loop reduces (metrics,
        # resume steps): nccl alone refuses CPU tensors.
        tdist.init_process_group(backend="cpu:gloo,cuda:nccl" if device.startswith("cuda") else "gloo")
    dist = Dist(tdist.get_rank(), tdist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))
    # torchrun >= 2.5 hands its workers its own store and keeps it across restarts, with the killed attempt's
    # connection addresses still under the keys the new attempt reads: the restarted group may connect to dead
    # processes and fail, using up the restarts (pytorch/pytorch#135712; seen here in about half the restarts).
    # Only the launcher can opt out, so say how.
    restarts = int(os.environ.get("TORCHELASTIC_MAX_RESTARTS", "0"))
    if dist.main and restarts > 0 and os.environ.get("TORCHELASTIC_USE_AGENT_STORE") == "True":
        LOG.warning(
            "torchrun --max-restarts %d: a restarted group can fail to connect through the store torchrun shares "
            "with it; launch torchrun with TORCH_DISABLE_SHARE_RDZV_TCP_STORE=1 in its environment",
            restarts,
        )
    return dist


def process_device(device: str, dist: Dist) -> str:
    """The device this process trains on: ``cuda:<local_rank>`` for ``cuda`` under torchrun, else ``device``."""
    return f"cuda:{dist.local_rank}" if device.startswith("cuda") and dist.world > 1 else device


def all_reduce_mean(values: dict[str, float], dist: Dist) -> dict[str, float]:
    """The mean of each value over the processes (float64 on the wire); ``values`` itself for a lone process."""
    if dist.world == 1:
        return values
    import torch.distributed as tdist

    tensor = torch.tensor(list(values.values()), dtype=torch.float64)
    tdist.all_reduce(tensor)
    return dict(zip(values, (tensor / dist.world).tolist(), strict=True))


def all_gather_int(value: int, dist: Dist) -> list[int]:
    """``value`` of every process, in rank order; ``[value]`` for a lone process."""
    if dist.world == 1:
        return [value]
    import torch.distributed as tdist

    gathered = [torch.zeros(1, dtype=torch.int64) for _ in range(dist.world)]
    tdist.all_gather(gathered, torch.tensor([value], dtype=torch.int64))
    return [int(t) for t in gathered]


def barrier(dist: Dist) -> None:
    """Wait until every process gets here (so none returns before the main one has written the result)."""
    if dist.world > 1:
        import torch.distributed as tdist

        tdist.barrier()
