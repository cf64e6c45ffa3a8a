"""The data side of a run: the pair dataset of ``SparkConfig.data``, which clips each process reads at each step
(:class:`StepPlan`, a pure function of (seed, step)), and the DataLoader that reads them.

The clips of every step are drawn for the global batch and then split between processes, so a resumed run reads what
an uninterrupted one would, and N processes read together what one process reads with the same global batch.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from .config import SparkConfig
from .data import PairDataset
from .distributed import Dist
from .sources import build_source

__all__ = ["StepPlan", "build_data", "step_batches", "steps_for_epochs"]


class _EpochIndexed(torch.utils.data.Dataset):
    """Index ``epoch * n + i`` -> item ``i`` of epoch ``epoch``; works inside DataLoader workers."""

    def __init__(self, dataset: PairDataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, virtual: int) -> dict[str, Any]:
        epoch, index = divmod(int(virtual), len(self.dataset))
        return self.dataset.sample(index, epoch)


class StepPlan:
    """Which clips each process reads at each step: a pure function of (seed, step)."""

    def __init__(self, num_clips: int, clips_per_step: int, seed: int, dist: Dist, accum_steps: int) -> None:
        if num_clips < clips_per_step:
            raise ValueError(
                f"the data holds {num_clips} usable clips but one step needs {clips_per_step} "
                "(batch_size / sampling.repeats); lower batch_size or add data"
            )
        self.num_clips, self.clips_per_step, self.seed = num_clips, clips_per_step, seed
        self.dist, self.accum_steps = dist, accum_steps
        self.steps_per_epoch = num_clips // clips_per_step

    def global_clips(self, step: int) -> np.ndarray:
        """Virtual indices (``epoch * clips + clip``) of the whole global batch of ``step``, (clips_per_step,)."""
        epoch, j = divmod(step, self.steps_per_epoch)
        order = np.random.default_rng([self.seed, epoch]).permutation(self.num_clips)
        return epoch * self.num_clips + order[j * self.clips_per_step : (j + 1) * self.clips_per_step]

    def micro_batches(self, step: int) -> list[np.ndarray]:
        """This process's virtual indices for ``step``, split into ``accum_steps`` micro-batches."""
        mine = np.array_split(self.global_clips(step), self.dist.world)[self.dist.rank]
        return np.array_split(mine, self.accum_steps)


def build_data(cfg: SparkConfig, dist: Dist) -> tuple[PairDataset, StepPlan]:
    """The pair dataset of ``cfg.data``, probed (``cfg.check_clips``) to fail fast on broken data, and its plan."""
    dataset = PairDataset(build_source(cfg.data, cfg.data_fps), cfg.sampling, seed=cfg.seed)
    dataset.check(limit=cfg.check_clips or None)
    plan = StepPlan(len(dataset), cfg.batch_size // cfg.sampling.repeats, cfg.seed, dist, cfg.accum_steps)
    return dataset, plan


def steps_for_epochs(epochs: float, plan: StepPlan) -> int:
    """Optimizer steps of ``epochs`` passes over the clips: ``round(epochs * clips / clips per step)``, at least 1."""
    return max(1, round(epochs * plan.num_clips / plan.clips_per_step))


def step_batches(dataset: PairDataset, plan: StepPlan, start: int, cfg: SparkConfig) -> Iterator[dict[str, Any]]:
    """This process's micro-batches of steps ``start .. cfg.steps - 1``, in order (``accum_steps`` per step); each a
    collated :class:`PairDataset` item, ``frames`` float32 (clips, repeats, 2, 3, S, S). Empty when nothing is left."""
    if start >= cfg.steps:
        return iter(())
    sampler = [mb.tolist() for step in range(start, cfg.steps) for mb in plan.micro_batches(step)]
    loader = torch.utils.data.DataLoader(
        _EpochIndexed(dataset),
        batch_sampler=sampler,
        num_workers=cfg.num_workers,
        pin_memory=cfg.device.startswith("cuda"),
        persistent_workers=cfg.num_workers > 0,
    )
    return iter(loader)
