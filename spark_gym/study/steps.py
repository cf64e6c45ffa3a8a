"""The steps of a study, each reusing what an earlier (interrupted) run left: demos, training clips, post-training.

Every step writes atomically (demo files and clips are renamed into place, the trainer checkpoints and resumes), so
a study that is stopped and rerun continues where it was.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CLIP_FPS = 30.0
"""Frame rate recorded for rollout clips: one env step is one frame, so the trainer's offsets (4-96 frames at 30
fps) are 4-96 env steps."""


def task_file(env_id: str) -> str:
    """``SparkGym/Metaworld-drawer-open-v0`` -> ``Metaworld-drawer-open-v0``."""
    return env_id.split("/", 1)[-1]


def ensure_demos(
    env_id: str,
    folder: str | os.PathLike,
    *,
    episodes: int,
    image_size: int,
    camera: str | None = None,
    render_quality: str = "fast",
    noise: float = 0.1,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = True,
) -> Path:
    """A demo file of ``episodes`` expert demos of ``env_id`` with the view (camera, image_size) rendered in.

    Reuses ``<folder>/<task>.hdf5`` when it holds at least ``episodes`` demos rendered at ``render_quality`` (the
    evaluation envs render as the demos' file says); renders the view when missing.
    """
    from spark_gym.demos import collect_demos
    from spark_gym.demos.collect import default_path
    from spark_gym.demos.render import render_demos
    from spark_gym.demos.storage import DemoFile

    path = default_path(folder, env_id)
    if path.exists():
        with DemoFile(path) as demos:
            usable = len(demos) >= episodes and demos.meta.env_kwargs.get("render_quality", "fast") == render_quality
        if not usable:
            path.unlink()
    if not path.exists():
        collect_demos(env_id, episodes=episodes, out=path, seed=seed, noise=noise, image_size=image_size,
                      camera=camera, render_quality=render_quality, workers=workers, progress=progress)  # fmt: skip
    with DemoFile(path) as demos:
        view = (camera or demos.meta.camera, image_size)
        stored = view in demos.views
    if not stored:
        render_demos(path, camera=view[0], size=image_size, workers=workers, progress=progress)
    return path


def write_clips(demo_paths: Sequence[str | os.PathLike], out: str | os.PathLike, *, image_size: int,
                camera: str | None = None) -> Path:  # fmt: skip
    """One ``.npz`` clip per demo episode (uint8 (T+1, S, S, 3) under ``frames``, ``fps``) in ``out``: the video a
    post-training run reads. Existing clips are kept."""
    from spark_gym.demos.storage import DemoFile

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    for demo_path in demo_paths:
        with DemoFile(demo_path) as demos:
            view = (camera or demos.meta.camera, image_size)
            if view not in demos.views:
                raise ValueError(f"{str(demo_path)!r} stores no frames for view {view}; render them first")
            name = task_file(demos.meta.env_id)
            for i in range(len(demos)):
                target = folder / f"{name}-{i:03d}.npz"
                if target.exists():
                    continue
                frames = demos.episode(i, pixels=[view]).pixels[view]
                staging = folder / f".{target.stem}.{os.getpid()}.tmp.npz"
                np.savez(staging, frames=frames, fps=np.float64(CLIP_FPS))
                os.replace(staging, target)
    return folder


@dataclass
class PostTraining:
    """How every condition of a study post-trains its encoder (the objective is the condition).

    Attributes:
        steps: optimizer steps.
        epochs: passes over the video's clips instead of ``steps`` (``SparkConfig.epochs``; the paper: 50).
        batch_size: pairs per step.
        lr: base learning rate for 256 pairs (the run uses lr * batch_size / 256).
        warmup_steps: linear warm-up.
        decoder_width, decoder_depth, decoder_heads: the decoder (the paper: 512, 8, 16).
        alpha, visible_ratio, trainable: SPARK's knobs the paper leaves open (``SparkLossConfig``).
        data: video for post-training; when given, ``video`` is ignored.
        video: without ``data``: ``"corpus"``, rollouts of the registered tasks that are *not* paper tasks, in the
            study tasks' suites (``spark_gym.demos.corpus``): the same visual world with the paper tasks held out,
            as Kinetics holds no robot task; or ``"demos"``, the frames of the study's own demos (the target tasks'
            rollouts, a second, easier condition).
        corpus_tasks: with ``video="corpus"``, use this many non-paper tasks, evenly spaced through the registry
            (``None``: all of them).
        corpus_episodes: clips per corpus task.
        device: ``cpu`` or ``cuda``.
        precision: ``fp32`` or ``bf16``.
    """

    steps: int = 300
    epochs: float | None = None
    batch_size: int = 32
    lr: float = 1.5e-3
    warmup_steps: int = 30
    decoder_width: int = 128
    decoder_depth: int = 2
    decoder_heads: int = 4
    alpha: float = 1.0
    visible_ratio: float = 0.1
    trainable: str = "all"
    data: tuple[str, ...] = ()
    video: str = "corpus"
    corpus_tasks: int | None = None
    corpus_episodes: int = 4
    device: str = "cpu"
    precision: str = "fp32"

    def __post_init__(self) -> None:
        if self.video not in VIDEOS:
            raise ValueError(f"PostTraining.video={self.video!r} is unknown; use one of {', '.join(map(repr, VIDEOS))}")
        if self.corpus_tasks is not None and self.corpus_tasks < 1:
            raise ValueError(f"PostTraining.corpus_tasks={self.corpus_tasks!r} must be >= 1, or None for all")


VIDEOS = ("corpus", "demos")


def ensure_corpus(tasks: Sequence[str], out: str | os.PathLike, cfg: PostTraining, *, image_size: int,
                  workers: int | None = None, progress: bool = True) -> Path:  # fmt: skip
    """The post-training video of ``video="corpus"``: rollouts of the non-paper tasks of ``tasks``' suites."""
    from spark_gym.demos.corpus import CorpusConfig, build_corpus, corpus_tasks
    from spark_gym.demos.parallel import check_workers
    from spark_gym.envs.registration import ENV_TABLE

    suites = tuple(dict.fromkeys(row.suite for row in ENV_TABLE if row.env_id in tasks))
    chosen = corpus_tasks(suites)
    if cfg.corpus_tasks is not None and cfg.corpus_tasks < len(chosen):
        step = len(chosen) / cfg.corpus_tasks
        chosen = [chosen[int(i * step)] for i in range(cfg.corpus_tasks)]
    corpus = CorpusConfig(out=str(out), suites=suites, image_size=image_size, episodes_per_task=cfg.corpus_episodes,
                          workers=check_workers(workers), tasks=tuple(chosen))  # fmt: skip
    return build_corpus(corpus, progress=progress)


