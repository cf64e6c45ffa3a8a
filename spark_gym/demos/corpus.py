"""A sim-foundation corpus: rollout video of the registered tasks that are *not* the paper's 15, for pretraining.

The paper post-trains on Kinetics-400, which holds no robot task. Our offline analogue is the same visual world as the
benchmarks (Meta-World's Sawyer table, DeepMind Control's bodies) with every paper task held out: the other 45
Meta-World tasks and the other 23 DMC tasks, seen from several cameras, driven by the scripted experts (with action
noise of several sizes) and by smoothed random actions. Franka Kitchen has no registered task besides the paper's
five, so it contributes nothing.

Clip ``i`` of a task resets with ``seed + i`` and is a pure function of it, so a corpus is reproducible and an
interrupted build resumes: every clip is written atomically as ``<out>/<task>-<camera>-<i>.npz`` (uint8 (T+1, S, S, 3)
under ``frames``, and ``fps``), which the trainer reads as frame arrays.

Example:
    >>> build_corpus(CorpusConfig(out="runs/corpus", episodes_per_task=8))
    PosixPath('runs/corpus')
    >>> SparkConfig(encoder="vit-mini-random", objective="mae", data=["runs/corpus"])
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..files import remove_stale_staging, staging_path
from .parallel import check_workers, on_release, ordered_map

__all__ = ["CorpusConfig", "build_corpus", "corpus_tasks"]

LOG = logging.getLogger(__name__)

CLIP_FPS = 30.0
"""One env step is one frame, as in the study's rollout clips."""


@dataclass
class CorpusConfig:
    """What goes into a corpus (defaults: ~46k frames at 64 px, ~10 min on one core)."""

    out: str = "runs/sim-corpus"
    """Folder of the clips and ``corpus.json``."""
    suites: tuple[str, ...] = ("Meta-World", "DMC")
    """Suites whose non-paper tasks are rolled out."""
    tasks: tuple[str, ...] = ()
    """A subset of those tasks (registered ids); empty: all of them. Paper tasks are refused."""
    image_size: int = 64
    """Square frame side, pixels."""
    episodes_per_task: int = 8
    """Clips per task; clip i uses camera i mod len(cameras)."""
    steps: int = 120
    """Env steps per clip (the clip holds steps + 1 frames)."""
    metaworld_cameras: tuple[str, ...] = ("top_cap2", "corner", "corner3", "behindGripper")
    """Meta-World cameras, taken in turn (``top_cap2`` is the protocol's view)."""
    noise_levels: tuple[float, ...] = (0.1, 0.3, 0.6)
    """Expert action-noise stds (the experts' action units, ``Expert.noise_scale``), taken in turn by the expert
    clips."""
    random_every: int = 4
    """Every random_every-th clip of a task with an expert is smoothed random actions instead; tasks without an
    expert (the non-paper DMC tasks) are all random."""
    seed: int = 0
    """Clip i of every task resets with seed + i."""
    workers: int = 1
    """Processes, each with its own simulators."""
    render_quality: str = "fast"
    """The envs' render quality (``fast``: no shadows or reflections)."""


def corpus_tasks(suites: tuple[str, ...]) -> list[str]:
    """The registered ids of ``suites`` that are not paper tasks, in registry order."""
    from ..envs.registration import ENV_TABLE

    known = sorted({info.suite for info in ENV_TABLE})
    unknown = [s for s in suites if s not in known]
    if unknown:
        raise ValueError(f"suites={list(suites)!r}: {unknown} unknown; use some of {known}")
    return [info.env_id for info in ENV_TABLE if info.suite in suites and not info.paper]


def _policy(cfg: CorpusConfig, has_expert: bool, index: int) -> tuple[str, float]:
    """("expert", noise) or ("random", 0.0) for clip ``index``."""
    if not has_expert or (cfg.random_every > 0 and index % cfg.random_every == cfg.random_every - 1):
        return "random", 0.0
    expert_clips = index - (index // cfg.random_every if cfg.random_every > 0 else 0)
    return "expert", cfg.noise_levels[expert_clips % len(cfg.noise_levels)]


def _cameras(cfg: CorpusConfig, env_id: str) -> tuple[str | None, ...]:
    return cfg.metaworld_cameras if "/Metaworld-" in env_id else (None,)


# -- worker side ---------------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(cfg_dict: dict[str, Any]) -> None:
    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)

    _WORKER.update(cfg=CorpusConfig(**cfg_dict), envs={})
    on_release(_close_worker)


def _close_worker() -> None:
    for env in _WORKER.get("envs", {}).values():
        env.close()
    _WORKER.clear()


def _env(env_id: str, camera: str | None) -> Any:
    import gymnasium as gym

    cfg: CorpusConfig = _WORKER["cfg"]
    key = (env_id, camera)
    if any(cached != env_id for cached, _ in _WORKER["envs"]):
        # One task's simulators at a time: a renderer per (task, camera) for every task exhausts the worker.
        for env in _WORKER["envs"].values():
            env.close()
        _WORKER["envs"].clear()
    if key not in _WORKER["envs"]:
        kwargs: dict[str, Any] = {"image_size": cfg.image_size, "render_quality": cfg.render_quality}
        if camera is not None:
            kwargs["camera"] = camera
        _WORKER["envs"][key] = gym.make(env_id, **kwargs)
    return _WORKER["envs"][key]


