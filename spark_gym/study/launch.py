"""Run a graph of study tasks on an engine: in this process (``local``), on Ray, or on SLURM through submitit.

One scheduler (:func:`run_graph`) owns the state: which tasks are finished (skipped on a rerun), ready (every
dependency done), running, retried or failed. Backends are thin: they start a task and report the ones that ended.
A task that raises is retried ``LaunchConfig.retries`` times, then reported with its traceback and log; tasks that
depend on it are reported as blocked; everything else still runs.

A study's tasks run ``spark_gym.study.tasks.run_task``, which writes each task's result atomically to
``<out_dir>/tasks/<key>.json`` and its log to ``<out_dir>/logs/<key>.log``: on a cluster the results directory must
be one that every node sees.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

LOG = logging.getLogger(__name__)

LAUNCHERS = ("local", "ray", "submitit")


@dataclass
class LaunchConfig:
    """Where a study's tasks run and what each one asks for.

    Example:
        >>> LaunchConfig(launcher="ray", address="auto", retries=2).launcher
        'ray'
    """

    launcher: Literal["local", "ray", "submitit"] = "local"
    """``local``: one task after another in this process (the default); ``ray``: tasks on a Ray cluster
    (``pip install "spark-gym[ray]"``); ``submitit``: SLURM jobs (``pip install "spark-gym[submitit]"``)."""
    address: str | None = None
    """Ray: the cluster (``ray.init(address=...)``, e.g. ``auto`` or ``ray://head:10001``); ``None`` starts a local
    cluster of ``cpus`` CPUs for this run."""
    cluster: str | None = None
    """submitit: ``slurm``, ``local`` (subprocesses of this machine; what the tests use) or ``None`` (SLURM when
    ``sbatch`` is found, else local)."""
    partition: str | None = None
    """submitit on SLURM: the partition."""
    cpus: int | None = None
    """CPUs this run may fill at once: a local Ray cluster's size, or submitit-local's concurrent jobs (default: the
    machine's cores). Ignored on an existing Ray cluster and on SLURM (their schedulers queue tasks)."""
    demo_cpus: int = 2
    """CPUs of a demo-collection or corpus task (its rendering worker processes)."""
    post_cpus: int = 4
    """CPUs of a post-training task (its data-loader workers); it also asks for 1 GPU when ``post.device`` is cuda."""
    bc_cpus: int = 1
    """CPUs of a behaviour-cloning or probe task (simulation and rendering of the evaluation envs)."""
    bc_gpus: float = 0.25
    """GPUs of a BC or probe task when ``StudyConfig.device`` is cuda (a share: several encode on one GPU)."""
    retries: int = 1
    """Times a failed task is started again before it is reported as failed."""
    timeout_min: int = 720
    """submitit: a job's time limit (minutes)."""

    def __post_init__(self) -> None:
        if self.launcher not in LAUNCHERS:
            raise ValueError(f"LaunchConfig.launcher={self.launcher!r} is unknown; use one of {LAUNCHERS}")
        for name in ("demo_cpus", "post_cpus", "bc_cpus", "timeout_min"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"LaunchConfig.{name}={value!r} must be an int >= 1")
        if self.cpus is not None and (isinstance(self.cpus, bool) or not isinstance(self.cpus, int) or self.cpus < 1):
            raise ValueError(f"LaunchConfig.cpus={self.cpus!r} must be an int >= 1, or None for the machine's cores")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise ValueError(f"LaunchConfig.retries={self.retries!r} must be an int >= 0")
        if not 0 <= self.bc_gpus <= 1:
            raise ValueError(f"LaunchConfig.bc_gpus={self.bc_gpus!r} must be a share of one GPU, in [0, 1]")


@dataclass(frozen=True)
class Resources:
    """What a task asks the engine for: CPU cores and GPUs (a share below 1 packs several tasks on one GPU)."""

    cpus: int = 1
    gpus: float = 0.0


@dataclass(frozen=True)
class Task:
    """One unit of a study: its key (unique in its study; also its result's and log's path under ``root``, the
    study's results directory), what it does (``kind`` and ``spec``, JSON), the keys of the study's tasks it waits
    for and the resources it asks for."""

    root: str
    key: str
    kind: str
    spec: dict[str, Any]
    deps: tuple[str, ...] = ()
    resources: Resources = field(default_factory=Resources)

    @property
    def name(self) -> str:
        """``<root>:<key>``: unique across the studies of one graph."""
        return f"{self.root}:{self.key}"

    @property
    def dep_names(self) -> tuple[str, ...]:
        return tuple(f"{self.root}:{d}" for d in self.deps)

    @property
    def result_path(self) -> Path:
        """Where the task's result is kept: ``<root>/tasks/<key>.json``."""
        return Path(self.root) / "tasks" / f"{self.key}.json"

    @property
    def log_path(self) -> Path:
        """Where the task logs (every attempt appends): ``<root>/logs/<key>.log``."""
        return Path(self.root) / "logs" / f"{self.key}.log"


@dataclass
class Failure:
    """A task that failed every attempt: its traceback (the last attempt's) and where its log is."""

    key: str
    attempts: int
    error: str
    log: str


@dataclass
class GraphReport:
    """What a run of the graph did: tasks run, skipped as finished, failed, and blocked by a failed dependency."""

    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[Failure] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)
    seconds: float = 0.0


class Backend(Protocol):
    """Starts tasks and reports those that ended. ``capacity``: CPUs to fill at once (``None``: the engine queues)."""

    capacity: int | None

    def fit(self, resources: Resources) -> Resources:
        """What a task asking for ``resources`` gets here (within the engine's totals)."""

    def submit(self, fn: Callable[..., dict[str, Any]], item: tuple, task: Task) -> Any:
        """Start ``fn(*item)`` (it returns a record, with ``error`` when it failed); return a handle."""

    def wait(self, handles: Sequence[Any]) -> list[tuple[Any, dict[str, Any] | None, str | None]]:
        """Block until at least one handle ended; return ``(handle, result, error)`` for each that did."""

    def close(self) -> None:
        """Release the engine (a local Ray cluster this backend started)."""


class LocalBackend:
    """In this process, one task at a time, in the order submitted."""

    capacity: int | None = 1

    def __init__(self) -> None:
        self._queued: list[tuple[Any, Callable[..., dict[str, Any]], tuple]] = []

    def fit(self, resources: Resources) -> Resources:
        return resources

    def submit(self, fn: Callable[..., dict[str, Any]], item: tuple, task: Task) -> Any:
        handle = object()
        self._queued.append((handle, fn, item))
        return handle

    def wait(self, handles: Sequence[Any]) -> list[tuple[Any, dict[str, Any] | None, str | None]]:
        handle, fn, item = self._queued.pop(0)
        result = fn(*item)
        return [(handle, result, result.get("error"))]

    def close(self) -> None:
        self._queued.clear()


def run_graph(
    tasks: Sequence[Task],
    backend: Backend,
    fn: Callable[..., dict[str, Any]],
    *,
    item: Callable[[Task], tuple],
    finished: Callable[[Task], bool],
    retries: int,
    progress: bool = False,
) -> GraphReport:
    """Run every task once its dependencies are done; skip those ``finished`` says are done already.

    Args:
        tasks: the graph, in the order a one-at-a-time launcher runs ready tasks; names are unique and every
            dependency is an earlier task.
        backend: where tasks run (closed at the end).
        fn: what runs a task: ``fn(*item(task))`` returns its record, with ``error`` (a traceback) when it failed; a
            top-level function, as Ray and submitit pickle it.
        item: the arguments of ``fn`` for a task (pickled to the engine).
        finished: whether a task's result is on disk and current (checked when the task becomes ready, so a task
            whose dependency just ran again runs again).
        retries: extra attempts of a failed task.
        progress: a progress bar over the tasks.
    """
    started = time.perf_counter()
    seen: set[str] = set()
    for task in tasks:
        if task.name in seen:
            raise ValueError(f"run_graph: two tasks are named {task.name!r}")
        missing = [d for d in task.dep_names if d not in seen]
        if missing:
            raise ValueError(f"run_graph: task {task.name!r} depends on {missing}, which are not earlier tasks")
        seen.add(task.name)
    report = GraphReport()
    done: set[str] = set()
    dead: set[str] = set()  # failed, or blocked by a failed dependency
    pending = list(tasks)
    running: dict[Any, Task] = {}
    attempts: dict[str, int] = {}
    bar = _bar(progress, len(tasks))
    try:
        while pending or running:
            used = sum(t.resources.cpus for t in running.values())
            for task in list(pending):  # in order: a dependency is settled before its dependents are looked at
                if any(d in dead for d in task.dep_names):
                    pending.remove(task)
                    dead.add(task.name)
                    report.blocked.append(task.name)
                    _advance(bar)
                elif all(d in done for d in task.dep_names):
                    if finished(task):
                        pending.remove(task)
                        done.add(task.name)
                        report.skipped.append(task.name)
                        _advance(bar)
                        continue
                    # An engine that queues takes everything ready; one that does not, what fits (at least one).
                    if backend.capacity is not None and running and used + task.resources.cpus > backend.capacity:
                        continue
                    pending.remove(task)
                    attempts[task.name] = attempts.get(task.name, 0) + 1
                    running[backend.submit(fn, item(task), task)] = task
                    used += task.resources.cpus
            if not running:
                if pending:
                    raise RuntimeError(f"run_graph: {len(pending)} tasks can never start (a dependency cycle?)")
                break
            for handle, _, error in backend.wait(list(running)):
                task = running.pop(handle)
                if error is None:
                    done.add(task.name)
                    report.ran.append(task.name)
                    _advance(bar)
                elif attempts[task.name] <= retries:
                    LOG.warning("task %s failed (attempt %d of %d); starting it again:\n%s", task.name,
                                attempts[task.name], retries + 1, _tail(error))  # fmt: skip
                    pending.insert(0, task)
                else:
                    dead.add(task.name)
                    report.failed.append(Failure(task.name, attempts[task.name], error, str(task.log_path)))
                    LOG.error("task %s failed %d times; the tasks that need it are skipped:\n%s", task.name,
                              attempts[task.name], _tail(error))  # fmt: skip
                    _advance(bar)
    finally:
        if bar is not None:
            bar.close()
        backend.close()
    report.seconds = time.perf_counter() - started
    return report


def _advance(bar: Any) -> None:
    if bar is not None:
        bar.update(1)


def _tail(text: str, lines: int = 12) -> str:
    return "\n".join(text.rstrip().splitlines()[-lines:])


def _bar(enabled: bool, total: int) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="study tasks", unit="task", dynamic_ncols=True)