def post_train(encoder: str, objective: str, data: Sequence[str], out: str | os.PathLike, cfg: PostTraining, *,
               image_size: int, seed: int = 0, progress: bool = True) -> tuple[Path, list[dict[str, Any]]]:  # fmt: skip
    """Post-train ``encoder`` with ``objective`` on ``data`` into ``out`` (resumes; a finished run is reused).

    Returns:
        (the adapted encoder's directory, the training history).
    """
    from spark_gym.trainer import SparkConfig, SparkLossConfig, train
    from spark_gym.trainer.data import PairSampling

    run = SparkConfig(
        encoder=encoder,
        objective=objective,
        data=list(data),
        out_dir=str(out),
        sampling=PairSampling(image_size=image_size),
        loss=SparkLossConfig(
            decoder_width=cfg.decoder_width,
            decoder_depth=cfg.decoder_depth,
            decoder_heads=cfg.decoder_heads,
            alpha=cfg.alpha,
            visible_ratio=cfg.visible_ratio,
            trainable=cfg.trainable,
        ),
        batch_size=cfg.batch_size,
        steps=cfg.steps,
        epochs=cfg.epochs,
        lr=cfg.lr,
        warmup_steps=cfg.warmup_steps if cfg.epochs else min(cfg.warmup_steps, cfg.steps - 1),
        device=cfg.device,
        precision=cfg.precision,
        seed=seed,
        save_every=500 if cfg.epochs else max(50, cfg.steps // 4),
        log_every=10 if cfg.epochs else max(1, min(10, cfg.steps // 10)),
        progress=progress,
    )
    result = train(run)
    return result.encoder_dir, result.history
