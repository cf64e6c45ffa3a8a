"""One behaviour-cloning evaluation end to end: demos -> cached features -> a policy per seed -> online
evaluations during training -> best and final scores per seed, their mean and standard deviation."""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .agent import BCAgent
from .dataset import cached_features, training_arrays
from .evaluate import EvalResult, action_space_of, evaluate_agent
from .policy import BCPolicy
from .protocols import BCProtocol

if TYPE_CHECKING:
    from spark_gym.envs import EvalVectorization

LOG = logging.getLogger(__name__)


@dataclass
class SeedResult:
    """One training seed: the evaluation curve and its best and final protocol metric."""

    seed: int
    curve: list[dict[str, Any]]
    best: float
    final: float


@dataclass
class BCResult:
    """What :func:`run_bc` returns and writes to ``out_dir/results.json``.

    Attributes:
        env_id: the task.
        encoder: the encoder spec, or ``"oracle-state"``.
        protocol: the protocol as run.
        metric: what the numbers are (``success_last``, ``success_any`` or ``score``).
        seeds: per-seed results.
        best_mean, best_std, final_mean, final_std: over seeds (population std).
        train_samples: (observation, action) pairs trained on.
        features: how the demo features were obtained (cache path, whether read from the cache).
        agents: per seed, the directory of its final agent (``BCAgent.load``).
        seconds: wall time, total.
    """

    env_id: str
    encoder: str
    protocol: dict[str, Any]
    metric: str
    seeds: list[SeedResult]
    best_mean: float
    best_std: float
    final_mean: float
    final_std: float
    train_samples: int
    features: dict[str, Any] = field(default_factory=dict)
    agents: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


METRIC_NAMES = {"last": "success_last", "any": "success_any", "score": "score"}


