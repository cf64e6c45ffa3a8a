"""Collect expert demonstrations into a demo file: ``collect_demos`` (``spark-gym demos collect``).

Attempt ``i`` resets the env with ``seed + i`` (the expert's noise is seeded alike), so a file's episodes
do not depend on how many worker processes ran them. Where the task defines success (Meta-World, Kitchen)
only episodes successful at their final step (CortexBench's criterion) are kept, the first ``episodes`` of
them in attempt order, and the file records how many were tried; DMC has no success, so every episode
counts (``score`` = return / 1000). Simulator states are always stored; pixels only when asked for, since
``render_demos`` re-renders any camera and size from the states.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .parallel import check_workers, on_release, ordered_map
from .storage import DemoMeta, Episode, library_versions
from .writer import DemoWriter, check_writable_target

ATTEMPTS_FACTOR = 4
"""By default, give up once ``ATTEMPTS_FACTOR * episodes`` attempts have not produced enough successes."""
HOPELESS_AFTER = 20
"""Give up at once if this many attempts in a row from the start all failed."""


def resolve_env_id(env: Any) -> str:
    """A registered ``SparkGym/*`` id; raises ValueError with close matches for anything else."""
    from ..envs import ENV_IDS
    from ..envs.base import unknown_name

    if not isinstance(env, str):
        raise TypeError(f"env={env!r} must be a registered id (str), e.g. 'SparkGym/Metaworld-assembly-v0'")
    if env in ENV_IDS:
        return env
    if f"SparkGym/{env}" in ENV_IDS:
        raise ValueError(f"env={env!r} is missing its namespace: env='SparkGym/{env}'")
    raise unknown_name("registered spark-gym env id (spark-gym envs lists them)", env, ENV_IDS, "env")


def default_path(out: str | os.PathLike, env_id: str) -> Path:
    """``out`` itself if it names an ``.hdf5``/``.h5`` file, else ``out/<id without namespace>.hdf5``."""
    out = Path(out)
    if out.suffix in (".hdf5", ".h5"):
        return out
    return out / f"{env_id.split('/', 1)[-1]}.hdf5"


def check_positive_int(value: Any, argument: str, unit: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{argument}={value!r} must be a positive int ({unit})")
    return int(value)


def record_episode(env: Any, seed: int, act: Any, *, pixels: bool = False) -> Episode:
    """Run one episode from ``env.reset(seed=seed)``, taking ``act(t)`` at step ``t``, and record it.

    Args:
        env: a registered env as ``gym.make`` returns it (its time limit ends the episode).
        seed: the reset seed.
        act: step index -> action, float32 (A,); the episode ends early if it returns ``None``.
        pixels: keep the live frames (at the env's image size, one view per observed camera: ``camera_names``).

    Returns:
        The :class:`~spark_gym.demos.storage.Episode`, with simulator states and model state.
    """
    unwrapped = env.unwrapped
    rendering, unwrapped.render_pixels = unwrapped.render_pixels, pixels
    try:
        obs, info = env.reset(seed=int(seed))
        sim_states, states = [unwrapped.get_sim_state()], [np.asarray(info["state"], np.float64)]
        model_state = unwrapped.get_model_state()
        proprio = [obs["proprio"]] if "proprio" in obs else None
        keys = unwrapped.pixel_keys  # camera -> observation key
        frames = {camera: [obs[key]] for camera, key in keys.items()} if pixels else None
        actions, rewards, successes = [], [], []
        terminated = truncated = False
        score = None
        for t in itertools.count():
            action = act(t)
            if action is None:
                break
            action = np.asarray(action, np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            actions.append(action)
            rewards.append(float(reward))
            successes.append(bool(info.get("success", False)))
            sim_states.append(unwrapped.get_sim_state())
            states.append(np.asarray(info["state"], np.float64))
            if proprio is not None:
                proprio.append(obs["proprio"])
            if frames is not None:
                for camera, key in keys.items():
                    frames[camera].append(obs[key])
            if terminated or truncated:
                score = info.get("score")
                break
    finally:
        unwrapped.render_pixels = rendering
    T = len(actions)
    has_success = unwrapped.suite != "DeepMind Control"
    episode = Episode(
        seed=int(seed),
        actions=np.asarray(actions, np.float32).reshape(T, *env.action_space.shape),
        rewards=np.asarray(rewards, np.float64),
        states=np.stack(states),
        proprio=np.stack(proprio).astype(np.float32) if proprio else np.zeros((T + 1, 0), np.float32),
        successes=np.asarray(successes, bool) if has_success else None,
        sim_states=np.stack(sim_states),
        model_state=model_state,
        terminated=bool(terminated),
        truncated=bool(truncated),
        score=None if score is None else float(score),
    )
    for camera, camera_frames in (frames or {}).items():
        episode.pixels[(camera, unwrapped.image_size)] = np.stack(camera_frames)
    return episode


def expert_episode(env: Any, expert: Any, seed: int, *, pixels: bool = False) -> Episode:
    """One episode of ``expert`` (see ``make_expert``) from ``reset(seed=seed)``; its noise is seeded with ``seed``."""

    def act(t: int) -> np.ndarray:
        if t == 0:
            expert.reset()  # after env.reset, as Expert asks
        return expert.act()

    expert.rng = np.random.default_rng(int(seed))
    return record_episode(env, seed, act, pixels=pixels)


def replay_episode(env: Any, episode: Episode, *, pixels: bool = False) -> Episode:
    """Replay ``episode.actions`` from ``reset(seed=episode.seed)`` and record what happens.

    The simulators are deterministic, so the replay equals the stored episode (states, rewards, success).
    """
    actions = episode.actions
    return record_episode(env, episode.seed, lambda t: actions[t] if t < len(actions) else None, pixels=pixels)


# -- worker side ---------------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(env_id: str, env_kwargs: dict[str, Any], noise: float, pixels: bool) -> None:
    import gymnasium as gym

    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)

    from .experts import make_expert

    env = gym.make(env_id, **env_kwargs)
    _WORKER.update(env=env, expert=make_expert(env.unwrapped, noise=noise), pixels=pixels)
    on_release(_close_worker)


def _close_worker() -> None:
    env = _WORKER.pop("env", None)
    _WORKER.clear()
    if env is not None:
        env.close()


def _run_attempt(seed: int) -> Episode:
    return expert_episode(_WORKER["env"], _WORKER["expert"], seed, pixels=_WORKER["pixels"])


# -- driver --------------------------------------------------------------------------------------
def collect_demos(
    env: str,
    *,
    episodes: int = 25,
    out: str | os.PathLike = "demos",
    seed: int = 0,
    noise: float = 0.0,
    image_size: int = 224,
    camera: str | None = None,
    cameras: Sequence[str] | None = None,
    render_quality: str = "fast",
    pixels: bool = False,
    workers: int | None = None,
    max_attempts: int | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> Path:
    """Collect ``episodes`` expert demos of ``env`` into one demo file; returns its path.

    Args:
        env: a registered id, e.g. ``"SparkGym/Metaworld-assembly-v0"``.
        episodes: demos to keep (> 0): successful ones where the task has success.
        out: a folder (the file is ``<out>/<id without namespace>.hdf5``) or an ``.hdf5`` path.
        seed: attempt ``i`` resets with ``seed + i``.
        noise: Gaussian action noise of the expert (std, >= 0, in the expert's action units: ``Expert.noise_scale``).
        image_size, camera, render_quality: the env's (recorded in the file; frames only with ``pixels``).
        cameras: several cameras instead of ``camera``: the env is made with ``cameras=[...]`` (recorded so in
            ``env_kwargs``), ``pixels`` stores a view per camera and ``render_demos`` renders them all by default.
        pixels: also store the live frames (otherwise render later with ``render_demos``).
        workers: processes (> 0); ``None``: one per core. Each runs its own simulator.
        max_attempts: give up after this many attempts (default ``ATTEMPTS_FACTOR * episodes``).
        overwrite: replace an existing demo file.
        progress: show a progress bar.

    Raises:
        ValueError: bad arguments (unknown env id, episodes <= 0, unwritable output, unknown camera...).
        RuntimeError: the expert succeeds too rarely to reach ``episodes`` within ``max_attempts``.
    """
    from spark_gym.processes import check_not_bootstrapping

    from ..envs.base import check_cameras

    check_not_bootstrapping("collect_demos")
    env_id = resolve_env_id(env)
    episodes = check_positive_int(episodes, "episodes", "demos to keep, e.g. 25")
    workers = check_workers(workers)
    max_attempts = ATTEMPTS_FACTOR * episodes if max_attempts is None else max_attempts
    max_attempts = check_positive_int(max_attempts, "max_attempts", f"episodes to try, >= episodes={episodes}")
    if max_attempts < episodes:
        raise ValueError(f"max_attempts={max_attempts} must be >= episodes={episodes}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r} must be an int >= 0 (attempt i resets with seed + i)")
    names = check_cameras("collect_demos", camera, cameras)
    path = check_writable_target(default_path(out, env_id), overwrite=overwrite)
    kwargs: dict[str, Any] = {"image_size": image_size, "render_quality": render_quality}
    if camera is not None:
        kwargs["camera"] = camera
    if names is not None:
        kwargs["cameras"] = list(names)
    expert_name, observed, suite = _check_task(env_id, kwargs, noise)
    if names is None:
        kwargs["camera"] = observed[0]  # the default camera resolved, so the file names its view
    has_success = suite != "DeepMind Control"
    seeds = (int(seed) + i for i in range(max_attempts))
    results = ordered_map(
        _run_attempt, seeds, workers=workers, initializer=_init_worker, initargs=(env_id, kwargs, noise, pixels)
    )
    with DemoWriter(path, overwrite=overwrite) as writer:
        kept, tried = _keep_demos(results, writer, episodes, has_success=has_success, progress=progress,
                                  env_id=env_id)  # fmt: skip
        if kept < episodes:
            raise RuntimeError(
                f"{expert_name} on {env_id} succeeded in {kept} of {tried} episodes ({kept / tried:.0%}), short of "
                f"episodes={episodes}: the expert is failing on this task. Try noise=0 (now {noise}), or allow more "
                f"attempts (max_attempts={max_attempts}); nothing was written"
            )
        meta = DemoMeta(
            env_id=env_id,
            env_kwargs=kwargs,
            suite=suite,
            expert=expert_name,
            noise=float(noise),
            seed=int(seed),
            episodes_requested=episodes,
            episodes_tried=tried,
            has_success=has_success,
            versions=library_versions(),
        )
        return writer.close(meta)


def _check_task(env_id: str, env_kwargs: dict[str, Any], noise: float) -> tuple[str, tuple[str, ...], str]:
    """(expert class name, the env's observed cameras, its suite), from one env made here: bad kwargs, a missing
    suite or a task without an expert fail before any worker starts."""
    import gymnasium as gym

    from .experts import make_expert

    probe = gym.make(env_id, **env_kwargs)
    try:
        expert_name = type(make_expert(probe.unwrapped, noise=noise)).__name__
        return expert_name, tuple(probe.unwrapped.camera_names), probe.unwrapped.suite
    finally:
        probe.close()


def _keep_demos(
    results: Any, writer: DemoWriter, episodes: int, *, has_success: bool, progress: bool, env_id: str
) -> tuple[int, int]:
    """Add attempts in order (successful ones only, where the task has success) until ``episodes`` are kept, the
    attempts run out, or the first ``HOPELESS_AFTER`` all failed; close ``results``.

    Returns:
        (episodes kept, attempts tried).
    """
    from tqdm import tqdm

    tried = kept = 0
    with tqdm(total=episodes, desc=f"demos {env_id}", unit="demo", dynamic_ncols=True, disable=not progress) as bar:
        try:
            for episode in results:
                tried += 1
                if not has_success or episode.success:
                    writer.add(episode)
                    kept += 1
                bar.set_postfix_str(f"tried {tried}", refresh=False)
                bar.update(kept - bar.n)
                if kept == episodes:
                    break
                if has_success and kept == 0 and tried >= HOPELESS_AFTER:
                    break
        finally:
            results.close()
    return kept, tried
