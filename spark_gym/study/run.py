"""A study: does post-training make an encoder better for control, measured the paper's way?

For each task: expert demos (states, with the evaluation view rendered in). For each post-training condition
(``spark``, ``mae``, ``siammae``): one post-training run of the encoder on video (by default rollouts of the
non-paper tasks of the same suites, the paper tasks held out as Kinetics holds no robot task; or the tasks' own
demo frames, ``post.video="demos"``; or the video given in ``post.data``). Then, for every (condition, task)
including the frozen ``baseline``, behaviour cloning on the frozen features over the same demos and seeds, plus
the ridge probe of the features against the true state. Results: ``results.json``, ``tables.md``, ``bars.png`` in
``out_dir``.
"""

from __future__ import annotations

import itertools
import json
import logging
import platform
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from .config import StudyConfig, cameras_for, protocol_for, row_label, suite_of
from .launch import Backend, GraphReport, LaunchConfig, LocalBackend, Task, run_graph
from .plan import bc_key, demos_key, post_key, probe_key, study_tasks
from .stats import record_intervals
from .steps import task_file
from .tables import BASELINE, bar_plot, results_markdown
from .tasks import finished, read_result, run_task

LOG = logging.getLogger(__name__)


def _machine() -> dict[str, Any]:
    import os

    import torch

    from spark_gym.demos.records import library_versions

    return {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "versions": library_versions(),
    }


class StudyTasksFailed(RuntimeError):
    """Some tasks of a study failed every attempt; ``record`` holds the results of the others (also written)."""

    def __init__(self, message: str, record: dict[str, Any]) -> None:
        super().__init__(message)
        self.record = record


def run_study(cfg: StudyConfig) -> dict[str, Any]:
    """Run (or continue) the study; return the results record (also written to ``out_dir/results.json``).

    Logs each step (``logging``, info level) and prints nothing: command lines print the tables
    (``tables.print_tables``).

    Raises:
        StudyTasksFailed: a task failed ``cfg.launch.retries + 1`` times (after every other task ran and the
            results of those were written; the error names each failed task, its log and its traceback's end).
    """
    return run_studies([cfg])[0]


def run_studies(cfgs: list[StudyConfig]) -> list[dict[str, Any]]:
    """Run several studies as one graph on the first study's launcher (a cluster runs their tasks side by side);
    return their records, in order. Each study writes its own results; see :func:`run_study`."""
    from spark_gym.processes import check_not_bootstrapping

    check_not_bootstrapping("run_studies")
    from spark_gym.encoders import load_encoder

    if not cfgs:
        raise ValueError("run_studies: give at least one StudyConfig")
    roots = [cfg.out_dir for cfg in cfgs]
    if len(set(roots)) != len(roots):
        raise ValueError(f"run_studies: two studies share out_dir {roots}; give each its own folder")
    launch = cfgs[0].launch
    tasks: list[Task] = []
    by_root: dict[str, tuple[StudyConfig, int]] = {}
    for cfg in cfgs:
        cfg.check()
        if cfg.threads is not None:
            import torch

            torch.set_num_threads(cfg.threads)
        Path(cfg.out_dir).mkdir(parents=True, exist_ok=True)
        # A bad encoder spec fails here, before any task starts.
        image_size = cfg.image_size or load_encoder(cfg.encoder).image_size
        by_root[cfg.out_dir] = (cfg, image_size)
        tasks += study_tasks(cfg, image_size)
    local = launch.launcher == "local"
    backend = make_backend(launch, Path(cfgs[0].out_dir) / "launcher")

    def item(task: Task) -> tuple[Any, ...]:
        cfg = by_root[task.root][0]
        if local:
            return cfg, task, cfg.threads, cfg.workers, cfg.progress
        cpus = backend.fit(task.resources).cpus  # each task's threads and workers: its share of the cores
        return cfg, task, cfg.threads or cpus, cpus, False

    started = time.perf_counter()
    report = run_graph(tasks, backend, run_task, item=item, finished=finished, retries=launch.retries,
                       progress=not local and cfgs[0].progress)  # fmt: skip
    LOG.info("tasks: %d run, %d finished before, %d failed, %d blocked, on %s in %.0f s", len(report.ran),
             len(report.skipped), len(report.failed), len(report.blocked), launch.launcher, report.seconds)  # fmt: skip
    seconds = time.perf_counter() - started
    records = [_assemble(cfg, image_size, report, seconds) for cfg, image_size in by_root.values()]
    for record in records:
        _write_results(record, Path(record["meta"]["config"]["out_dir"]))
    if report.failed:
        lines = [f"{len(report.failed)} study tasks failed ({len(report.blocked)} tasks needing them were skipped; "
                 "the rest ran and their results are written):"]  # fmt: skip
        for failure in report.failed:
            last = failure.error.rstrip().splitlines()[-1] if failure.error.strip() else "no traceback"
            lines.append(f"  {failure.key} after {failure.attempts} attempts: {last} (log: {failure.log})")
        raise StudyTasksFailed("\n".join(lines), records[0] if len(records) == 1 else {"studies": records})
    return records


