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

import json
import logging
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .stats import record_intervals
from .steps import PostTraining, ensure_corpus, ensure_demos, post_train, task_file, write_clips
from .tables import BASELINE, bar_plot, results_markdown

LOG = logging.getLogger(__name__)

CONDITIONS = (BASELINE, "spark", "mae", "siammae")
"""``baseline``: the encoder as given, frozen; the others: post-trained with that objective, then frozen."""


@dataclass
class StudyConfig:
    """Tasks x conditions x seeds: post-training, behaviour cloning and the probe (see the module docstring)."""

    tasks: tuple[str, ...] = ("SparkGym/Metaworld-drawer-open-v0",)
    """Registered env ids (``spark-gym envs --paper-only``)."""
    encoder: str = "vit-mini-random"
    """The encoder every condition starts from: a preset, ``hf:<id>`` or a saved directory."""
    conditions: tuple[str, ...] = (BASELINE, "spark")
    """Any of ``baseline``, ``spark``, ``mae``, ``siammae``."""
    preset: str = "paper"
    """BC protocol per task's suite: ``paper``, or ``cortexbench-metaworld`` / ``cortexbench-dmc`` / ``r3m-kitchen``
    (applied to every task)."""
    seeds: tuple[int, ...] | None = None
    """BC training seeds (default: the preset's)."""
    demos: int | None = None
    """Demos per task (default: the preset's: 25 Meta-World and Kitchen, 100 DMC)."""
    epochs: int | None = None
    """BC epochs (CortexBench presets; default: the preset's)."""
    steps: int | None = None
    """BC steps (R3M preset; default: the preset's)."""
    eval_every: int | None = None
    """Epochs (or steps) between online evaluations (default: the preset's)."""
    eval_episodes: int | None = None
    """Episodes per online evaluation (default: the preset's)."""
    horizon: int | None = None
    """Evaluation episode length (default: each env's own)."""
    image_size: int | None = None
    """Side of the frames the encoder is given (default: its input size)."""
    cameras: tuple[str, ...] | None = None
    """Cameras to train one policy on each, averaged per seed (R3M's Kitchen protocol), for every task; default:
    the preset's (``r3m-kitchen``: left_cap2 and right_cap2; the others: the env's camera)."""
    render_quality: str = "fast"
    """How demos and evaluation envs render: ``fast`` (no shadows or reflections: 5-10x cheaper on a CPU) or
    ``full`` (the model's own lighting; the paper profile's). Features differ: vit-mini-sim's CLS of a fast and a
    full frame of one state are 11-13x further apart than two frames 5 steps apart (Meta-World, Kitchen)."""
    centre_crop: bool = True
    """The preset's image pipeline (CortexBench's and R3M's: render at image_size / 0.875, keep the central
    image_size); ``False`` renders at image_size with no crop."""
    demo_noise: float = 0.1
    """Expert action noise of the demos (std, action units)."""
    post: PostTraining = field(default_factory=PostTraining)
    """Post-training of every non-baseline condition."""
    probe: bool = True
    """Also fit the ridge probe (features -> true state) per condition and task."""
    num_envs: int = 10
    """Envs per BC evaluation batch (one batched encoder forward per step)."""
    workers: int | None = None
    """Processes for demo collection and rendering (default: one per core)."""
    threads: int | None = None
    """torch intra-op threads (default: torch's, one per core), set for the whole process. On a CPU that also
    runs other jobs use 1: torch's threads then wait on each other and a post-training step ran 15x slower here."""
    out_dir: str = "runs/study"
    """Where demos, clips, encoders, BC runs and the results go; a rerun reuses what is there."""
    progress: bool = True
    """Progress bars."""

    def check(self) -> None:
        """Raise ``ValueError`` naming the field and the fix."""
        import gymnasium as gym

        import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)

        if not self.tasks:
            raise ValueError(
                "StudyConfig.tasks is empty; name at least one task, e.g. SparkGym/Metaworld-drawer-open-v0"
            )
        for task in self.tasks:
            if task not in gym.registry:
                raise ValueError(f"StudyConfig.tasks: {task!r} is not a registered id; list them with spark-gym envs")
        unknown = [c for c in self.conditions if c not in CONDITIONS]
        if unknown or not self.conditions:
            raise ValueError(f"StudyConfig.conditions={self.conditions!r}: use some of {CONDITIONS}")
        if len(set(self.conditions)) != len(self.conditions):
            raise ValueError(f"StudyConfig.conditions={self.conditions!r} repeats a condition")
        from spark_gym.bc.protocols import check_cameras
        from spark_gym.envs.rendering import RENDER_QUALITIES

        check_cameras(self.cameras, "StudyConfig.cameras", "or None")

        if self.render_quality not in RENDER_QUALITIES:
            raise ValueError(f"StudyConfig.render_quality={self.render_quality!r}: use one of {RENDER_QUALITIES}")
        bad = isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1
        if self.threads is not None and bad:
            raise ValueError(f"StudyConfig.threads={self.threads!r}: give an int >= 1, or None for torch's default")


