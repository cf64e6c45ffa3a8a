"""Where training clips come from: every clip source, and the registry that builds them from ``SparkConfig.data``.

A :class:`ClipSource` is a collection of clips, read frame by frame: :class:`~spark_gym.video.VideoFolder` for video
files (in :mod:`spark_gym.video`, shared with the demos), :class:`FrameArrays` for ``.npz`` / ``.h5`` rollouts,
:class:`ArrayClips` for arrays in memory, :class:`ConcatClips` for several sources as one. Sources raise
:class:`~spark_gym.video.ClipReadError` for clip data that cannot be read; the pair dataset skips such clips.

The trainer imports no simulator; environment rollouts reach it either as frame arrays or through a factory registered
under a scheme, so that ``SparkConfig.data=["<scheme>:<spec>"]`` builds the source (:func:`build_source`):

    >>> from spark_gym.trainer import register_source
    >>> register_source("rollouts", lambda spec, fps: ArrayClips(collect(spec), fps=fps))
    >>> train(SparkConfig(data=["rollouts:SparkGym/Metaworld-assembly-v0"], ...))
"""

from __future__ import annotations

import os
import re
import tokenize
import zipfile
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from spark_gym.errors import DependencyNotInstalled

from ..video import ClipReadError, VideoFolder, frame_indices
from .config import check_fps

__all__ = [
    "ArrayClips",
    "ClipReadError",
    "ClipSource",
    "ConcatClips",
    "FrameArrays",
    "SourceFactory",
    "VideoFolder",
    "build_source",
    "check_clip",
    "register_source",
    "registered_sources",
]

_HDF5_SUFFIXES = (".h5", ".hdf5")
# What reading a damaged array file raises: the zip layer (a bad CRC-32, a cut archive), zlib inside a compressed
# member, and numpy's header parser on garbage bytes (it tokenizes and evaluates the header's dict literal).
_DAMAGED = (OSError, zipfile.BadZipFile, zlib.error, ValueError, EOFError, KeyError, SyntaxError, tokenize.TokenError)


@runtime_checkable
class ClipSource(Protocol):
    """A collection of clips. Sources raise :class:`ClipReadError` for unreadable clip data, which is skipped."""

    def __len__(self) -> int: ...

    def num_frames(self, index: int) -> int:
        """Frames in clip ``index`` (may probe the file)."""
        ...

    def fps(self, index: int) -> float:
        """Frame rate of clip ``index``, frames per second."""
        ...

    def read(self, index: int, frames: Sequence[int]) -> np.ndarray:
        """uint8 (len(frames), H, W, 3) RGB frames, in the order asked."""
        ...

    def describe(self, index: int) -> str:
        """A path or name, for messages."""
        ...


def check_clip(array: Any, what: str) -> None:
    """``TypeError`` / ``ValueError`` naming ``what`` unless ``array`` is a uint8 (T, H, W, 3) numpy array, T >= 1."""
    if not isinstance(array, np.ndarray):
        hint = "; convert with tensor.numpy()" if isinstance(array, torch.Tensor) else ""
        raise TypeError(f"{what} must be a numpy uint8 array (T, H, W, 3), got {type(array).__name__}{hint}")
    _check_layout(tuple(array.shape), array.dtype, what)


def _check_layout(shape: tuple[int, ...], dtype: np.dtype, what: str) -> None:
    if dtype != np.uint8:
        raise TypeError(
            f"{what} has dtype {dtype}; frames must be uint8 (T, H, W, 3): "
            "scale floats in [0, 1] with (x * 255).round().astype(np.uint8)"
        )
    if len(shape) != 4 or shape[-1] != 3 or min(shape) < 1:
        hint = "; this looks channels-first: transpose(0, 2, 3, 1)" if len(shape) == 4 and shape[1] == 3 else ""
        raise ValueError(f"{what} has shape {shape}; frames must be uint8 (T, H, W, 3) with T >= 1{hint}")


class ArrayClips:
    """Clips held in memory, e.g. simulator rollouts.

    Args:
        clips: uint8 (T, H, W, 3) arrays, one per clip (sizes may differ).
        fps: frames per second, one for all clips or one per clip.
    """

    def __init__(self, clips: Sequence[np.ndarray], fps: float | Sequence[float] = 30.0) -> None:
        if isinstance(clips, np.ndarray):
            raise TypeError(
                f"clips must be a list of uint8 (T, H, W, 3) arrays, got one array {clips.shape}: use [clips]"
            )
        self.clips = list(clips)
        if not self.clips:
            raise ValueError("clips is empty; pass a list of uint8 (T, H, W, 3) arrays")
        for i, clip in enumerate(self.clips):
            check_clip(clip, f"clips[{i}]")
        if isinstance(fps, (Sequence, np.ndarray)):
            if len(fps) != len(self.clips):
                raise ValueError(
                    f"fps has {len(fps)} entries for {len(self.clips)} clips; pass one number or one per clip"
                )
            self.rates = [check_fps(f, f"fps[{i}]") for i, f in enumerate(fps)]
        else:
            self.rates = [check_fps(fps, "fps")] * len(self.clips)

    def __len__(self) -> int:
        return len(self.clips)

    def __repr__(self) -> str:
        return f"ArrayClips({len(self)} clips)"

    def num_frames(self, index: int) -> int:
        return int(self.clips[index].shape[0])

    def fps(self, index: int) -> float:
        return self.rates[index]

    def read(self, index: int, frames: Sequence[int]) -> np.ndarray:
        clip = self.clips[index]
        return clip[frame_indices(frames, len(clip), self.describe(index))]

    def describe(self, index: int) -> str:
        return f"ArrayClips[{index}]"


