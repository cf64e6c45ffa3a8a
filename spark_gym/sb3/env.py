"""``make_sb3_env``: registered SparkGym tasks as a monitored SB3 VecEnv of encoder features."""

from __future__ import annotations

import difflib
import functools
import os
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from spark_gym.wrappers import AUTO, check_options

from .vec_env import SparkVecEnvWrapper

VEC_ENVS = ("dummy", "subproc")


def _make_env(env_id: str, **env_kwargs: Any) -> gym.Env:
    """Build one env; runs in the worker, which (spawned) must import spark_gym to see its ids."""
    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)

    return gym.make(env_id, **env_kwargs)


def make_sb3_env(
    env_id: str,
    n_envs: int = 1,
    *,
    encoder: str | os.PathLike[str] | Any,
    vec_env: str = "dummy",
    seed: int | None = None,
    frame_stack: int = 1,
    fusion: str = "concat",
    pixel_key: str | list[str] | None = None,
    proprio_key: str | None = AUTO,
    device: str | None = None,
    dtype: str = "float32",
    features: str = "cls",
    camera_fusion: str = "concat",
    monitor_dir: str | None = None,
    monitor_kwargs: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> SparkVecEnvWrapper:
    """``n_envs`` copies of a registered env, each in a ``Monitor``, behind one :class:`SparkVecEnvWrapper`.

    The encoder lives in this process only; ``"subproc"`` workers simulate and render. They start with
    the ``spawn`` method, because EGL hangs in the first GL call of a forked worker whose parent has
    rendered, so a script using them needs an ``if __name__ == "__main__":`` guard.

    Args:
        env_id: a registered id, e.g. ``"SparkGym/Metaworld-reach-v0"`` or ``"SparkGym/DMC-reacher-easy-v0"``.
        n_envs: number of sub-envs (>= 1).
        encoder: encoder spec or loaded ``SparkEncoder`` (see :class:`SparkVecEnvWrapper`).
        vec_env: ``"dummy"`` (all envs in this process; SB3's default and on few cores usually the
            fastest) or ``"subproc"`` (one spawned process per env).
        seed: sub-env ``i`` is seeded with ``seed + i`` at the first reset (``None``: unseeded).
        frame_stack, fusion, pixel_key, proprio_key, device, dtype, features, camera_fusion: see
            :class:`SparkVecEnvWrapper`.
        monitor_dir: folder for the ``Monitor`` CSV logs (``None``: none written).
        monitor_kwargs: passed to each ``Monitor``, e.g. ``dict(info_keywords=("success",))`` to log
            Meta-World's last-step success with each episode.
        **env_kwargs: passed to ``gym.make`` (``image_size``, ``camera`` or ``cameras``, ``max_episode_steps``, ...).

    Returns:
        The wrapped VecEnv: float32 observations (n_envs, frame_stack * D [+ P]).

    Example:
        >>> env = make_sb3_env("SparkGym/Metaworld-reach-v0", n_envs=2, encoder="vit-tiny-random", image_size=64)
        >>> env.reset().shape
        (2, 196)
    """
    if not isinstance(env_id, str):
        raise TypeError(f"make_sb3_env: env_id must be a registered id string, got {type(env_id).__name__}")
    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)

    if env_id not in gym.registry:
        ids = list(gym.registry)
        close = difflib.get_close_matches(env_id, ids, n=3, cutoff=0.6)
        hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise ValueError(f"make_sb3_env: env_id={env_id!r} is not registered.{hint} See `spark-gym envs` for the ids")
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"make_sb3_env: n_envs={n_envs!r} must be an int >= 1")
    if vec_env not in VEC_ENVS:
        raise ValueError(f"make_sb3_env: vec_env={vec_env!r} is unknown; use 'dummy' or 'subproc'")
    # Fail on bad options before any worker process starts.
    check_options(encoder, frame_stack, fusion, "flat", "make_sb3_env", features=features, camera_fusion=camera_fusion)
    venv = make_vec_env(
        functools.partial(_make_env, env_id),
        n_envs=n_envs,
        seed=seed,
        monitor_dir=monitor_dir,
        env_kwargs=env_kwargs,
        vec_env_cls=SubprocVecEnv if vec_env == "subproc" else DummyVecEnv,
        vec_env_kwargs={"start_method": "spawn"} if vec_env == "subproc" else None,
        monitor_kwargs=monitor_kwargs,
    )
    try:
        return SparkVecEnvWrapper(
            venv,
            encoder,
            pixel_key=pixel_key,
            proprio_key=proprio_key,
            frame_stack=frame_stack,
            fusion=fusion,
            device=device,
            dtype=dtype,
            features=features,
            camera_fusion=camera_fusion,
        )
    except BaseException:
        # Never leave worker processes (or EGL contexts) behind a failed construction.
        venv.close()
        raise