def _suite(env_id: str) -> str:
    from spark_gym.envs.registration import ENV_TABLE

    for row in ENV_TABLE:
        if row.env_id == env_id:
            return row.suite
    raise ValueError(f"{env_id!r} is not in spark-gym's env table")


def protocol_for(cfg: StudyConfig, env_id: str, image_size: int) -> Any:
    """The BC protocol of ``env_id``'s suite under ``cfg.preset`` with the study's overrides."""
    from spark_gym.bc import preset

    suite = _suite(env_id)
    base = preset(cfg.preset, suite) if cfg.preset == "paper" else preset(cfg.preset)
    overrides: dict[str, Any] = {"image_size": image_size}
    if not cfg.centre_crop:
        overrides["centre_crop"] = None
    for name in ("seeds", "demos", "eval_every", "eval_episodes", "horizon"):
        if getattr(cfg, name) is not None:
            overrides[name] = getattr(cfg, name)
    if cfg.epochs is not None:
        overrides.update(epochs=cfg.epochs, steps=None)
    if cfg.steps is not None:
        overrides.update(steps=cfg.steps, epochs=None)
    return base.replace(**overrides)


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


def run_study(cfg: StudyConfig) -> dict[str, Any]:
    """Run (or continue) the study; return the results record (also written to ``out_dir/results.json``).

    Logs each step (``logging``, info level) and prints nothing: command lines print the tables
    (``tables.print_tables``)."""
    from spark_gym.encoders import load_encoder

    cfg.check()
    if cfg.threads is not None:
        import torch

        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    timings: dict[str, float] = {}
    base_encoder = load_encoder(cfg.encoder)  # a bad spec fails here, before any demo is collected
    image_size = cfg.image_size or base_encoder.image_size

    tick = time.perf_counter()
    demo_paths, render_sizes = _collect_demos(cfg, out, image_size)
    timings["demos_s"] = time.perf_counter() - tick
    encoders, histories = _post_train_conditions(cfg, out, image_size, demo_paths, render_sizes, timings)
    runs, probe = _evaluate_conditions(cfg, out, image_size, demo_paths, encoders, timings)
    record = {
        "meta": {
            "config": asdict(cfg),
            "encoders": encoders,
            "post_training_history": {c: h[-1:] for c, h in histories.items()},
            "machine": _machine(),
            "timings_s": {k: round(v, 1) for k, v in timings.items()},
            "seconds": round(time.perf_counter() - started, 1),
        },
        "runs": runs,
        "probe": probe,
    }
    record["intervals"] = record_intervals(record)
    _write_results(record, out)
    return record


def _collect_demos(cfg: StudyConfig, out: Path, image_size: int) -> tuple[dict[str, Path], set[int]]:
    """Every task's demo file with each BC camera's view rendered in: ({task: path}, the render sides used)."""
    demo_paths: dict[str, Path] = {}
    render_sizes = set()
    for task in cfg.tasks:
        protocol = protocol_for(cfg, task, image_size)
        render_sizes.add(protocol.render_size)
        LOG.info("demos %s: %d expert demos (noise %s), %d px", task, protocol.demos, cfg.demo_noise,
                 protocol.render_size)  # fmt: skip
        for camera in cameras_for(cfg, protocol):  # the first collects, the others render their view in
            demo_paths[task] = ensure_demos(
                task,
                out / "demos",
                episodes=protocol.demos,
                camera=camera,
                image_size=protocol.render_size,
                render_quality=cfg.render_quality,
                noise=cfg.demo_noise,
                workers=cfg.workers,
                progress=cfg.progress,
            )
    return demo_paths, render_sizes


def _post_train_conditions(
    cfg: StudyConfig, out: Path, image_size: int, demo_paths: dict[str, Path], render_sizes: set[int],
    timings: dict[str, float],
) -> tuple[dict[str, str], dict[str, list[dict[str, Any]]]]:  # fmt: skip
    """Post-train the encoder once per non-baseline condition, adding the steps' seconds to ``timings``.

    Returns:
        ({condition: encoder spec, the baseline's the given one}, {condition: its training history}).
    """
    encoders: dict[str, str] = {BASELINE: cfg.encoder}
    histories: dict[str, list[dict[str, Any]]] = {}
    trained = [c for c in cfg.conditions if c != BASELINE]
    if not trained:
        return encoders, histories
    tick = time.perf_counter()
    data = _post_training_video(cfg, out, image_size, demo_paths, render_sizes)
    timings["clips_s"] = time.perf_counter() - tick
    for condition in trained:
        tick = time.perf_counter()
        length = f"{cfg.post.epochs} epochs" if cfg.post.epochs else f"{cfg.post.steps} steps"
        LOG.info("post-training %s with %s: %s x %d pairs on %s", cfg.encoder, condition, length,
                 cfg.post.batch_size, data)  # fmt: skip
        encoder_dir, history = post_train(cfg.encoder, condition, data, out / "encoders" / condition, cfg.post,
                                          image_size=image_size, progress=cfg.progress)  # fmt: skip
        encoders[condition] = str(encoder_dir)
        histories[condition] = history
        timings[f"post_train_{condition}_s"] = time.perf_counter() - tick
    return encoders, histories


