"""Representation probe: how linearly the true low-dimensional state can be read from encoder features (CLS default).

A ridge regression from features (N, D) to the env's ``info["state"]`` (N, S: robot and object positions,
velocities) is fitted on the frames of some demo episodes and scored by R^2 on the frames of held-out episodes.
R^2 is computed per state dimension (dimensions that do not vary in the held-out frames are left out) and
averaged; 1 means the state is a linear function of the features, 0 means no better than its mean.

Example:
    >>> from spark_gym.probe import probe_demos
    >>> results = probe_demos("demos/Metaworld-drawer-open-v0.hdf5", ["vit-mini-random", "runs/spark/encoder"])
    >>> [(r.encoder, round(r.r2, 3)) for r in results]
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

ALPHAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
"""Ridge strengths tried (on standardised features); the best on a validation split of the training rows wins."""

MIN_VARIANCE = 1e-10
"""State dimensions whose held-out variance is below this are constant there and get no R^2."""


@dataclass
class RidgeProbe:
    """A fitted ridge map from features to targets: ``predict(x) = ((x - mean) / scale) @ weights + bias``."""

    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    bias: np.ndarray
    alpha: float

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(N, D) features -> (N, S) predicted targets."""
        return ((np.asarray(features, np.float64) - self.mean) / self.scale) @ self.weights + self.bias