def load_training_data(
    demos: str | os.PathLike, protocol: BCProtocol, *, encoder: Any, env_id: str | None, cache_dir: Any = None
) -> tuple[np.ndarray, np.ndarray, dict[str, Any], dict[str, Any]]:
    """(inputs (N, F), targets (N, chunk * A), env_kwargs, feature info) from a demo file under ``protocol``.

    Raises:
        ValueError: the demos are for another env, hold fewer episodes than ``protocol.demos``, or their camera
            differs from the protocol's.
    """
    from spark_gym.demos.storage import DemoFile

    with DemoFile(demos) as demo_file:
        meta = demo_file.meta
        if env_id is not None and env_id != meta.env_id:
            raise ValueError(
                f"the demos in {str(demos)!r} are for {meta.env_id!r}, not env={env_id!r}; collect demos for that "
                f"task: spark-gym demos collect --env {env_id}"
            )
        if len(demo_file) < protocol.demos:
            raise ValueError(
                f"{str(demos)!r} holds {len(demo_file)} episodes but protocol {protocol.name!r} trains on "
                f"{protocol.demos}; collect more or pass demos={len(demo_file)}"
            )
        if protocol.criterion == "score" and meta.has_success:
            raise ValueError(f"criterion 'score' is for DMC; {meta.env_id!r} has success flags: use 'last' or 'any'")
        if protocol.criterion != "score" and not meta.has_success:
            raise ValueError(
                f"criterion {protocol.criterion!r} needs success flags, which {meta.env_id!r} does not have; use "
                "criterion='score' (DMC: return / 1000)"
            )
        # A file observed from several cameras records cameras=[...]: one camera's policy takes the first of them.
        camera = protocol.camera or meta.camera
        cameras = protocol.fused_cameras or (camera,)
        env_kwargs = {key: value for key, value in meta.env_kwargs.items() if key not in ("camera", "cameras")}
        env_kwargs["image_size"] = protocol.render_size
        if protocol.fused_cameras is not None:
            env_kwargs["cameras"] = list(protocol.fused_cameras)
        elif camera is not None:
            env_kwargs["camera"] = camera
        stored = set(demo_file.views)
        views = [view for view in ((c, protocol.render_size) for c in cameras) if view in stored]
        episodes = [demo_file.episode(i, pixels=views or False) for i in range(protocol.demos)]
    proprio = [ep.proprio for ep in episodes] if protocol.proprio else None
    if proprio is not None and proprio[0].shape[1] == 0:
        raise ValueError(f"protocol {protocol.name!r} asks for proprio but {meta.env_id!r} has none; set proprio=False")
    if encoder is None:  # oracle: the simulator's state is the input, with no history or proprio
        inputs = [ep.states.astype(np.float32) for ep in episodes]
        x, y = training_arrays(inputs, None, [ep.actions for ep in episodes], protocol.chunk)
        return x, y, env_kwargs, {"source": "oracle-state", "state_dim": int(x.shape[1])}
    if camera is None and protocol.fused_cameras is None:
        raise ValueError(f"no camera for {meta.env_id!r}: set the protocol's camera")
    from spark_gym.wrappers import CAMERA_PREFIX, FeaturePipeline

    options = protocol.pipeline_options()
    pipeline = FeaturePipeline.for_frames(encoder, protocol.render_size, episodes[0].proprio.shape[1],
                                          cameras=protocol.fused_cameras, **options)  # fmt: skip
    # One cache entry per camera, in the order the live env's observation Dict (and so the pipeline) has them.
    order = (
        [key.removeprefix(CAMERA_PREFIX) for key in pipeline.layout.pixel_keys] if protocol.fused_cameras else cameras
    )
    per_camera = [
        cached_features(
            demos, episodes, encoder, env_id=meta.env_id, env_kwargs=meta.env_kwargs, camera=str(view),
            image_size=protocol.render_size, dtype=str(options["dtype"]), cache_dir=cache_dir,
            features=protocol.features, storage=protocol.cache_storage,
        )
        for view in order
    ]  # fmt: skip
    # The same pipeline as the online evaluation's wrapper: rows equal the observations it returns.
    use_proprio = pipeline.layout.proprio_key is not None
    inputs = [
        pipeline.episode_inputs(features=pipeline.fuse_cameras([c.features[i] for c in per_camera]),
                                proprio=ep.proprio if use_proprio else None)
        for i, ep in enumerate(episodes)
    ]  # fmt: skip
    x, y = training_arrays(inputs, None, [ep.actions for ep in episodes], protocol.chunk)
    first = per_camera[0]
    info = {
        "cache": str(first.path) if len(per_camera) == 1 else [str(c.path) for c in per_camera],
        "from_cache": all(c.from_cache for c in per_camera),
        "frames_encoded": sum(c.frames_encoded for c in per_camera),
        "cache_bytes": sum(c.size_bytes for c in per_camera),
        "layout": pipeline.feature_layout.to_dict(),
    }
    return x, y, env_kwargs, info


def make_policy(protocol: BCProtocol, input_dim: int, output_dim: int, layout: dict[str, Any] | None) -> BCPolicy:
    """The protocol's policy for inputs of ``layout`` (``FeatureLayout.to_dict()``; ``None``: the oracle state)."""
    neck = "none" if layout is None else protocol.resolved_neck
    options = {"flat_size": protocol.neck_flat_size} if neck == "conv" else {}
    return BCPolicy(input_dim, output_dim, protocol.hidden, protocol.activation, protocol.batchnorm, neck=neck,
                    neck_layout=layout, neck_options=options)  # fmt: skip


def _eval_points(protocol: BCProtocol) -> tuple[int, list[int]]:
    total = protocol.steps if protocol.step_based else protocol.epochs
    assert total is not None  # BCProtocol guarantees exactly one
    points = list(range(protocol.eval_every, total + 1, protocol.eval_every))
    return total, points if points and points[-1] == total else [*points, total]