def _post_training_video(
    cfg: StudyConfig, out: Path, image_size: int, demo_paths: dict[str, Path], render_sizes: set[int]
) -> list[str]:
    """The ``data`` of every post-training run: ``cfg.post.data``, else the corpus, else the demos' clips."""
    if cfg.post.data:
        return list(cfg.post.data)
    if cfg.post.video == "corpus":
        return [str(ensure_corpus(cfg.tasks, out / "corpus", cfg.post, image_size=image_size, workers=cfg.workers,
                                  progress=cfg.progress))]  # fmt: skip
    # The demos' own frames (every preset renders at the same side for one image_size).
    (clip_size,) = render_sizes
    return [str(write_clips(list(demo_paths.values()), out / "clips", image_size=clip_size))]


def _evaluate_conditions(
    cfg: StudyConfig, out: Path, image_size: int, demo_paths: dict[str, Path], encoders: dict[str, str],
    timings: dict[str, float],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:  # fmt: skip
    """BC (and the probe) of every (condition, task), adding each one's BC seconds to ``timings``.

    Returns:
        (one row per (condition, task, seed), one probe row per (condition, task)).
    """
    from spark_gym.bc import run_bc
    from spark_gym.encoders import load_encoder
    from spark_gym.probe import probe_demos

    runs: list[dict[str, Any]] = []
    probe: list[dict[str, Any]] = []
    cache = out / "cache"
    for condition in cfg.conditions:
        encoder = load_encoder(encoders[condition])
        for task in cfg.tasks:
            tick = time.perf_counter()
            protocol = protocol_for(cfg, task, image_size)
            cameras = cameras_for(cfg, protocol)
            folder = out / "bc" / condition / task_file(task)
            results = [_bc(run_bc, demo_paths[task], protocol if camera is None else protocol.replace(camera=camera),
                           encoder, folder if len(cameras) == 1 else folder / str(camera), cache, cfg)
                       for camera in cameras]  # fmt: skip
            timings[f"bc_{condition}_{task_file(task)}_s"] = time.perf_counter() - tick
            for seed in camera_average(results, cameras):
                runs.append({"suite": _suite(task), "env_id": task, "condition": condition, **seed,
                             "metric": results[0]["metric"]})  # fmt: skip
            if cfg.probe:
                # The encoder BC evaluated, on the frames BC trained on.
                viewer = encoder if protocol.centre_crop is None else encoder.with_centre_crop(protocol.centre_crop)
                (res,) = probe_demos(demo_paths[task], [viewer], camera=cameras[0], image_size=protocol.render_size,
                                     cache_dir=cache)  # fmt: skip
                probe.append({"condition": condition, **res.to_dict(), "encoder": encoders[condition]})
    return runs, probe


def _write_results(record: dict[str, Any], out: Path) -> None:
    """``results.json``, ``tables.md`` and ``bars.png`` (without matplotlib: none) in ``out``."""
    (out / "results.json").write_text(json.dumps(record, indent=1))
    (out / "tables.md").write_text(results_markdown(record))
    plot = bar_plot(record, out / "bars.png")
    LOG.info("wrote %s, %s%s", out / "results.json", out / "tables.md", f", {plot}" if plot else "")


def cameras_for(cfg: StudyConfig, protocol: Any) -> tuple[str | None, ...]:
    """The cameras a task's BC runs on: the study's, else the protocol's, else its one camera (``None``: the env's)."""
    if cfg.cameras is not None:
        return tuple(cfg.cameras)
    return protocol.cameras or (protocol.camera,)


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


def _bc(run_bc: Any, demos: Path, protocol: Any, encoder: Any, folder: Path, cache: Path, cfg: StudyConfig) -> dict:
    """One BC run, or its results.json when a finished run with the same protocol and encoder is there."""
    done = folder / "results.json"
    # Demos collected or rendered again since (another render quality, a new camera) make the run stale.
    if done.exists() and done.stat().st_mtime_ns > Path(demos).stat().st_mtime_ns:
        previous = json.loads(done.read_text())
        recorded, current = previous.get("protocol") or {}, json.loads(json.dumps(asdict(protocol)))
        # A field added to BCProtocol after the run was recorded matches when it is unset (None).
        same = set(recorded) <= set(current) and all(recorded.get(k, None) == v for k, v in current.items())
        if same and previous.get("encoder") == str(encoder.source):
            return previous
    result = run_bc(demos, protocol, encoder=encoder, out_dir=folder, num_envs=cfg.num_envs, cache_dir=cache,
                    progress=cfg.progress)  # fmt: skip
    return result.to_dict()