def _npy_header(handle: Any) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of an .npy stream, reading only its header."""
    version = np.lib.format.read_magic(handle)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(handle)
    elif version == (2, 0):
        shape, _, dtype = np.lib.format.read_array_header_2_0(handle)
    else:  # version 3 only adds UTF-8 field names (structured dtypes): read the array itself
        array = np.lib.format.read_array(handle, allow_pickle=False)
        shape, dtype = array.shape, array.dtype
    return tuple(shape), np.dtype(dtype)


class FrameArrays:
    """Clips stored as arrays in ``.npz`` files (or HDF5 ``.h5``/``.hdf5``, when h5py is installed).

    Each file holds one clip, uint8 (T, H, W, 3) under ``key``, and optionally its frame rate under ``"fps"`` (an
    HDF5 file may also give it as an attribute of the dataset). Headers are validated at construction (no frame
    data is loaded); a file that cannot be opened at all is skipped later, as an unreadable clip.

    Args:
        paths: files or folders (a folder gives its ``*.npz`` files, sorted; its HDF5 files if it holds no ``.npz``).
        fps: frame rate of clips that store none.
        key: the array name inside each file.
    """

    def __init__(self, paths: Sequence[str | Path] | str | Path, *, fps: float = 30.0, key: str = "frames") -> None:
        self.default_fps = check_fps(fps, "fps")
        if not isinstance(key, str) or not key:
            raise TypeError(f"key must be the array's name inside each file, e.g. 'frames', got {key!r}")
        self.key = key
        entries = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
        if not entries:
            raise ValueError("paths is empty; pass .npz files or a folder of them")
        self.paths: list[Path] = []
        for entry in entries:
            path = Path(entry).expanduser()
            if path.is_dir():
                # Hidden files are writers' staging files (half-written until renamed), never clips.
                found = sorted(_visible(path, "*.npz")) or sorted(
                    p for s in _HDF5_SUFFIXES for p in _visible(path, f"*{s}")
                )
                if not found:
                    raise ValueError(f"folder {str(path)!r} holds no .npz files; pass the folder that holds the clips")
                self.paths.extend(found)
            elif path.is_file():
                self.paths.append(path)
            else:
                raise ValueError(f"paths entry {str(path)!r} does not exist; pass .npz files or folders of them")
        self._meta: list[tuple[int, float] | str] = [self._header(p) for p in self.paths]

    def _header(self, path: Path) -> tuple[int, float] | str:
        """(frames, fps) from the file's headers, or why it cannot be opened."""
        try:
            if path.suffix.lower() in _HDF5_SUFFIXES:
                h5py = _require_h5py()
                with h5py.File(path, "r") as file:
                    names = list(file.keys())
                    dataset = file.get(self.key)
                    shape, dtype, fps = (), None, file["fps"][()] if "fps" in file else None
                    if dataset is not None:
                        shape, dtype = tuple(dataset.shape), dataset.dtype
                        fps = dataset.attrs.get("fps", fps)
            else:
                with zipfile.ZipFile(path) as archive:
                    names = [n.removesuffix(".npy") for n in archive.namelist()]
                    shape, dtype, fps = (), None, None
                    if self.key in names:
                        with archive.open(f"{self.key}.npy") as handle:
                            shape, dtype = _npy_header(handle)
                    if "fps" in names:
                        with archive.open("fps.npy") as handle:
                            fps = np.lib.format.read_array(handle, allow_pickle=False)
        except _DAMAGED as exc:
            return f"cannot open {path}: {type(exc).__name__}: {exc}"
        if dtype is None:
            raise ValueError(f"{str(path)!r} has no array {self.key!r} (it holds {names}); pass key=... to pick one")
        _check_layout(shape, dtype, f"{path}[{self.key!r}]")
        rate = self.default_fps if fps is None else check_fps(float(np.asarray(fps).reshape(-1)[0]), f"{path} fps")
        return int(shape[0]), rate

    def _meta_of(self, index: int) -> tuple[int, float]:
        meta = self._meta[index]
        if isinstance(meta, str):
            raise ClipReadError(meta)
        return meta

    def __len__(self) -> int:
        return len(self.paths)

    def __repr__(self) -> str:
        return f"FrameArrays({len(self)} files, key={self.key!r})"

    def num_frames(self, index: int) -> int:
        return self._meta_of(index)[0]

    def fps(self, index: int) -> float:
        return self._meta_of(index)[1]

    def read(self, index: int, frames: Sequence[int]) -> np.ndarray:
        order = frame_indices(frames, self.num_frames(index), self.describe(index))
        path = self.paths[index]
        try:
            if path.suffix.lower() in _HDF5_SUFFIXES:
                with _require_h5py().File(path, "r") as file:
                    # h5py fancy indexing wants increasing, unique indices: read those, then reorder.
                    wanted = np.unique(order)
                    return file[self.key][wanted][np.searchsorted(wanted, order)]
            with np.load(path, allow_pickle=False) as archive:
                return archive[self.key][order]
        except _DAMAGED as exc:
            raise ClipReadError(f"cannot read {path}: {type(exc).__name__}: {exc}") from exc

    def describe(self, index: int) -> str:
        return str(self.paths[index])


def _require_h5py() -> Any:
    try:
        import h5py
    except ImportError as exc:
        raise DependencyNotInstalled("reading .h5/.hdf5 clips needs h5py: pip install h5py (or save .npz)") from exc
    return h5py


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
    return any(next(iter(_visible(folder, pattern)), None) is not None for pattern in ("*.npz", "*.h5", "*.hdf5"))


def _visible(folder: Path, pattern: str) -> list[Path]:
    """``folder.glob(pattern)`` without hidden files (Python's glob matches them)."""
    return [p for p in folder.glob(pattern) if not p.name.startswith(".")]
