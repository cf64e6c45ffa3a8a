"""Ordered parallel map over spawned worker processes (one simulator per process).

Workers follow the rules of :mod:`spark_gym.processes`: started with ``spawn`` (MuJoCo's EGL context hangs forever
in a ``fork``-ed child of a process that has rendered, and hung workers outlive their parent); each asks the kernel
to kill it when its parent dies (Linux ``PR_SET_PDEATHSIG``), so a ``kill -9`` of the parent leaves no worker (and
so no resource tracker, which exits when the last process holding its pipe is gone) behind; and each keeps its
torch / OpenMP / renderer threads to its share of the cores (``cores // workers``, at least 1).
"""

from __future__ import annotations

import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from spark_gym.processes import SPAWN, available_cores, start_worker, thread_share


def default_workers() -> int:
    """One worker per core this process may run on."""
    return available_cores()


def check_workers(workers: Any) -> int:
    """``workers`` as a positive int (``None``: one per core)."""
    if workers is None:
        return default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers <= 0:
        raise ValueError(f"workers={workers!r} must be a positive int (processes) or None (one per core)")
    return workers


def ordered_map(
    fn: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    workers: int,
    initializer: Callable[..., None],
    initargs: tuple = (),
) -> Iterator[Any]:
    """``fn(item)`` for each item, yielded in the order of ``items``, computed by ``workers`` processes.

    ``initializer(*initargs)`` runs once per worker (there it builds the env), after the worker has limited its
    threads to ``thread_share(workers)``; with ``workers=1`` everything runs in this process (its threads
    untouched). At most ``2 * workers`` items are in flight, so ``items`` may be endless: stop iterating (or close
    the generator) and the pool shuts down, cancelling what has not started.
    """
    if workers == 1:
        initializer(*initargs)
        try:
            for item in items:
                yield fn(item)
        finally:
            _release_worker_state()
        return
    context = multiprocessing.get_context(SPAWN)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_start_worker,
                               initargs=(os.getpid(), thread_share(workers), initializer, *initargs))  # fmt: skip
    pending: deque[Future] = deque()
    source = iter(items)
    try:
        for item in source:
            pending.append(pool.submit(fn, item))
            if len(pending) >= 2 * workers:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    except BrokenProcessPool as exc:
        raise RuntimeError(
            f"a worker process died ({exc}). Workers are spawned, so they import the main script: a script that "
            "collects or renders demos must do so under `if __name__ == '__main__':`; workers=1 runs in-process"
        ) from exc
    finally:
        for future in pending:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def _start_worker(parent: int, threads: int, initializer: Callable[..., None], *initargs: Any) -> None:
    """Die with the parent and keep to ``threads`` threads (``spark_gym.processes``), then run the real initializer.

    The kill signal follows the parent *thread* that started the worker: ``ordered_map`` must be driven by a thread
    that outlives its workers (the main thread, in every caller here)."""
    start_worker(parent, threads)
    initializer(*initargs)


_RELEASERS: list[Callable[[], None]] = []


def on_release(release: Callable[[], None]) -> None:
    """Register a clean-up for in-process (``workers=1``) runs, e.g. closing the worker's env."""
    _RELEASERS.append(release)


def _release_worker_state() -> None:
    while _RELEASERS:
        _RELEASERS.pop()()
