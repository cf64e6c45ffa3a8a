"""Worker processes the library starts: spawned, killed with their parent, each on its share of the cores.

Rules every worker follows (demo collection and rendering in ``spark_gym.demos.parallel``, async vector envs in
``spark_gym.envs.vector``):

* **Spawned, never forked** (``SPAWN``): MuJoCo's EGL context hangs forever in a ``fork``-ed child of a process that
  has rendered, and hung workers outlive their parent.
* **Killed with the parent** (:func:`die_with_parent`, Linux ``PR_SET_PDEATHSIG``): a ``kill -9`` of the parent
  leaves no worker behind.
* **Its share of the cores** (:func:`thread_share`, :func:`limit_threads`): N workers that each start one thread per
  core (torch's and OpenMP's default, Mesa's llvmpipe rasteriser too) oversubscribe the CPU, and torch's threads
  then wait on each other (forwards ran 10-30x slower here). Each worker sets its pools to ``cores // workers``
  (at least 1) before torch, OpenMP or the renderer start them.

This module imports nothing of spark_gym and nothing outside the standard library (torch only if already loaded).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys

SPAWN = "spawn"
"""The ``multiprocessing`` start method of every worker."""
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "LP_NUM_THREADS")
"""Environment variables that size thread pools when their library loads: OpenMP (torch's intra-op pool), MKL,
OpenBLAS, and Mesa's llvmpipe (the CPU renderer behind EGL / OSMesa here)."""


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` where that is unknown)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def thread_share(workers: int, cores: int | None = None) -> int:
    """Threads per worker when ``workers`` processes run at once: ``cores // workers``, at least 1.

    Args:
        workers: processes running side by side (>= 1).
        cores: cores to share (default: :func:`available_cores`).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"thread_share: workers={workers!r} must be an int >= 1")
    return max(1, (available_cores() if cores is None else cores) // workers)


def limit_threads(threads: int) -> None:
    """Size this process's thread pools to ``threads``: the :data:`THREAD_VARIABLES` (read by libraries loaded
    from now on: torch, MuJoCo's renderer) and, when torch is already loaded, ``torch.set_num_threads``.

    Call it first thing in a worker. Pools started before (numpy's OpenBLAS, loaded while the worker unpickles its
    task) keep their size; they run only large matrix products, which the simulators do not.
    """
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"limit_threads: threads={threads!r} must be an int >= 1")
    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)


def die_with_parent(parent: int) -> bool:
    """Have the kernel SIGKILL this process when ``parent`` exits (Linux); ``False`` where unsupported.

    The signal follows the parent *thread* that started the worker: a pool or vector env must be driven by a thread
    that outlives its workers (the main thread, in every caller here).
    """
    name = ctypes.util.find_library("c")
    prctl = getattr(ctypes.CDLL(name), "prctl", None) if name else None
    if prctl is None or prctl(1, int(signal.SIGKILL), 0, 0, 0) != 0:  # 1 = PR_SET_PDEATHSIG
        return False
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)
    return True


def check_not_bootstrapping(what: str) -> None:
    """Raise ``RuntimeError`` if this is a spawned worker still importing the parent's main script.

    A spawned worker re-runs the top level of the script that started it; a script that calls the library there,
    outside ``if __name__ == "__main__":``, would redo its whole job in every worker before multiprocessing itself
    refused the nested start. Entry points that start workers (``run_bc``, ``evaluate_agent``, ``collect_demos``,
    ``run_study``) call this first, so the worker stops at once with the fix.
    """
    import multiprocessing.process

    if getattr(multiprocessing.process.current_process(), "_inheriting", False):
        raise RuntimeError(
            f"{what} was called while a spawned worker process imported your script's main module: put the call "
            'under `if __name__ == "__main__":` (spark_gym starts rendering and evaluation workers with spawn)'
        )


def start_worker(parent: int, threads: int) -> None:
    """What every worker runs before its own work: die with ``parent``, then keep to ``threads`` threads."""
    die_with_parent(parent)
    limit_threads(threads)
