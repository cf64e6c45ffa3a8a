"""BC training data from a demo file: per-frame encoder features cached on disk, then the policy inputs (history
and proprio, from the same :class:`~spark_gym.wrappers.FeaturePipeline` the online wrappers run) and the action
targets.

The cache holds one (T+1, F) array of per-frame features per episode and camera (F: the feature kind's width, D for
CLS), keyed by a hash of everything that decides them: the encoder's weights and preprocessing, the demo file, the
camera, the image size, the compute dtype, the feature kind and the storage dtype (float32, or float16 to halve
token features' size). A second run with the same key reads the cache and runs no encoder forward; several cameras
fused into one policy read one entry per camera.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import warnings
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spark_gym.files import publish_file, remove_stale_staging, staging_path

LOG = logging.getLogger(__name__)
DEFAULT_CACHE = Path(os.environ.get("SPARK_GYM_CACHE", Path.home() / ".cache" / "spark-gym")) / "features"


def encoder_fingerprint(encoder: Any, *, provenance: bool = True) -> str:
    """``encoder.fingerprint(provenance=...)``: sha256 over its metadata and weights (kept for existing callers)."""
    return encoder.fingerprint(provenance=provenance)


def file_fingerprint(path: str | os.PathLike) -> str:
    """sha256 of a file's bytes (demo files are written once and renamed into place, so this is stable)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


CACHE_STORAGE = ("float32", "float16")


def cache_key(encoder_hash: str, demos_hash: str, camera: str, image_size: int, dtype: str, features: str = "cls",
              storage: str = "float32") -> str:  # fmt: skip
    record: dict[str, Any] = {"encoder": encoder_hash, "demos": demos_hash, "camera": camera, "size": image_size,
                              "dtype": dtype}  # fmt: skip
    # CLS features in float32 keep the keys they had before feature kinds existed: their caches stay valid.
    if features != "cls":
        record["features"] = features
    if storage != "float32":
        record["storage"] = storage
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:32]


@dataclass
class CachedFeatures:
    """Per-episode features and where they came from.

    Attributes:
        features: one float32 (T_i + 1, F) array per episode, frame t of episode i.
        path: the cache file.
        from_cache: whether they were read rather than computed.
        frames_encoded: encoder forwards' frame count in this call (0 when read from the cache).
        size_bytes: the cache file's size.
    """

    features: list[np.ndarray]
    path: Path
    from_cache: bool
    frames_encoded: int
    size_bytes: int = 0


def episode_frames(demo_path: str | os.PathLike, episodes: Sequence[Any], env_id: str, env_kwargs: dict,
                   camera: str, image_size: int) -> list[np.ndarray]:  # fmt: skip
    """uint8 (T+1, S, S, 3) frames per episode: stored pixels for the view when present, else re-rendered from the
    stored simulator states (bit-identical to what the env rendered live)."""
    view = (camera, image_size)
    missing = [i for i, ep in enumerate(episodes) if view not in ep.pixels]
    frames: list[np.ndarray | None] = [ep.pixels.get(view) for ep in episodes]
    if missing:
        from spark_gym.demos.render import make_render_env, render_episode

        env = make_render_env(env_id, env_kwargs)
        renderer = env.make_camera(camera, image_size)
        try:
            for i in missing:
                frames[i] = render_episode(env, episodes[i], renderer=renderer)
        finally:
            renderer.close()
            env.close()
    return [f for f in frames if f is not None]


