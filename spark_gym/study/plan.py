"""A study as a graph of tasks: demos per task, the post-training video, one post-training run per objective, then
one behaviour-cloning run per (condition, task, seed) and one probe per (condition, task).

Every task names what determines its result (``spec``, JSON) and the tasks whose results it reads; a rerun skips a
task whose result is on disk with the same spec and newer than its dependencies' (``tasks.finished``), so changing
the demos' render quality reruns the demos and every BC run and probe on them, and nothing else.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import Any

from .config import StudyConfig, cameras_for, protocol_for
from .launch import LaunchConfig, Resources, Task
from .steps import task_file
from .tables import BASELINE


def demos_key(env_id: str) -> str:
    return f"demos/{task_file(env_id)}"


def post_key(condition: str) -> str:
    return f"post/{condition}"


def _kind_suffix(kind: str) -> str:
    """A folder-safe name of a feature kind; empty for CLS, so CLS studies keep their keys."""
    return "" if kind == "cls" else "+" + kind.replace(":", "-")


def bc_key(condition: str, env_id: str, seed: int, kind: str = "cls") -> str:
    return f"bc/{condition}{_kind_suffix(kind)}/{task_file(env_id)}/seed-{seed}"


def probe_key(condition: str, env_id: str, kind: str = "cls") -> str:
    return f"probe/{condition}{_kind_suffix(kind)}/{task_file(env_id)}"


VIDEO_KEY = "video"


def study_tasks(cfg: StudyConfig, image_size: int) -> list[Task]:
    """The tasks of ``cfg``, each before the tasks that read its result."""
    launch: LaunchConfig = cfg.launch
    root = cfg.out_dir
    cpu = Resources(cpus=launch.demo_cpus)
    tasks: list[Task] = []
    protocols = {env_id: protocol_for(cfg, env_id, image_size) for env_id in cfg.tasks}
    for env_id, protocol in protocols.items():
        spec = {
            "task": env_id,
            "episodes": protocol.demos,
            "cameras": list(cameras_for(cfg, protocol)),
            "render_size": protocol.render_size,
            "render_quality": cfg.render_quality,
            "noise": cfg.demo_noise,
        }
        tasks.append(Task(root, demos_key(env_id), "demos", _json(spec), resources=cpu))

    trained = [c for c in cfg.conditions if c != BASELINE]
    if trained:
        post_deps: tuple[str, ...] = ()
        if not cfg.post.data:
            if cfg.post.video == "corpus":
                spec = {
                    "video": "corpus",
                    "tasks": list(cfg.tasks),
                    "image_size": image_size,
                    "corpus_tasks": cfg.post.corpus_tasks,
                    "corpus_episodes": cfg.post.corpus_episodes,
                }
                tasks.append(Task(root, VIDEO_KEY, "video", _json(spec), resources=cpu))
            else:
                (clip_size,) = {p.render_size for p in protocols.values()}  # one image_size: one render side
                spec = {"video": "demos", "tasks": list(cfg.tasks), "image_size": clip_size}
                deps = tuple(demos_key(t) for t in cfg.tasks)
                tasks.append(Task(root, VIDEO_KEY, "video", _json(spec), deps, resources=Resources()))
            post_deps = (VIDEO_KEY,)
        gpus = 1.0 if cfg.post.device == "cuda" else 0.0
        for condition in trained:
            spec = {"encoder": cfg.encoder, "objective": condition, "post": asdict(cfg.post), "image_size": image_size}
            tasks.append(
                Task(
                    root,
                    post_key(condition),
                    "post",
                    _json(spec),
                    post_deps,
                    Resources(cpus=launch.post_cpus, gpus=gpus),
                )
            )

    bc = Resources(cpus=launch.bc_cpus, gpus=launch.bc_gpus if cfg.device == "cuda" else 0.0)
    for condition in cfg.conditions:
        encoder_deps = () if condition == BASELINE else (post_key(condition),)
        for kind in cfg.features:
            for env_id, base in protocols.items():
                protocol = base.replace(features=kind)
                deps = (demos_key(env_id), *encoder_deps)
                encoder = cfg.encoder if condition == BASELINE else None  # None: the post-training task's result
                fused = protocol.camera_mode == "fuse" and len(cameras_for(cfg, protocol)) > 1
                for seed in protocol.seeds:
                    spec = {
                        "condition": condition,
                        "task": env_id,
                        "seed": seed,
                        "encoder": encoder,
                        "protocol": protocol_spec(protocol.replace(seeds=(seed,))),
                        # One fused policy sees every camera; otherwise one policy per camera.
                        "cameras": [None] if fused else list(cameras_for(cfg, protocol)),
                        "num_envs": cfg.num_envs,
                        "device": cfg.device,
                    }
                    tasks.append(Task(root, bc_key(condition, env_id, seed, kind), "bc", _json(spec), deps, bc))
                if cfg.probe:
                    spec = {
                        "condition": condition,
                        "task": env_id,
                        "encoder": encoder,
                        "camera": cameras_for(cfg, protocol)[0],
                        "render_size": protocol.render_size,
                        "centre_crop": protocol.centre_crop,
                        "device": cfg.device,
                    }
                    if kind != "cls":
                        spec["features"] = kind
                    tasks.append(Task(root, probe_key(condition, env_id, kind), "probe", _json(spec), deps, bc))
    return tasks


# BCProtocol fields added with feature kinds and camera fusion: left out of a task's spec at their defaults, so a
# CLS study recorded before them still counts as finished (its specs compare equal).
_LATER_FIELDS = {"camera_mode": "average", "camera_fusion": "concat", "features": "cls", "neck": "auto",
                 "neck_flat_size": 2048, "cache_storage": "float32"}  # fmt: skip


def protocol_spec(protocol: Any) -> dict[str, Any]:
    """``asdict(protocol)`` without the later fields that hold their defaults (``_protocol`` restores them)."""
    fields = asdict(protocol)
    return {k: v for k, v in fields.items() if k not in _LATER_FIELDS or v != _LATER_FIELDS[k]}


def _json(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` as it reads back from JSON (tuples become lists), so a recorded spec compares equal."""
    return json.loads(json.dumps(spec))
