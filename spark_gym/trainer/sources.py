"""Where training clips come from: video folders, frame arrays, and sources registered from outside.

The trainer imports no simulator; environment rollouts reach it either as frame arrays (``.npz`` / ``.h5``) or
through a factory registered under a scheme, so that ``SparkConfig.data=["<scheme>:<spec>"]`` builds the source:

    >>> from spark_gym.trainer import register_source
    >>> register_source("rollouts", lambda spec, fps: ArrayClips(collect(spec), fps=fps))
    >>> train(SparkConfig(data=["rollouts:SparkGym/Metaworld-assembly-v0"], ...))
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .data import ClipSource, FrameArrays, VideoFolder

__all__ = ["ConcatClips", "SourceFactory", "build_source", "register_source", "registered_sources"]

SourceFactory = Callable[[str, float], ClipSource]
"""``factory(spec, fps) -> ClipSource``: ``spec`` is what follows ``<scheme>:``; ``fps`` is ``SparkConfig.data_fps``."""

_FACTORIES: dict[str, SourceFactory] = {}
_SCHEME = re.compile(r"[a-z][a-z0-9_+-]*")


def register_source(scheme: str, factory: SourceFactory) -> None:
    """Make ``"<scheme>:<spec>"`` data entries build their clips with ``factory(spec, fps)``.

    Args:
        scheme: lower-case name (letters, digits, ``_+-``; at least 2 characters, so it is never a drive letter).
        factory: called once per data entry in every training process; must return a :class:`ClipSource`.
    """
    if not isinstance(scheme, str) or len(scheme) < 2 or not _SCHEME.fullmatch(scheme):
        raise ValueError(f"scheme={scheme!r} must be a lower-case name of 2+ characters (letters, digits, _+-)")
    if not callable(factory):
        raise TypeError(f"factory must be callable (spec, fps) -> ClipSource, got {type(factory).__name__}")
    _FACTORIES[scheme] = factory


def registered_sources() -> list[str]:
    """The schemes registered so far."""
    return sorted(_FACTORIES)


class ConcatClips:
    """Several clip sources seen as one (indices run through them in order)."""

    def __init__(self, sources: list[ClipSource]) -> None:
        self.sources = sources
        self.offsets = np.cumsum([0] + [len(s) for s in sources])

    def _locate(self, index: int) -> tuple[ClipSource, int]:
        which = int(np.searchsorted(self.offsets, index, side="right") - 1)
        return self.sources[which], index - int(self.offsets[which])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def num_frames(self, index: int) -> int:
        source, local = self._locate(index)
        return source.num_frames(local)

    def fps(self, index: int) -> float:
        source, local = self._locate(index)
        return source.fps(local)

    def read(self, index: int, frames: Any) -> np.ndarray:
        source, local = self._locate(index)
        return source.read(local, frames)

    def describe(self, index: int) -> str:
        source, local = self._locate(index)
        return source.describe(local)


def _registered(entry: str, fps: float) -> ClipSource | None:
    scheme, sep, spec = entry.partition(":")
    if not sep or not _SCHEME.fullmatch(scheme) or len(scheme) < 2:
        return None
    if scheme not in _FACTORIES:
        if Path(entry).exists():
            return None
        known = ", ".join(registered_sources()) or "none registered"
        raise ValueError(
            f"data entry {entry!r} names the source scheme {scheme!r}, which is not registered ({known}); call "
            "spark_gym.trainer.register_source(scheme, factory) first, or pass a path"
        )
    source = _FACTORIES[scheme](spec, fps)
    if not isinstance(source, ClipSource):
        raise TypeError(f"the {scheme!r} source factory returned {type(source).__name__}, not a ClipSource")
    return source


def build_source(paths: list[str], fps: float) -> ClipSource:
    """Registered ``<scheme>:<spec>`` entries -> their factory's source; ``.npz`` / ``.h5`` files or folders of them
    -> ``FrameArrays``; video folders / list files -> ``VideoFolder``. Several entries are concatenated."""
    sources: list[ClipSource] = []
    for entry in paths:
        registered = _registered(str(entry), fps)
        if registered is not None:
            sources.append(registered)
            continue
        path = Path(entry)
        if not path.exists():
            raise ValueError(
                f"data path {entry!r} does not exist; pass a video folder, a list file, .npz/.h5 frame arrays or a "
                "registered <scheme>:<spec>"
            )
        if path.suffix in (".npz", ".h5", ".hdf5") or (path.is_dir() and _holds_arrays(path)):
            sources.append(FrameArrays(path, fps=fps))
        else:
            sources.append(VideoFolder(path))
    return sources[0] if len(sources) == 1 else ConcatClips(sources)


def _holds_arrays(folder: Path) -> bool:
    return any(next(folder.glob(pattern), None) is not None for pattern in ("*.npz", "*.h5", "*.hdf5"))