def train_seed(
    x: np.ndarray, y: np.ndarray, protocol: BCProtocol, seed: int, evaluate_at: Any, progress: Any = None,
    layout: dict[str, Any] | None = None,
) -> tuple[SeedResult, BCPolicy]:  # fmt: skip
    """Train one policy; call ``evaluate_at(policy) -> EvalResult`` at the protocol's evaluation points. Returns the
    curve and the final policy. ``layout``: the inputs' ``FeatureLayout.to_dict()`` (a neck reads it; ``None``:
    the oracle state)."""
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    inputs, targets = torch.from_numpy(x), torch.from_numpy(y)
    policy = make_policy(protocol, x.shape[1], y.shape[1], layout)
    optimizer = torch.optim.Adam(policy.parameters(), lr=protocol.lr)
    total, points = _eval_points(protocol)
    curve: list[dict[str, Any]] = []
    metric = METRIC_NAMES[protocol.criterion]
    losses: list[float] = []

    def fit(index: torch.Tensor) -> None:
        if len(index) < 2 and protocol.batchnorm:
            return  # BatchNorm needs two samples to normalise a training batch
        policy.train()
        loss = torch.nn.functional.mse_loss(policy(inputs[index]), targets[index])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))

    for unit in range(1, total + 1):
        if protocol.step_based:
            fit(torch.randint(len(inputs), (protocol.batch_size,), generator=generator))
        else:
            order = torch.randperm(len(inputs), generator=generator)
            for start in range(0, len(order), protocol.batch_size):
                fit(order[start : start + protocol.batch_size])
        if unit in points:
            result: EvalResult = evaluate_at(policy)
            curve.append(
                {
                    ("step" if protocol.step_based else "epoch"): unit,
                    "train_loss": float(np.mean(losses[-50:])) if losses else math.nan,
                    "success_last": result.success_last,
                    "success_any": result.success_any,
                    "score": result.score,
                }
            )
        if progress is not None:
            progress(1)
    values = [c[metric] for c in curve]
    return SeedResult(seed=seed, curve=curve, best=float(max(values)), final=float(values[-1])), policy


def run_bc(
    demos: str | os.PathLike,
    protocol: BCProtocol,
    *,
    encoder: str | Any | None = "vit-tiny-random",
    env_id: str | None = None,
    out_dir: str | os.PathLike = "runs/bc",
    num_envs: int = 5,
    vectorization: EvalVectorization = "sync",
    eval_workers: int | None = None,
    device: str = "cpu",
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> BCResult:
    """Behaviour cloning on frozen features (or the oracle state) with online evaluation, per ``protocol``.

    Returns the result and prints nothing (``spark-gym bc`` prints its table, ``report.print_table``); logs it in
    a line (info level); writes ``results.json``, ``curves.png`` and the agents to ``out_dir``.

    Args:
        demos: a demo file (``spark-gym demos collect``).
        protocol: see :mod:`spark_gym.bc.protocols` (``preset(...)``, then ``.replace(...)``).
        encoder: preset / ``hf:`` id / directory / loaded ``SparkEncoder``; ``None`` trains on the oracle state.
        env_id: the task; checked against the demos (default: the demos' env).
        out_dir: where ``results.json`` and ``curves.png`` go.
        num_envs: envs per evaluation batch.
        vectorization: how the online evaluations step their envs: ``"sync"`` (default), ``"async"`` (one spawned
            process per env: call it under ``if __name__ == "__main__":``) or ``"auto"``; the results are the same
            (:func:`~spark_gym.bc.evaluate_agent` says what ``auto`` picks and the timings behind it).
        eval_workers: async evaluations: envs stepping at once (default: one per core).
        device: encoder device.
        cache_dir: the feature cache folder.
        progress: a progress bar over training.

    Raises:
        ValueError: bad input, named with its fix (an unknown ``vectorization`` before anything runs).
    """
    from spark_gym.processes import check_not_bootstrapping

    check_not_bootstrapping("run_bc")
    from spark_gym.demos.storage import read_meta
    from spark_gym.envs.vector import EVAL_VECTORIZATIONS, check_vectorization

    from .report import plot_curves, result_line

    check_vectorization(vectorization, "run_bc: vectorization", EVAL_VECTORIZATIONS)
    started = time.perf_counter()
    env_id = env_id or read_meta(demos).env_id
    loaded = _load_encoder(encoder, protocol, device)
    x, y, env_kwargs, feature_info = load_training_data(demos, protocol, encoder=loaded, env_id=env_id,
                                                        cache_dir=cache_dir)  # fmt: skip
    layout = feature_info.get("layout")
    template = BCAgent.create(
        make_policy(protocol, x.shape[1], y.shape[1], layout), env_id=env_id,
        env_kwargs=env_kwargs, encoder=loaded, pipeline=protocol.pipeline_options(), chunk=protocol.chunk,
        action_space=action_space_of(env_id, env_kwargs), protocol=asdict(protocol),
        centre_crop=None if loaded is None else protocol.centre_crop,
    )  # fmt: skip
    out = Path(out_dir)
    seeds, agents = _train_seeds(x, y, protocol, template, out, num_envs=num_envs, vectorization=vectorization,
                                 eval_workers=eval_workers, progress=progress, layout=layout)  # fmt: skip
    best, final = [s.best for s in seeds], [s.final for s in seeds]
    result = BCResult(
        env_id=env_id,
        encoder="oracle-state" if loaded is None else str(loaded.source),
        protocol=asdict(protocol),
        metric=METRIC_NAMES[protocol.criterion],
        seeds=seeds,
        best_mean=float(np.mean(best)),
        best_std=float(np.std(best)),
        final_mean=float(np.mean(final)),
        final_std=float(np.std(final)),
        train_samples=len(x),
        features=feature_info,
        agents=agents,
        seconds=time.perf_counter() - started,
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result.to_dict(), indent=1))
    plot_curves([result], out / "curves.png")
    LOG.info("behaviour cloning %s", result_line(result))
    return result


