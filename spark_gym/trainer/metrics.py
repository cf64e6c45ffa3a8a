"""What a run reports while it trains: :class:`MetricLogger` keeps the history (one entry per logged step, saved in
every checkpoint and in ``history.json``), writes TensorBoard scalars and optional Weights & Biases logs, and shows
the progress bar. Only the main process writes or shows anything; every process keeps the history."""

from __future__ import annotations

import time
from pathlib import Path
from types import TracebackType
from typing import Any

from spark_gym.errors import require

from .config import SparkConfig
from .distributed import Dist

__all__ = ["MetricLogger"]


class MetricLogger:
    """A run's metrics, as a context manager: entering opens TensorBoard (``out_dir/tensorboard``), W&B and the
    progress bar; leaving closes them.

    History entries hold ``step``, the loss terms (``loss`` and the objective's ``loss_*``), ``lr``, ``grad_norm`` and
    ``pairs_per_s`` (throughput since the previous entry); TensorBoard and W&B get them as ``train/<name>``.

    Args:
        out: the run folder.
        cfg: the run (``log_every``, ``steps``, ``batch_size``, ``tensorboard``, ``wandb_project``, ``progress``).
        dist: this process.
        start: the step the run starts from (0, or the step resumed from).
        history: the entries logged before ``start`` (from the checkpoint resumed from).
    """

    def __init__(self, out: Path, cfg: SparkConfig, dist: Dist, *, start: int, history: list[dict[str, float]]) -> None:
        self.out, self.cfg, self.dist, self.start = out, cfg, dist, start
        self.history = history
        self.writer: Any = None
        self.run: Any = None
        self.bar: Any = None
        self.tick = time.perf_counter()

    def __enter__(self) -> MetricLogger:
        try:
            self.writer = _tensorboard(self.out, self.cfg, self.dist)
            self.run = _wandb(self.out, self.cfg, self.dist)
            self.bar = _progress(self.cfg, self.dist, self.start)
        except BaseException as exc:  # e.g. wandb not installed: close what was opened already
            self.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.writer is not None:
            self.writer.close()
        if self.run is not None:
            self.run.finish(exit_code=0 if kind is None else 1)

    def start_clock(self) -> None:
        """Start timing throughput (call right before the first step)."""
        self.tick = time.perf_counter()

    def log(self, done: int, totals: dict[str, float], *, lr: float, grad_norm: float) -> None:
        """After optimizer step ``done`` (1-based), with the step's mean loss terms: a history entry (and TensorBoard,
        W&B) every ``log_every`` steps and at the last step; the progress bar every step."""
        cfg = self.cfg
        if done % cfg.log_every == 0 or done == cfg.steps:
            now = time.perf_counter()
            pairs = cfg.batch_size * (done - max(self.start, done - cfg.log_every))
            entry = {"step": done, **totals, "lr": lr, "grad_norm": grad_norm, "pairs_per_s": pairs / (now - self.tick)}
            self.tick = now
            self.history.append(entry)
            scalars = {f"train/{key}": value for key, value in entry.items() if key != "step"}
            if self.writer is not None:
                for key, value in scalars.items():
                    self.writer.add_scalar(key, value, done)
            if self.run is not None:
                self.run.log(scalars, step=done)
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{totals['loss']:.4f}", lr=f"{lr:.2e}")


def _tensorboard(out: Path, cfg: SparkConfig, dist: Dist) -> Any:
    if not (cfg.tensorboard and dist.main):
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is in the train extra
        return None
    return SummaryWriter(str(out / "tensorboard"))


def _wandb(out: Path, cfg: SparkConfig, dist: Dist) -> Any:
    if cfg.wandb_project is None or not dist.main:
        return None
    wandb: Any = require("wandb", "wandb")  # TensorBoard logging needs neither this nor an account
    return wandb.init(project=cfg.wandb_project, dir=str(out), config=cfg.to_dict(), name=out.name, resume="allow")


def _progress(cfg: SparkConfig, dist: Dist, start: int) -> Any:
    if not (cfg.progress and dist.main):
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=cfg.steps, initial=start, desc="spark", unit="step", dynamic_ncols=True)
