"""Digests of demo-file contents, written beside the data and checked on every read: HDF5's own checksums (metadata
and fletcher32 chunks) miss damage to link names and heaps, which would otherwise read as missing or zero data."""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from .records import Episode


class Damaged(ValueError):
    """An episode whose stored bytes do not match their digest."""


def digest(parts: list[tuple[str, Any]]) -> str:
    """SHA-256 over named values (arrays by dtype, shape and bytes; scalars by repr; None marked)."""
    digest = hashlib.sha256()
    for name, value in parts:
        digest.update(name.encode())
        if isinstance(value, np.ndarray):
            array = np.ascontiguousarray(value)
            digest.update(f"{array.dtype}{array.shape}".encode())
            digest.update(array.tobytes())
        else:
            digest.update(repr(value).encode())
    return digest.hexdigest()


def episode_digest(episode: Episode) -> str:
    """Everything of an episode but its pixels, as stored (the dtypes the file holds)."""

    def cast(value: Any, dtype: Any) -> Any:
        return None if value is None else np.asarray(value, dtype=dtype)

    return digest([
        ("seed", int(episode.seed)), ("length", int(episode.length)), ("terminated", bool(episode.terminated)),
        ("truncated", bool(episode.truncated)), ("score", None if episode.score is None else float(episode.score)),
        ("actions", cast(episode.actions, np.float32)), ("rewards", cast(episode.rewards, np.float64)),
        ("states", cast(episode.states, np.float64)), ("proprio", cast(episode.proprio, np.float32)),
        ("successes", cast(episode.successes, np.bool_)), ("sim_states", cast(episode.sim_states, np.float64)),
        ("model_state", cast(episode.model_state, np.float64)),
    ])  # fmt: skip