def _load_encoder(encoder: str | Any | None, protocol: BCProtocol, device: str) -> Any:
    """The ``SparkEncoder`` BC runs on, with the protocol's centre crop; ``None`` for the oracle state."""
    if encoder is None:
        return None
    from spark_gym.encoders import SparkEncoder, load_encoder

    loaded = encoder if isinstance(encoder, SparkEncoder) else load_encoder(encoder, device=device)
    if protocol.centre_crop is not None:
        # One encoder, so the cached demo features and the online evaluation see the same crop.
        loaded = loaded.with_centre_crop(protocol.centre_crop)
    return loaded


def _train_seeds(
    x: np.ndarray, y: np.ndarray, protocol: BCProtocol, template: BCAgent, out: Path, *, num_envs: int,
    vectorization: EvalVectorization, eval_workers: int | None, progress: bool, layout: dict[str, Any] | None = None,
) -> tuple[list[SeedResult], list[str]]:  # fmt: skip
    """Train and evaluate a policy per seed of ``protocol``; save each final agent under ``out/agents/seed-<s>``.

    Returns:
        (per-seed results, the saved agents' directories).
    """
    encoder = template.encoder

    def evaluate_at(policy: BCPolicy) -> EvalResult:
        agent = BCAgent(policy, template.config, encoder)
        return evaluate_agent(agent, episodes=protocol.eval_episodes, num_envs=num_envs, horizon=protocol.horizon,
                              vectorization=vectorization, workers=eval_workers)  # fmt: skip

    total, _ = _eval_points(protocol)
    bar = _bar(progress, total * len(protocol.seeds), template.config.env_id)
    seeds, agents = [], []
    try:
        for seed in protocol.seeds:
            result, policy = train_seed(x, y, protocol, seed, evaluate_at, bar.update if bar else None, layout)
            seeds.append(result)
            agents.append(str(BCAgent(policy, template.config, encoder).save(out / "agents" / f"seed-{seed}")))
    finally:
        if bar is not None:
            bar.close()
    return seeds, agents


def _bar(enabled: bool, total: int, name: str) -> Any:
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=f"bc {name}", unit="it", dynamic_ncols=True)