def fit_ridge(features: np.ndarray, targets: np.ndarray, alpha: float) -> RidgeProbe:
    """Closed-form ridge regression on standardised features (the bias is not penalised).

    Args:
        features: (N, D).
        targets: (N, S).
        alpha: L2 strength, > 0.
    """
    x = np.asarray(features, np.float64)
    y = np.asarray(targets, np.float64)
    if x.ndim != 2 or y.ndim != 2 or len(x) != len(y) or len(x) < 2:
        raise ValueError(f"fit_ridge needs (N, D) features and (N, S) targets with N >= 2, got {x.shape}, {y.shape}")
    if not alpha > 0:
        raise ValueError(f"alpha={alpha!r} must be > 0")
    mean, scale = x.mean(0), x.std(0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    z = (x - mean) / scale
    y_mean = y.mean(0)
    gram = z.T @ z + alpha * np.eye(z.shape[1])
    weights = np.linalg.solve(gram, z.T @ (y - y_mean))
    return RidgeProbe(mean, scale, weights, y_mean, float(alpha))


def r2_per_dim(targets: np.ndarray, predictions: np.ndarray) -> np.ndarray:
    """(S,) coefficient of determination per target dimension; NaN where the targets do not vary."""
    y = np.asarray(targets, np.float64)
    residual = ((y - predictions) ** 2).sum(0)
    total = ((y - y.mean(0)) ** 2).sum(0)
    varies = total / max(len(y), 1) > MIN_VARIANCE
    return np.where(varies, 1.0 - residual / np.where(varies, total, 1.0), np.nan)


@dataclass
class ProbeResult:
    """One encoder's probe score.

    Attributes:
        encoder: what was probed.
        r2: mean R^2 over the state dimensions that vary in the held-out frames.
        r2_per_dim: (S,) per dimension (None where constant).
        alpha: the ridge strength chosen on the validation split.
        train_frames, test_frames: rows fitted and scored.
        env_id: the task, when the frames came from a demo file.
    """

    encoder: str
    r2: float
    r2_per_dim: list[float | None]
    alpha: float
    train_frames: int
    test_frames: int
    env_id: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def probe_features(
    train_x: np.ndarray,
    train_y: np.ndarray,
    test_x: np.ndarray,
    test_y: np.ndarray,
    *,
    alphas: Sequence[float] = ALPHAS,
    validation: float = 0.2,
    encoder: str = "features",
) -> ProbeResult:
    """Choose alpha on the last ``validation`` share of the training rows, refit on all of them, score the test rows.

    The split is contiguous (not shuffled) so that, with rows in episode order, validation frames come from other
    episodes than most of the fitted ones.
    """
    if len(test_x) < 2:
        raise ValueError(f"the probe needs at least 2 held-out frames, got {len(test_x)}")
    if not 0 < validation < 1:
        raise ValueError(f"validation={validation!r} must lie strictly between 0 and 1")
    cut = max(2, min(len(train_x) - 2, round(len(train_x) * (1 - validation))))
    scores = []
    for alpha in alphas:
        fitted = fit_ridge(train_x[:cut], train_y[:cut], alpha)
        scores.append(np.nanmean(_or_nan(r2_per_dim(train_y[cut:], fitted.predict(train_x[cut:])))))
    best = float(alphas[int(np.nanargmax(np.where(np.isnan(scores), -np.inf, scores)))])
    fitted = fit_ridge(train_x, train_y, best)
    per_dim = r2_per_dim(test_y, fitted.predict(test_x))
    return ProbeResult(
        encoder=encoder,
        r2=float(np.nanmean(_or_nan(per_dim))),
        r2_per_dim=[None if math.isnan(v) else float(v) for v in per_dim],
        alpha=best,
        train_frames=len(train_x),
        test_frames=len(test_x),
    )


def _or_nan(values: np.ndarray) -> np.ndarray:
    return values if np.isfinite(values).any() else np.array([np.nan])


def split_episodes(count: int, holdout: float) -> tuple[list[int], list[int]]:
    """(training, held-out) episode indices: the last ceil(holdout * count) episodes are held out."""
    if count < 2:
        raise ValueError(f"the probe needs at least 2 episodes (one to fit, one to hold out), got {count}")
    if not 0 < holdout < 1:
        raise ValueError(f"holdout={holdout!r} must lie strictly between 0 and 1 (the share of held-out episodes)")
    held = min(count - 1, max(1, math.ceil(holdout * count)))
    return list(range(count - held)), list(range(count - held, count))


def probe_demos(
    demos: str | os.PathLike,
    encoders: Sequence[Any],
    *,
    camera: str | None = None,
    image_size: int | None = None,
    holdout: float = 0.2,
    device: str = "cpu",
    cache_dir: str | os.PathLike | None = None,
    state_dims: int | None = None,
    features: str = "cls",
) -> list[ProbeResult]:
    """Probe each encoder on the frames of a demo file (features cached as for behaviour cloning).

    Args:
        demos: a demo file; its stored ``info["state"]`` per step are the targets.
        encoders: presets, ``hf:`` ids, directories or loaded ``SparkEncoder`` objects.
        camera, image_size: the view (default: the file's).
        holdout: share of episodes scored, never fitted.
        device: encoder device.
        cache_dir: the feature cache (shared with ``spark_gym.bc``).
        state_dims: probe only the first n state dimensions (Meta-World's 7: hand xyz, gripper, object xyz; its
            later dims hold object quaternions, the previous step and the goal, which barely vary within the few
            held-out episodes and so make the per-dimension R^2 mean noisy); ``None``: all of them.
        features: the feature kind probed (``cls``, ``mean``, ``cls+mean``, ``tokens:KxK``: every value of it).
    """
    from spark_gym.bc.dataset import cached_features
    from spark_gym.demos.storage import DemoFile
    from spark_gym.encoders import SparkEncoder, load_encoder

    if not encoders:
        raise ValueError("encoders is empty; name at least one encoder to probe")
    with DemoFile(demos) as demo_file:
        meta = demo_file.meta
        camera = camera or meta.camera
        image_size = image_size or meta.env_kwargs.get("image_size", 224)
        if camera is None:
            raise ValueError(f"{str(demos)!r} records no camera for {meta.env_id!r}; pass camera=")
        view = (camera, image_size)
        stored = view in demo_file.views
        episodes = [demo_file.episode(i, pixels=[view] if stored else False) for i in range(len(demo_file))]
    if state_dims is not None and not (isinstance(state_dims, int) and state_dims >= 1):
        raise ValueError(f"state_dims={state_dims!r} must be an int >= 1 (the first n state dimensions), or None")
    fit, held = split_episodes(len(episodes), holdout)
    states = [ep.states[:, :state_dims] for ep in episodes]
    results = []
    for spec in encoders:
        encoder = spec if isinstance(spec, SparkEncoder) else load_encoder(spec, device=device)
        cached = cached_features(demos, episodes, encoder, env_id=meta.env_id, env_kwargs=meta.env_kwargs,
                                 camera=camera, image_size=image_size, cache_dir=cache_dir,
                                 features=features)  # fmt: skip
        feats = cached.features
        result = probe_features(
            np.concatenate([feats[i] for i in fit]),
            np.concatenate([states[i] for i in fit]),
            np.concatenate([feats[i] for i in held]),
            np.concatenate([states[i] for i in held]),
            encoder=str(spec if isinstance(spec, str) else encoder.source),
        )
        result.env_id = meta.env_id
        result.extra = {
            "camera": camera,
            "image_size": image_size,
            "features": features,
            "feature_dim": int(feats[0].shape[-1]),
            "fit_episodes": len(fit),
            "held_episodes": len(held),
        }
        results.append(result)
    return results


def probe_table(results: Sequence[ProbeResult], title: str = "representation probe (ridge R^2, held-out)") -> Any:
    """A rich table: task, encoder, R^2, alpha, frames."""
    from rich.table import Table

    table = Table(title=title)
    for column in ("task", "encoder", "R^2", "alpha", "fit / held-out frames"):
        table.add_column(column, justify="right" if column != "encoder" else "left")
    for r in results:
        table.add_row(r.env_id or "", r.encoder, f"{r.r2:.3f}", f"{r.alpha:g}", f"{r.train_frames} / {r.test_frames}")
    return table


def print_probe_table(
    results: Sequence[ProbeResult], title: str = "representation probe (ridge R^2, held-out)"
) -> None:
    """Print :func:`probe_table` to the terminal, at least 120 columns wide; for command lines (``spark-gym
    probe``)."""
    from rich.console import Console

    Console(width=max(Console().width, 120)).print(probe_table(results, title))
