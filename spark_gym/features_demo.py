"""``spark-gym features``: a registered pixel task through the observation wrappers, offline, in seconds.

A registered pixel task (Meta-World assembly, CortexBench's camera) renders frames, a seeded
random-weight ViT-Ti/16 turns them into compact features (single env and a batched vector env), and
the run prints a table and writes ``summary.json`` and ``features.npz``. The features come from
random weights: they show the plumbing and its speed, not what a pretrained or SPARK-trained
encoder would give. ``measure_features`` returns the summary and prints nothing; ``run`` (the command) prints.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

LOG = logging.getLogger(__name__)


@dataclass
class FeaturesConfig:
    """Wrap a registered pixel task with an encoder and print its features (offline, seconds)."""

    env_id: str = "SparkGym/Metaworld-assembly-v0"
    """A registered ``SparkGym/*`` id (``spark-gym envs`` lists them)."""
    encoder: str = "vit-tiny-random"
    """Encoder spec: a preset, ``hf:<id>`` or a saved directory."""
    image_size: int = 224
    """Rendered frame side, pixels."""
    steps: int = 30
    """Steps per run (single env, then vector env)."""
    num_envs: int = 4
    """Sub-envs of the vector run (0 skips it)."""
    frame_stack: int = 3
    """Frames fused per observation."""
    fusion: str = "flare"
    """``concat`` or ``flare``."""
    dtype: str = "float32"
    """``float32`` or ``bfloat16``."""
    seed: int = 0
    out_dir: str = "runs/features"
    """Where ``summary.json`` and ``features.npz`` go."""


def _rollout(env: Any, steps: int, seed: int) -> tuple[np.ndarray, float]:
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    observations = [obs]
    start = time.perf_counter()
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        observations.append(obs)
        # Vector envs reset themselves; a single env needs it done here.
        if not hasattr(env, "num_envs") and (terminated or truncated):
            env.reset()
    elapsed = time.perf_counter() - start
    return np.asarray(observations), elapsed


def run(cfg: FeaturesConfig) -> dict[str, Any]:
    """The ``spark-gym features`` command: :func:`measure_features` with its status lines shown, then its table
    printed. Returns the summary."""
    from rich.console import Console

    from spark_gym.errors import show_status_lines

    show_status_lines()
    summary = measure_features(cfg)
    Console(width=max(Console().width, 130)).print(features_table(summary["runs"]))
    return summary


def measure_features(cfg: FeaturesConfig) -> dict[str, Any]:
    """Roll out a single env and a vector env through the observation wrappers; return the summary (also written
    to ``out_dir/summary.json``, the observations to ``features.npz``). Logs what it wraps and writes."""
    import gymnasium as gym

    from .wrappers import SparkObservationWrapper, SparkVectorObservationWrapper

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    options = dict(encoder=cfg.encoder, frame_stack=cfg.frame_stack, fusion=cfg.fusion, dtype=cfg.dtype)
    rows: list[dict[str, Any]] = []
    arrays: dict[str, np.ndarray] = {}

    env = SparkObservationWrapper(gym.make(cfg.env_id, image_size=cfg.image_size), **options)
    try:
        LOG.info("%s -> %s (%d-d CLS, %d frames, %s); observation space %s", cfg.env_id, cfg.encoder,
                 env.encoder.embed_dim, cfg.frame_stack, cfg.fusion, env.observation_space)  # fmt: skip
        feats, seconds = _rollout(env, cfg.steps, cfg.seed)
    finally:
        env.close()
    arrays["single"] = feats
    rows.append(_row("single env", 1, feats, cfg.steps, seconds))

    if cfg.num_envs > 0:
        envs = gym.make_vec(cfg.env_id, num_envs=cfg.num_envs, vectorization_mode="sync", image_size=cfg.image_size)
        envs = SparkVectorObservationWrapper(envs, **options)
        try:
            feats, seconds = _rollout(envs, cfg.steps, cfg.seed)
        finally:
            envs.close()
        arrays["vector"] = feats
        rows.append(_row(f"vector x{cfg.num_envs}", cfg.num_envs, feats, cfg.steps, seconds))

    summary = {"config": asdict(cfg), "runs": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    np.savez_compressed(out / "features.npz", **arrays)
    LOG.info("wrote %s and %s", out / "summary.json", out / "features.npz")
    return summary


def features_table(rows: list[dict[str, Any]]) -> Any:
    """A rich table of the summary's ``runs``: observation shape, env steps/s, feature statistics."""
    from rich.table import Table

    table = Table(title="spark-gym features (random-weight encoder: plumbing and speed, not quality)")
    for column in ("run", "obs shape", "env steps/s", "feature mean", "feature std", "last obs, 5 values"):
        table.add_column(column)
    for row in rows:
        table.add_row(
            row["run"],
            str(tuple(row["obs_shape"])),
            f"{row['env_steps_per_s']:.1f}",
            f"{row['feature_mean']:+.3f}",
            f"{row['feature_std']:.3f}",
            " ".join(f"{v:+.2f}" for v in row["last_values"]),
        )
    return table


def _row(name: str, num_envs: int, feats: np.ndarray, steps: int, seconds: float) -> dict[str, Any]:
    last = feats.reshape(-1, feats.shape[-1])
    return {
        "run": name,
        "obs_shape": list(feats.shape[1:]),
        "env_steps_per_s": num_envs * steps / seconds,
        "feature_mean": float(last.mean()),
        "feature_std": float(last.std()),
        "last_values": [float(v) for v in last[-1, -5:]],
    }