def _assemble(cfg: StudyConfig, image_size: int, report: GraphReport, seconds: float) -> dict[str, Any]:
    """The study's record from its tasks' results on disk: runs (one row per condition, task and seed, cameras
    averaged), probe rows, and what ran here and how long it took."""

    def result(key: str) -> dict[str, Any] | None:
        try:
            return read_result(cfg.out_dir, key)
        except (OSError, ValueError):
            return None  # failed or blocked: reported under "failures"

    ran = {name.split(":", 1)[1] for name in report.ran if name.startswith(f"{cfg.out_dir}:")}
    timings: dict[str, float] = {}

    def timed(name: str, key: str, record: dict[str, Any] | None) -> None:
        if record is not None and key in ran:  # a task reused from an earlier run cost ~0 s in this one
            timings[name] = timings.get(name, 0.0) + record["seconds"]

    encoders: dict[str, str] = {BASELINE: cfg.encoder}
    histories: dict[str, list[dict[str, Any]]] = {}
    for task in cfg.tasks:
        timed("demos_s", demos_key(task), result(demos_key(task)))
    timed("clips_s", "video", result("video"))
    for condition in cfg.conditions:
        if condition != BASELINE and (post := result(post_key(condition))) is not None:
            encoders[condition] = post["encoder"]
            histories[condition] = post["history"]
            timed(f"post_train_{condition}_s", post_key(condition), post)
    runs: list[dict[str, Any]] = []
    probe: list[dict[str, Any]] = []
    for condition, kind in itertools.product(cfg.conditions, cfg.features):
        label = row_label(condition, kind)
        for task in cfg.tasks:
            protocol = protocol_for(cfg, task, image_size)
            cameras = cameras_for(cfg, protocol)
            if protocol.camera_mode == "fuse" and len(cameras) > 1:
                cameras = ("+".join(str(c) for c in cameras),)  # one fused policy: one result per seed
            for seed in protocol.seeds:
                key = bc_key(condition, task, seed, kind)
                bc = result(key)
                if bc is None:
                    continue
                timed(f"bc_{label}_{task_file(task)}_s", key, bc)
                for row in camera_average(bc["results"], cameras):
                    runs.append({"suite": suite_of(task), "env_id": task, "condition": label, **row,
                                 "metric": bc["results"][0]["metric"]})  # fmt: skip
            if cfg.probe and (res := result(probe_key(condition, task, kind))) is not None:
                probe.append({**res["probe"], "condition": label})
    record = {
        "meta": {
            "config": asdict(cfg),
            "encoders": encoders,
            "post_training_history": histories,
            "machine": _machine(),
            "timings_s": {k: round(v, 1) for k, v in timings.items()},
            "tasks": {
                "ran": len(ran),
                "reused": sum(n.startswith(f"{cfg.out_dir}:") for n in report.skipped),
                "launcher": cfg.launch.launcher,
            },
            "seconds": round(seconds, 1),
        },
        "runs": runs,
        "probe": probe,
    }
    failed = [f for f in report.failed if f.key.startswith(f"{cfg.out_dir}:")]
    if failed or report.blocked:
        record["failures"] = [{"task": f.key.split(":", 1)[1], "attempts": f.attempts, "log": f.log,
                               "error": f.error} for f in failed]  # fmt: skip
        record["blocked"] = [n.split(":", 1)[1] for n in report.blocked if n.startswith(f"{cfg.out_dir}:")]
        try:
            record["intervals"] = record_intervals(record)
        except ValueError as missing:  # a (task, seed) cell of some condition failed
            LOG.warning("no confidence intervals: %s", missing)
            record["intervals"] = {}
    else:
        record["intervals"] = record_intervals(record)
    return record


def _write_results(record: dict[str, Any], out: Path) -> None:
    """``results.json``, ``tables.md`` and ``bars.png`` (without matplotlib: none) in ``out``."""
    (out / "results.json").write_text(json.dumps(record, indent=1))
    (out / "tables.md").write_text(results_markdown(record))
    plot = bar_plot(record, out / "bars.png")
    LOG.info("wrote %s, %s%s", out / "results.json", out / "tables.md", f", {plot}" if plot else "")


def camera_average(results: list[dict], cameras: tuple[str | None, ...]) -> list[dict[str, Any]]:
    """Per seed: best, final and the curve's metrics averaged over the cameras' runs (R3M's report), each camera's
    best and final under ``cameras`` when there are several."""
    out = []
    for per_camera in zip(*(r["seeds"] for r in results), strict=True):
        seed = {"seed": per_camera[0]["seed"], "best": float(np.mean([s["best"] for s in per_camera])),
                "final": float(np.mean([s["final"] for s in per_camera]))}  # fmt: skip
        curve = []
        for points in zip(*(s["curve"] for s in per_camera), strict=True):
            point = dict(points[0])
            for key, value in point.items():
                if key not in ("epoch", "step") and value is not None:
                    point[key] = float(np.mean([p[key] for p in points]))
            curve.append(point)
        seed["curve"] = curve
        if len(cameras) > 1:
            pairs = zip(cameras, per_camera, strict=True)
            seed["cameras"] = {str(c): {"best": s["best"], "final": s["final"]} for c, s in pairs}
        out.append(seed)
    return out


def make_backend(cfg: LaunchConfig, folder: str | Path) -> Backend:
    """The backend ``cfg.launcher`` names (Ray and submitit are imported only here, when chosen)."""
    if cfg.launcher == "ray":
        from .launch_ray import RayBackend

        return RayBackend(address=cfg.address, cpus=cfg.cpus)
    if cfg.launcher == "submitit":
        from .launch_submitit import SubmititBackend

        return SubmititBackend(folder, cluster=cfg.cluster, partition=cfg.partition, cpus=cfg.cpus,
                               timeout_min=cfg.timeout_min)  # fmt: skip
    return LocalBackend()
