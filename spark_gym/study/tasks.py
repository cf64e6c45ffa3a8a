"""Run one study task wherever a launcher put it, and keep its result: ``<root>/tasks/<key>.json``.

A task reads its dependencies' results from the same folder (a cluster shares it), writes its own atomically
when it succeeds, logs to ``<root>/logs/<key>.log``, and turns an exception into a returned traceback (the
scheduler retries and reports it).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .launch import Task
from .plan import VIDEO_KEY, demos_key, post_key

if TYPE_CHECKING:
    from .config import StudyConfig

LOG = logging.getLogger(__name__)


def read_result(root: str, key: str) -> dict[str, Any]:
    """The recorded result of the task ``key`` of the study in ``root``."""
    return json.loads((Path(root) / "tasks" / f"{key}.json").read_text())


def finished(task: Task) -> bool:
    """Whether ``task`` has a result on disk for the same spec, newer than its dependencies' and with its outputs
    still there (a rerun then skips it)."""
    path = task.result_path
    try:
        record = json.loads(path.read_text())
        stamp = path.stat().st_mtime_ns
        newer = all(stamp >= (Path(task.root) / "tasks" / f"{d}.json").stat().st_mtime_ns for d in task.deps)
    except (OSError, ValueError):
        return False
    return newer and record.get("spec") == task.spec and all(Path(p).exists() for p in record.get("outputs", []))


def run_task(cfg: StudyConfig, task: Task, threads: int | None, workers: int | None, progress: bool) -> dict:
    """Run ``task`` of the study ``cfg``; return its record (``error``: the traceback, when it raised).

    Args:
        threads: torch (and OpenMP) threads of this process for the task; ``None`` leaves them.
        workers: rendering processes of demo and corpus tasks (``None``: one per core).
        progress: progress bars in this process.
    """
    from contextlib import nullcontext

    from threadpoolctl import threadpool_limits

    if threads is not None:
        import torch

        torch.set_num_threads(threads)
        os.environ["OMP_NUM_THREADS"] = str(threads)  # for the processes it starts
    # numpy's BLAS too: the probe's ridge solve differs in its last bits between 1 and 2 threads.
    with threadpool_limits(threads) if threads is not None else nullcontext():
        return _run_logged(cfg, task, workers, progress, threads)


def _run_logged(cfg: StudyConfig, task: Task, workers: int | None, progress: bool, threads: int | None) -> dict:
    log = task.log_path
    log.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(log)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    package = logging.getLogger("spark_gym")
    package.addHandler(handler)
    level = package.level
    if package.getEffectiveLevel() > logging.INFO:
        package.setLevel(logging.INFO)  # the log file gets the status lines even where the console does not
    started = time.perf_counter()
    try:
        LOG.info("task %s on %s (pid %d), threads %s", task.key, socket.gethostname(), os.getpid(), threads)
        result = _KINDS[task.kind](cfg, task, workers=workers, progress=progress)
        record = {"key": task.key, "kind": task.kind, "spec": task.spec, "seconds": time.perf_counter() - started,
                  "host": socket.gethostname(), **result}  # fmt: skip
        _write(task.result_path, record)
        return record
    except Exception:
        error = traceback.format_exc()
        LOG.error("task %s failed:\n%s", task.key, error)
        return {"key": task.key, "error": error}
    finally:
        package.removeHandler(handler)
        package.setLevel(level)
        handler.close()


def _write(path: Path, record: dict[str, Any]) -> None:
    from spark_gym.files import staging_path

    path.parent.mkdir(parents=True, exist_ok=True)
    staging = staging_path(path)
    staging.write_text(json.dumps(record, indent=1))
    os.replace(staging, path)


def _demos(cfg: StudyConfig, task: Task, *, workers: int | None, progress: bool) -> dict[str, Any]:
    from .steps import ensure_demos

    spec = task.spec
    LOG.info("demos %s: %d expert demos (noise %s), %d px", spec["task"], spec["episodes"], spec["noise"],
             spec["render_size"])  # fmt: skip
    path = None
    for camera in spec["cameras"]:  # the first collects, the others render their view in
        path = ensure_demos(spec["task"], Path(cfg.out_dir) / "demos", episodes=spec["episodes"], camera=camera,
                            image_size=spec["render_size"], render_quality=spec["render_quality"], noise=spec["noise"],
                            workers=workers, progress=progress)  # fmt: skip
    return {"path": str(path), "outputs": [str(path)]}


def _video(cfg: StudyConfig, task: Task, *, workers: int | None, progress: bool) -> dict[str, Any]:
    from .steps import ensure_corpus, write_clips

    out = Path(cfg.out_dir)
    if task.spec["video"] == "corpus":
        folder = ensure_corpus(cfg.tasks, out / "corpus", cfg.post, image_size=task.spec["image_size"],
                               workers=workers, progress=progress)  # fmt: skip
    else:
        demos = [read_result(cfg.out_dir, demos_key(t))["path"] for t in task.spec["tasks"]]
        folder = write_clips(demos, out / "clips", image_size=task.spec["image_size"])
    return {"data": [str(folder)], "outputs": [str(folder)]}


def _post(cfg: StudyConfig, task: Task, *, workers: int | None, progress: bool) -> dict[str, Any]:
    from .steps import post_train

    spec = task.spec
    data = list(cfg.post.data) or read_result(cfg.out_dir, VIDEO_KEY)["data"]
    length = f"{cfg.post.epochs} epochs" if cfg.post.epochs else f"{cfg.post.steps} steps"
    LOG.info("post-training %s with %s: %s x %d pairs on %s", spec["encoder"], spec["objective"], length,
             cfg.post.batch_size, data)  # fmt: skip
    encoder_dir, history = post_train(spec["encoder"], spec["objective"], data,
                                      Path(cfg.out_dir) / "encoders" / spec["objective"], cfg.post,
                                      image_size=spec["image_size"], progress=progress)  # fmt: skip
    return {"encoder": str(encoder_dir), "history": history[-1:], "outputs": [str(encoder_dir)]}


def _encoder_spec(cfg: StudyConfig, task: Task) -> str:
    """The encoder a BC or probe task runs on: the given one, or its condition's post-trained one."""
    return task.spec["encoder"] or read_result(cfg.out_dir, post_key(task.spec["condition"]))["encoder"]


