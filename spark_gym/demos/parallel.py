"""Ordered parallel map over spawned worker processes (one simulator per process).

Workers are started with ``spawn``: MuJoCo's EGL context hangs forever in a ``fork``-ed child of a
process that has rendered, and hung workers outlive their parent. Each worker asks the kernel to kill it when its
parent dies (Linux ``PR_SET_PDEATHSIG``), so a ``kill -9`` of the parent leaves no worker (and so no resource
tracker, which exits when the last process holding its pipe is gone) behind.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import multiprocessing
import os
import signal
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any


def default_workers() -> int:
    """One worker per core this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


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

    ``initializer(*initargs)`` runs once per worker (there it builds the env); with ``workers=1`` everything
    runs in this process. At most ``2 * workers`` items are in flight, so ``items`` may be endless: stop
    iterating (or close the generator) and the pool shuts down, cancelling what has not started.
    """
    if workers == 1:
        initializer(*initargs)
        try:
            for item in items:
                yield fn(item)
        finally:
            _release_worker_state()
        return
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_start_worker,
                               initargs=(os.getpid(), initializer, *initargs))  # fmt: skip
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


def _start_worker(parent: int, initializer: Callable[..., None], *initargs: Any) -> None:
    """Die with the parent, then run the real initializer."""
    die_with_parent(parent)
    initializer(*initargs)


def die_with_parent(parent: int) -> bool:
    """Have the kernel SIGKILL this process when ``parent`` exits (Linux); ``False`` where unsupported.

    The signal follows the parent *thread* that started the worker: ``ordered_map`` must be driven by a thread
    that outlives its workers (the main thread, in every caller here).
    """
    name = ctypes.util.find_library("c")
    prctl = getattr(ctypes.CDLL(name), "prctl", None) if name else None
    if prctl is None or prctl(1, int(signal.SIGKILL), 0, 0, 0) != 0:  # 1 = PR_SET_PDEATHSIG
        return False
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)
    return True


_RELEASERS: list[Callable[[], None]] = []


def on_release(release: Callable[[], None]) -> None:
    """Register a clean-up for in-process (``workers=1``) runs, e.g. closing the worker's env."""
    _RELEASERS.append(release)


def _release_worker_state() -> None:
    while _RELEASERS:
        _RELEASERS.pop()()
