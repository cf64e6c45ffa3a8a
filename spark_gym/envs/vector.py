"""The registered tasks as vector envs, in this process (``"sync"``) or one spawned worker process per env
(``"async"``), built by the same ``gym.make_vec`` call so both modes give the same episodes, frame for frame.

Async workers follow :mod:`spark_gym.processes`: spawned (MuJoCo's EGL context hangs in a ``fork``-ed child of a
process that has rendered), killed with the parent (``PR_SET_PDEATHSIG``), and each keeps its torch / OpenMP /
llvmpipe threads to its share of the cores before its env is built. Workers only simulate and render: wrap the
vector env in ``SparkVectorObservationWrapper`` and the encoder runs once per step in this process, on the batch
of every env's frame.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from typing import Any, Literal

from spark_gym.processes import SPAWN, available_cores, start_worker, thread_share

Vectorization = Literal["sync", "async"]
VECTORIZATIONS: tuple[str, ...] = ("sync", "async")
EvalVectorization = Literal["auto", "sync", "async"]
EVAL_VECTORIZATIONS: tuple[str, ...] = ("auto", "sync", "async")
AUTO_ASYNC_MIN_STEPS = 200
"""``auto`` goes async from this many vector steps per evaluation: where async's extra process starts were paid
back on a quiet 2-core CPU (10 envs, 64 px: after 43 steps on Meta-World, at once on Kitchen, after 171 on DMC;
benchmarks/results/eval_speed.md)."""


def check_vectorization(value: Any, argument: str = "vectorization", modes: tuple[str, ...] = VECTORIZATIONS) -> str:
    """``value`` if it is one of ``modes``, else a ``ValueError`` naming ``argument`` and the modes."""
    if not isinstance(value, str) or value not in modes:
        listed = ", ".join(map(repr, modes))
        raise ValueError(f"{argument}={value!r} is not a vectorization mode; use one of {listed}")
    return value


def resolve_vectorization(
    vectorization: str, *, pixels: bool, vector_steps: int, workers: int | None = None
) -> Vectorization:
    """``"sync"`` or ``"async"`` for an evaluation; ``"auto"`` picks what was faster where it was measured.

    ``auto`` is async when the envs render (``pixels``), at least two of them can step at once (``workers``, default
    one per core) and the evaluation runs at least :data:`AUTO_ASYNC_MIN_STEPS` vector steps; sync otherwise. On a
    quiet 2-core CPU async was 1.26x (Meta-World), 1.66x (Kitchen) and 1.03x (DMC) faster in wall time over 200
    steps of 10 envs, and 0.34x for an oracle-state agent, which renders nothing (benchmarks/eval_speed.py).

    Args:
        vectorization: ``"auto"``, ``"sync"`` or ``"async"`` (the last two are returned as they are).
        pixels: whether the envs render frames.
        vector_steps: steps of the whole evaluation (batches x horizon).
        workers: envs allowed to step at once (``None``: one per core).
    """
    check_vectorization(vectorization, "vectorization", EVAL_VECTORIZATIONS)
    if vectorization != "auto":
        return vectorization  # type: ignore[return-value]
    parallel = available_cores() if workers is None else workers
    return "async" if pixels and parallel >= 2 and vector_steps >= AUTO_ASYNC_MIN_STEPS else "sync"


def make_vector_env(
    env_id: str,
    num_envs: int,
    *,
    vectorization: Vectorization = "sync",
    workers: int | None = None,
    render_pixels: bool = True,
    wrappers: Sequence[Callable[[Any], Any]] = (),
    **env_kwargs: Any,
) -> Any:
    """``num_envs`` copies of ``env_id`` as one ``gymnasium.vector.VectorEnv``.

    Args:
        env_id: a registered id (``SparkGym/...`` or any gymnasium id).
        num_envs: sub-envs (>= 1).
        vectorization: ``"sync"``: every env steps in this process, one after the other (``SyncVectorEnv``).
            ``"async"``: one spawned process per env (``AsyncVectorEnv``), stepped in parallel; it costs a
            process start per env (imports and the simulator, seconds each) when built. Build it in a thread that
            outlives it (the main thread): the workers are killed when that thread ends.
        workers: async only: at most this many envs step at once (gymnasium's ``max_concurrency``; default: one per
            core), and each worker keeps to ``cores // min(workers, num_envs)`` threads (at least 1).
        render_pixels: ``False`` switches every sub-env's renderer off (``PixelTaskEnv.render_pixels``: an all-zero
            frame), for callers that read the simulator's state only.
        wrappers: applied to each sub-env (in its own process when async); picklable when async.
        **env_kwargs: ``gym.make`` keyword arguments of each sub-env (``image_size``, ``camera`` or ``cameras``,
            ...); with ``cameras=[...]`` the batch has one uint8 (num_envs, S, S, 3) entry ``pixels/<camera>`` each.

    Raises:
        ValueError: an unknown ``vectorization``, ``num_envs`` < 1 or a bad ``workers``.
    """
    import gymnasium as gym

    check_vectorization(vectorization, "make_vector_env: vectorization")
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"make_vector_env: num_envs={num_envs!r} must be an int >= 1")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"make_vector_env: workers={workers!r} must be an int >= 1, or None for one per core")
    wrappers = [*([] if render_pixels else [_without_pixels]), *wrappers]
    if vectorization == "sync":
        return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync", wrappers=wrappers, **env_kwargs)
    running = min(available_cores() if workers is None else workers, num_envs)
    worker = functools.partial(_async_worker, parent=os.getpid(), threads=thread_share(running))
    vector_kwargs = {"context": SPAWN, "worker": worker, "max_concurrency": running if running < num_envs else None}
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="async", vector_kwargs=vector_kwargs,
                        wrappers=wrappers, **env_kwargs)  # fmt: skip


def _without_pixels(env: Any) -> Any:
    env.unwrapped.render_pixels = False
    return env


def _async_worker(
    index: int, env_fn: Callable[[], Any], pipe: Any, parent_pipe: Any, shared_memory: Any, error_queue: Any,
    autoreset_mode: Any, semaphore: Any, *, parent: int, threads: int,
) -> None:  # fmt: skip
    """gymnasium's own async worker, after the worker rules (die with ``parent``, keep to ``threads``): it runs
    first thing in the spawned process, before ``env_fn`` builds the simulator and its renderer."""
    from gymnasium.vector.async_vector_env import _async_worker as gymnasium_worker

    start_worker(parent, threads)
    gymnasium_worker(index, env_fn, pipe, parent_pipe, shared_memory, error_queue, autoreset_mode, semaphore)
