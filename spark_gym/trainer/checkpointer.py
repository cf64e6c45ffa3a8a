"""A run's ``checkpoints/`` folder, as the training loop sees it: :class:`Checkpointer` resumes from the newest
verified checkpoint, saves every ``save_every`` steps and after the last one, and keeps the newest ``keep_last``.

The mechanism (atomic writes, SHA-256 sidecars, rotation, damaged files skipped, another run's checkpoint refused)
is :mod:`spark_gym.trainer.checkpoint`. A checkpoint holds the trainable weights, the optimizer, the schedule, the
history so far and the torch / numpy / Python RNG states, so that a resumed run continues bit for bit.
"""

from __future__ import annotations

import logging
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from . import checkpoint as ckpt
from .config import SparkConfig
from .distributed import Dist, all_gather_int
from .objective import PostTrainingObjective

__all__ = ["Checkpointer"]

LOG = logging.getLogger(__name__)

# The frozen copy f_theta0 is not saved: it is rebuilt from SparkConfig.encoder.
_FROZEN = "frozen."


class Checkpointer:
    """Checkpoints of one run in ``folder``; only the main process writes (every process resumes).

    Args:
        folder: the run's ``out_dir/checkpoints``.
        cfg: the run (``resume``, ``save_every``, ``keep_last``, ``steps``; its fingerprint, which a checkpoint must
            match).
        dist: this process.
        model, optimizer, scheduler: what a checkpoint saves and restores.
    """

    def __init__(
        self,
        folder: Path,
        cfg: SparkConfig,
        dist: Dist,
        *,
        model: PostTrainingObjective,
        optimizer: torch.optim.Optimizer,
        scheduler: torch.optim.lr_scheduler.LRScheduler,
    ) -> None:
        self.folder, self.cfg, self.dist = folder, cfg, dist
        self.model, self.optimizer, self.scheduler = model, optimizer, scheduler
        self.last: Path | None = None  # the newest good checkpoint: the last one saved, else the one resumed from

    def resume(self) -> tuple[int, list[dict[str, float]]]:
        """Restore the newest verified checkpoint, when ``cfg.resume`` and there is one; return (its step, its
        history), else (0, []). Every process reads the checkpoint itself.

        Raises:
            ValueError: the checkpoint comes from another run, or its weights do not match the model, or the processes
                found different checkpoints (``out_dir`` is not one folder shared by every node).
            RuntimeError: every checkpoint in the folder is damaged.
        """
        if not self.cfg.resume:
            return 0, []
        start, history = self._restore()
        # Only the main process writes checkpoints, but each process resumes from what it sees: a node that sees
        # another folder (out_dir not shared) would start from another step with another optimizer state, and the
        # processes would pair up different steps' collectives (a hang, or wrong updates). Fail here, all together.
        steps = all_gather_int(start, self.dist)
        if len(set(steps)) > 1:
            raise ValueError(
                f"the processes found different checkpoints in {str(self.folder)!r} (the step each resumes from, by "
                f"rank: {steps}); out_dir must be one folder that every node sees at the same path (a shared "
                "filesystem), since every process resumes from it and the main process writes it"
            )
        if start and self.dist.main:
            LOG.info("resuming from %s at step %d", self.last, start)
        return start, history

    def _restore(self) -> tuple[int, list[dict[str, float]]]:
        latest = ckpt.load_latest(self.folder, self.cfg.fingerprint(), main=self.dist.main)
        if latest is None:
            return 0, []
        state, self.last = latest
        self._load_model(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        _set_rng_state(state["rng"])
        return int(state["step"]), list(state["history"])

    def step(self, done: int, history: list[dict[str, float]]) -> None:
        """After optimizer step ``done`` (1-based): save on the main process every ``save_every`` steps and after the
        last step."""
        if self.dist.main and (done % self.cfg.save_every == 0 or done == self.cfg.steps):
            self.save(done, history)

    def save(self, step: int, history: list[dict[str, float]]) -> Path:
        """Write the checkpoint of ``step`` atomically, then rotate; return its path.

        Raises:
            FloatingPointError: a trainable parameter is nan/inf (nothing is written; the message names the last good
                checkpoint).
        """
        trainable = {k: v for k, v in self.model.state_dict().items() if not k.startswith(_FROZEN)}
        bad = [k for k, v in trainable.items() if v.is_floating_point() and not torch.isfinite(v).all()]
        if bad:
            previous = ckpt.list_checkpoints(self.folder)
            good = previous[-1] if previous else None
            raise FloatingPointError(
                f"parameters became nan/inf at step {step} ({bad[0]} and {len(bad) - 1} more); not saved. "
                f"The last good checkpoint is {good}. Lower lr, keep grad_clip on, or train in fp32"
            )
        state = {
            "model": trainable,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "step": step,
            "history": history,
            "rng": _rng_state(),
            "fingerprint": self.cfg.fingerprint(),
        }
        self.last = ckpt.save_atomic(state, ckpt.checkpoint_path(self.folder, step))
        ckpt.rotate(self.folder, self.cfg.keep_last)
        return self.last

    def _load_model(self, weights: dict[str, torch.Tensor]) -> None:
        missing, unexpected = self.model.load_state_dict(weights, strict=False)
        # Only the frozen copy may be missing; anything else missing or unexpected is damage or another model.
        missing = [k for k in missing if not k.startswith(_FROZEN)]
        if unexpected or missing:
            raise ValueError(
                f"checkpoint {str(self.last)!r} does not match the model: missing {missing[:3]}, unexpected "
                f"{unexpected[:3]}"
            )


def _rng_state() -> dict[str, Any]:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