def _smoothed_random(space: Any, rng: np.random.Generator) -> Any:
    """Random actions with momentum, so bodies travel instead of trembling in place."""
    state = {"a": np.zeros(space.shape)}

    def act(t: int) -> np.ndarray:
        state["a"] = 0.8 * state["a"] + 0.6 * rng.standard_normal(space.shape)
        return np.clip(state["a"], space.low, space.high).astype(np.float32)

    return act


def _rollout(item: tuple[str, int]) -> np.ndarray:
    """uint8 (T+1, S, S, 3): clip ``index`` of ``env_id``."""
    from .collect import record_episode
    from .experts import make_expert

    env_id, index = item
    cfg: CorpusConfig = _WORKER["cfg"]
    cameras = _cameras(cfg, env_id)
    env = _env(env_id, cameras[index % len(cameras)])
    seed = cfg.seed + index
    try:
        expert = make_expert(env.unwrapped, seed=seed)
    except (ValueError, FileNotFoundError):  # no expert for this task (the non-paper DMC ones)
        expert = None
    kind, noise = _policy(cfg, expert is not None, index)
    if kind == "expert":
        expert.noise = noise

        def act(t: int) -> np.ndarray | None:
            if t >= cfg.steps:
                return None
            if t == 0:
                expert.reset()
            return expert.act()
    else:
        step = _smoothed_random(env.action_space, np.random.default_rng([seed, 1]))

        def act(t: int) -> np.ndarray | None:
            return None if t >= cfg.steps else step(t)

    episode = record_episode(env, seed, act, pixels=True)
    return next(iter(episode.pixels.values()))


# -- driver --------------------------------------------------------------------------------------
def _clip_path(out: Path, env_id: str, camera: str | None, index: int) -> Path:
    return out / f"{env_id.split('/', 1)[-1]}-{camera or 'cam0'}-{index:03d}.npz"


def build_corpus(cfg: CorpusConfig, *, progress: bool = False) -> Path:
    """Roll out every non-paper task of ``cfg.suites`` into ``cfg.out``; clips already there are kept.

    Returns:
        The corpus folder (``SparkConfig.data=[str(folder)]`` trains on it); ``corpus.json`` in it records the
        config, the tasks, the held-out paper tasks and the frame count.
    """
    from ..envs.registration import ENV_TABLE

    if cfg.image_size < 16 or cfg.episodes_per_task < 1 or cfg.steps < 1:
        raise ValueError(
            f"CorpusConfig: image_size={cfg.image_size} must be >= 16, episodes_per_task={cfg.episodes_per_task} "
            f"and steps={cfg.steps} >= 1"
        )
    if not cfg.noise_levels or any(n < 0 for n in cfg.noise_levels):
        raise ValueError(f"CorpusConfig.noise_levels={cfg.noise_levels!r} must be non-empty and >= 0")
    workers = check_workers(cfg.workers)
    tasks = corpus_tasks(cfg.suites)
    if cfg.tasks:
        outside = [t for t in cfg.tasks if t not in tasks]
        if outside:
            raise ValueError(
                f"CorpusConfig.tasks: {outside} are not non-paper tasks of {list(cfg.suites)}; the corpus holds the "
                "paper tasks out (see corpus_tasks)"
            )
        tasks = list(cfg.tasks)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    items, paths = [], []
    for env_id in tasks:
        cameras = _cameras(cfg, env_id)
        for i in range(cfg.episodes_per_task):
            path = _clip_path(out, env_id, cameras[i % len(cameras)], i)
            if not path.exists():
                items.append((env_id, i))
                paths.append(path)
    bar = None
    if progress and items:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc="corpus", unit="clip")
    cfg_dict = asdict(cfg)
    for path, frames in zip(paths, ordered_map(_rollout, items, workers=workers, initializer=_init_worker,
                                               initargs=(cfg_dict,)), strict=True):  # fmt: skip
        remove_stale_staging(path, ".tmp.npz")  # a killed build's half-written clip
        staging = staging_path(path, ".tmp.npz")
        np.savez(staging, frames=frames, fps=np.float64(CLIP_FPS))
        os.replace(staging, path)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    held_out = [info.env_id for info in ENV_TABLE if info.paper]
    from spark_gym.trainer.data import FrameArrays

    # Headers only: np.load of an .npz inflates each whole clip just to read its length.
    clips = FrameArrays(out)
    frames_total = sum(clips.num_frames(i) for i in range(len(clips)))
    manifest = {**cfg_dict, "held_out": held_out, "tasks": tasks, "clips": len(clips),
                "frames": frames_total}  # fmt: skip
    staging = out / f".corpus.{os.getpid()}.json"
    staging.write_text(json.dumps(manifest, indent=1))
    os.replace(staging, out / "corpus.json")
    LOG.info("corpus %s: %d clips, %d frames, %d tasks", out, manifest["clips"], frames_total, len(tasks))
    return out
