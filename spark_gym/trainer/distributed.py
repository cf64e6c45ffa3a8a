"""The processes of a run: one alone, or several under ``torchrun`` (DDP through the env:// rendezvous torchrun sets
up; gloo on CPU, nccl on CUDA). :class:`Dist` says which process this is; the helpers do nothing for a lone process."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch

__all__ = ["Dist", "all_reduce_mean", "barrier", "init_distributed", "process_device"]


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
        tdist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return Dist(tdist.get_rank(), tdist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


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


def barrier(dist: Dist) -> None:
    """Wait until every process gets here (so none returns before the main one has written the result)."""
    if dist.world > 1:
        import torch.distributed as tdist

        tdist.barrier()