def _bc(cfg: StudyConfig, task: Task, *, workers: int | None, progress: bool) -> dict[str, Any]:
    from dataclasses import replace

    from spark_gym.bc import run_bc
    from spark_gym.encoders import load_encoder

    spec = task.spec
    demos = read_result(cfg.out_dir, demos_key(spec["task"]))["path"]
    encoder_spec = _encoder_spec(cfg, task)
    encoder = load_encoder(encoder_spec, device=spec["device"])
    protocol = _protocol(spec["protocol"])
    cameras = spec["cameras"]
    folder = Path(cfg.out_dir) / task.key  # bc/<condition>[+<kind>]/<task>/seed-<s>: one folder per feature kind
    results = []
    for camera in cameras:
        run = protocol if camera is None else replace(protocol, camera=camera)
        target = folder if len(cameras) == 1 else folder / str(camera)
        results.append(run_bc(demos, run, encoder=encoder, out_dir=target, num_envs=spec["num_envs"],
                              vectorization=cfg.vectorization, eval_workers=workers, device=spec["device"],
                              cache_dir=Path(cfg.out_dir) / "cache", progress=progress).to_dict())  # fmt: skip
    return {"encoder": encoder_spec, "results": results, "outputs": [str(folder)]}


def _probe(cfg: StudyConfig, task: Task, *, workers: int | None, progress: bool) -> dict[str, Any]:
    from spark_gym.encoders import load_encoder
    from spark_gym.probe import probe_demos

    spec = task.spec
    demos = read_result(cfg.out_dir, demos_key(spec["task"]))["path"]
    encoder_spec = _encoder_spec(cfg, task)
    encoder = load_encoder(encoder_spec, device=spec["device"])
    # The encoder BC evaluated, on the frames BC trained on.
    viewer = encoder if spec["centre_crop"] is None else encoder.with_centre_crop(spec["centre_crop"])
    (res,) = probe_demos(demos, [viewer], camera=spec["camera"], image_size=spec["render_size"],
                         cache_dir=Path(cfg.out_dir) / "cache", features=spec.get("features", "cls"))  # fmt: skip
    return {"probe": {"condition": spec["condition"], **res.to_dict(), "encoder": encoder_spec}}


def _protocol(fields: dict[str, Any]) -> Any:
    """A ``BCProtocol`` from its recorded fields (lists back to the tuples it holds)."""
    from spark_gym.bc import BCProtocol

    return BCProtocol(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


_KINDS = {"demos": _demos, "video": _video, "post": _post, "bc": _bc, "probe": _probe}
