"""The Ray backend of :mod:`spark_gym.study.launch`: every task a Ray task with its declared CPUs and GPUs.

``address=None`` starts a local cluster for the run (and stops it at the end); an address joins a running cluster,
whose nodes must have spark-gym installed and see the study's results directory.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from spark_gym.errors import require

from .launch import Resources, Task


class RayBackend:
    """Ray tasks; Ray queues what does not fit, so the scheduler hands it everything ready."""

    capacity: int | None = None

    def __init__(self, *, address: str | None = None, cpus: int | None = None) -> None:
        self._ray = require("ray", "ray")
        self._started = not self._ray.is_initialized()
        if self._started:
            if address is None:
                # A run-local cluster: no dashboard, a small object store (tasks exchange files, not objects).
                self._ray.init(num_cpus=cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False,
                               object_store_memory=256 * 1024**2)  # fmt: skip
            else:
                self._ray.init(address=address, log_to_driver=False)
        totals = self._ray.cluster_resources()
        self._cpus, self._gpus = int(totals.get("CPU", 1)), float(totals.get("GPU", 0))
        self._remote: dict[Callable[..., Any], Any] = {}

    def fit(self, resources: Resources) -> Resources:
        """``resources`` within the cluster's totals (a task asking for more CPUs than the cluster has would wait
        forever); a GPU the cluster lacks is an error."""
        if resources.gpus > self._gpus:
            raise ValueError(
                f"a study task asks for {resources.gpus:g} GPUs but the Ray cluster has {self._gpus:g}; "
                "use a cluster with GPUs, or post.device=cpu and device=cpu"
            )
        return Resources(cpus=min(resources.cpus, self._cpus), gpus=resources.gpus)

    def submit(self, fn: Callable[..., dict[str, Any]], item: tuple, task: Task) -> Any:
        remote = self._remote.get(fn) or self._remote.setdefault(fn, self._ray.remote(fn))
        fitted = self.fit(task.resources)
        # Retries are the scheduler's (it reports the traceback); Ray's own would hide a failure.
        options = dict(num_cpus=fitted.cpus, num_gpus=fitted.gpus, max_retries=0, name=task.key)
        return remote.options(**options).remote(*item)

    def wait(self, handles: Sequence[Any]) -> list[tuple[Any, dict[str, Any] | None, str | None]]:
        ready, _ = self._ray.wait(list(handles), num_returns=1)
        more, _ = self._ray.wait([h for h in handles if h not in ready], num_returns=len(handles) - 1, timeout=0)
        ended = []
        for ref in [*ready, *more]:
            try:
                record = self._ray.get(ref)
                ended.append((ref, record, record.get("error")))
            except Exception as error:  # the worker died (out of memory, killed): no record came back
                ended.append((ref, None, f"{type(error).__name__}: {error}"))
        return ended

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