def cached_features(
    demo_path: str | os.PathLike,
    episodes: Sequence[Any],
    encoder: Any,
    *,
    env_id: str,
    env_kwargs: dict,
    camera: str,
    image_size: int,
    dtype: str = "float32",
    cache_dir: str | os.PathLike | None = None,
    features: str = "cls",
    storage: str = "float32",
) -> CachedFeatures:
    """The features (``features``: CLS by default) of every frame of ``episodes`` (read from the demo file at
    ``demo_path``) from one camera, from the cache or computed once with the frozen ``encoder`` and written there
    atomically.

    Args:
        demo_path: the demo file (its bytes are part of the cache key).
        episodes: its episodes (``Episode`` objects), in file order.
        encoder: a loaded ``SparkEncoder``.
        env_id, env_kwargs: the demo file's env, to re-render views it does not store.
        camera, image_size: the view.
        dtype: ``"float32"`` or ``"bfloat16"`` encoder compute.
        cache_dir: cache folder (default ``$SPARK_GYM_CACHE/features`` or ``~/.cache/spark-gym/features``).
        features: the feature kind (``"cls"``, ``"mean"``, ``"cls+mean"``, ``"tokens:KxK"``).
        storage: ``"float32"`` or ``"float16"`` on disk (half the size; read back as float32, rounded to float16).
    """
    from spark_gym.wrappers import FeatureKind, FeaturePipeline

    if storage not in CACHE_STORAGE:
        raise ValueError(f"storage={storage!r} is unknown; use 'float32' or 'float16' (half the size on disk)")
    kind = FeatureKind.parse(features, "spark_gym.bc")
    folder = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE
    # The episode count is part of the key: runs that use the first n episodes of one file get their own entry.
    demos_key = f"{file_fingerprint(demo_path)}/{len(episodes)}"
    key = cache_key(encoder_fingerprint(encoder), demos_key, camera, image_size, dtype, kind.spec, storage)
    path = folder / f"{key}.npz"
    lengths = [ep.length + 1 for ep in episodes]
    width = kind.dim(encoder.embed_dim)
    stored = _read_cache(path) if path.exists() else None
    if stored is not None:
        shapes = [f.shape for f in stored]
        if shapes != [(n, width) for n in lengths]:
            raise ValueError(
                f"feature cache {str(path)!r} does not fit: it holds {len(shapes)} episodes of shapes {shapes[:2]}..., "
                f"the encoder gives F = {width} ({kind.spec}) for {len(lengths)} episodes of {lengths[:2]}... frames. "
                "It was written by something else; delete it and rerun"
            )
        loaded = [f.astype(np.float32) for f in stored]
        return CachedFeatures(loaded, path, from_cache=True, frames_encoded=0, size_bytes=path.stat().st_size)
    frames = episode_frames(demo_path, episodes, env_id, env_kwargs, camera, image_size)
    pipeline = FeaturePipeline.for_frames(encoder, image_size, dtype=dtype, features=kind.spec, owner="spark_gym.bc")
    computed = [pipeline.episode_features(clip).astype(storage) for clip in frames]
    folder.mkdir(parents=True, exist_ok=True)
    remove_stale_staging(path, ".tmp.npz")
    staging = staging_path(path, ".tmp.npz")
    np.savez(staging, **{f"episode_{i}": f for i, f in enumerate(computed)})
    publish_file(staging, path, replace=True)  # an equal key means equal contents: a racing twin may win
    size = path.stat().st_size
    LOG.info("feature cache %s: %d frames of %s (%d values each, %s), %.1f MiB", path, sum(lengths), kind.spec,
             width, storage, size / 2**20)  # fmt: skip
    # The rows returned are the stored ones (float16-rounded when so stored): a rerun from the cache trains alike.
    return CachedFeatures([f.astype(np.float32) for f in computed], path, from_cache=False,
                          frames_encoded=sum(lengths), size_bytes=size)  # fmt: skip


def _read_cache(path: Path) -> list[np.ndarray] | None:
    """A cache entry's arrays, or ``None`` (the entry removed, with a warning naming it) when it is damaged: zip's
    CRC-32 of every member is checked as it is read, so a truncated or byte-flipped file never passes."""
    try:
        with np.load(path) as stored:
            return [stored[name] for name in sorted(stored.files, key=lambda n: int(n.rsplit("_", 1)[-1]))]
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as exc:
        LOG.warning("feature cache %s is damaged (%s: %s): removed, encoding the demos again", path,
                    type(exc).__name__, exc)  # fmt: skip
        path.unlink(missing_ok=True)
        return None


def history_inputs(features: np.ndarray, frame_stack: int, fusion: str) -> np.ndarray:
    """Deprecated alias of :func:`spark_gym.wrappers.pipeline.fused_history` (use
    ``FeaturePipeline.episode_inputs``, which also appends the proprio)."""
    from spark_gym.wrappers.pipeline import fused_history

    warnings.warn("history_inputs is deprecated; use FeaturePipeline.episode_inputs or wrappers.pipeline.fused_history",
                  DeprecationWarning, stacklevel=2)  # fmt: skip
    return fused_history(features, frame_stack, fusion)


def chunk_targets(actions: np.ndarray, chunk: int) -> np.ndarray:
    """(T, A) -> (T, chunk * A): row t holds actions t .. t + chunk - 1, the last action repeated past the end."""
    if chunk == 1:
        return actions.astype(np.float32)
    index = np.minimum(np.arange(len(actions))[:, None] + np.arange(chunk)[None, :], len(actions) - 1)
    return actions[index].reshape(len(actions), -1).astype(np.float32)


def training_arrays(
    inputs: Sequence[np.ndarray], proprio: Sequence[np.ndarray] | None, actions: Sequence[np.ndarray], chunk: int
) -> tuple[np.ndarray, np.ndarray]:
    """Stack episodes into (sum T, F [+ P]) inputs and (sum T, chunk * A) targets; step t's input is the
    observation before action t (the final observation T has no action and is dropped)."""
    xs, ys = [], []
    for i, (x, a) in enumerate(zip(inputs, actions, strict=True)):
        steps = len(a)
        row = x[:steps]
        if proprio is not None:
            row = np.concatenate([row, proprio[i][:steps].astype(np.float32)], axis=1)
        xs.append(row)
        ys.append(chunk_targets(a, chunk))
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys)
