"""The submitit backend of :mod:`spark_gym.study.launch`: every task a SLURM job (or, with ``cluster="local"``, a
subprocess of this machine, which is how it is tested).

Jobs are submitted when their dependencies are done (the scheduler waits, not SLURM's ``--dependency``), so a failed
task is retried and reported the same way on every launcher. submitit keeps each job's pickles and stdout / stderr
under ``folder``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from spark_gym.errors import require

from .launch import Resources, Task

POLL_S = 0.5
"""Seconds between looks at the jobs' states."""


class SubmititBackend:
    """SLURM jobs through submitit; locally, at most ``cpus`` CPUs of jobs at once."""

    def __init__(self, folder: str | Path, *, cluster: str | None = None, partition: str | None = None,
                 cpus: int | None = None, timeout_min: int = 720) -> None:  # fmt: skip
        submitit = require("submitit", "submitit")
        from spark_gym.demos.parallel import default_workers

        self._executor = submitit.AutoExecutor(folder=str(folder), cluster=cluster)
        self._local = self._executor.cluster in ("local", "debug")
        self.capacity: int | None = (cpus or default_workers()) if self._local else None
        self._params: dict[str, Any] = {"timeout_min": timeout_min}
        if partition is not None:
            self._params["slurm_partition"] = partition

    def fit(self, resources: Resources) -> Resources:
        """``resources`` as jobs get them: whole GPUs, and locally no more CPUs than the run may fill."""
        cpus = resources.cpus if self.capacity is None else min(resources.cpus, self.capacity)
        return Resources(cpus=cpus, gpus=math.ceil(resources.gpus))

    def submit(self, fn: Callable[..., dict[str, Any]], item: tuple, task: Task) -> Any:
        fitted = self.fit(task.resources)
        self._executor.update_parameters(name=task.key.replace("/", "."), cpus_per_task=fitted.cpus,
                                         gpus_per_node=int(fitted.gpus), **self._params)  # fmt: skip
        return self._executor.submit(fn, *item)

    def wait(self, handles: Sequence[Any]) -> list[tuple[Any, dict[str, Any] | None, str | None]]:
        while not (ended := [job for job in handles if job.done()]):
            time.sleep(POLL_S)
        out = []
        for job in ended:
            try:
                record = job.result()
                out.append((job, record, record.get("error")))
            except Exception as error:  # the job died before returning (killed, out of time): submitit's report
                out.append((job, None, f"{type(error).__name__}: {error}\n(job output: {job.paths.stderr})"))
        return out

    def close(self) -> None:
        """Nothing to release: finished jobs leave only files."""
