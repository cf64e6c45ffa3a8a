"""Writing demo files crash-safely: episode by episode into a staging file beside the target, renamed into place.

A reader never sees a half-written file, and a failed write (or a writer that died) leaves the folder as it was;
two writers racing for one path keep both results. The layout written is described in
:mod:`spark_gym.demos.storage`, which reads it back.

Holds :class:`DemoWriter`, :func:`write_demos` (a list of episodes at once), :func:`update_demos` (edit a copy,
then rename it into place), :func:`write_pixels` (one view's frames into an episode group) and
:func:`check_writable_target`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..files import publish_file, remove_stale_staging, staging_path
from .digests import digest, episode_digest
from .records import DemoMeta, Episode, View
from .storage import DemoFile, _h5py, _pixel_path

LOG = logging.getLogger(__name__)

__all__ = ["DemoWriter", "check_writable_target", "update_demos", "write_demos", "write_pixels"]
# fletcher32: HDF5's own per-chunk checksum, verified on every read (a damaged chunk raises instead of loading).
_NUMERIC = {"compression": "gzip", "compression_opts": 4, "shuffle": True, "fletcher32": True}


def _write_episode(group: Any, episode: Episode) -> None:
    T = episode.length
    attrs: dict[str, Any] = {"seed": int(episode.seed), "length": T, "terminated": bool(episode.terminated)}
    attrs["truncated"] = bool(episode.truncated)
    attrs["return"] = episode.episode_return
    if episode.successes is not None:
        attrs["success"] = bool(episode.success)
    if episode.score is not None:
        attrs["score"] = float(episode.score)
    # Checked on every read: HDF5's checksums do not cover every byte (a damaged link name or heap reads silently).
    attrs["sha256"] = episode_digest(episode)
    group.attrs.update(attrs)
    arrays = {
        "actions": (episode.actions, np.float32, (T, -1)),
        "rewards": (episode.rewards, np.float64, (T,)),
        "states": (episode.states, np.float64, (T + 1, -1)),
        "proprio": (episode.proprio, np.float32, (T + 1, -1)),
        "successes": (episode.successes, np.bool_, (T,)),
        "sim_states": (episode.sim_states, np.float64, (T + 1, -1)),
        "model_state": (episode.model_state, np.float64, (-1,)),
    }
    for name, (value, dtype, shape) in arrays.items():
        if value is None:
            continue
        value = np.asarray(value, dtype=dtype)
        expected = tuple(value.shape[i] if n == -1 else n for i, n in enumerate(shape))
        if value.ndim != len(shape) or value.shape != expected:
            raise ValueError(f"episode {name} has shape {value.shape}, expected {shape} with T={T} (-1: any)")
        if name == "proprio" and value.shape[1] == 0:
            continue  # no proprio: the reader gives (T+1, 0)
        group.create_dataset(name, data=value, chunks=value.shape if value.size else None, **_NUMERIC)
    for view, frames in episode.pixels.items():
        write_pixels(group, view, frames)


def write_pixels(group: Any, view: View, frames: np.ndarray, render_quality: str | None = None) -> None:
    """Write (or replace) one view's frames, uint8 (T+1, S, S, 3), into an episode group."""
    frames = np.asarray(frames)
    size = int(view[1])
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != (size, size, 3):
        expected = f"uint8 (T+1, {size}, {size}, 3)"
        raise ValueError(f"pixels for view {view} must be {expected}, not {frames.dtype} {frames.shape}")
    path = _pixel_path(view)
    if path in group:
        del group[path]
    dataset = group.create_dataset(path, data=frames, chunks=(1, size, size, 3), compression="gzip", compression_opts=4,
                                   fletcher32=True)  # fmt: skip
    dataset.attrs["sha256"] = digest([("pixels", frames)])
    if "views" in group.attrs:
        views = {tuple(v) for v in json.loads(group.attrs["views"])}
    else:  # a file from before the list was kept: what the group holds now
        views = {(c, int(z)) for c, sizes in group.get("pixels", {}).items() for z in sizes}
    views |= {(view[0], size)}
    group.attrs["views"] = json.dumps(sorted(views))  # what the group must list when read (a lost link is damage)
    if render_quality is not None:
        dataset.attrs["render_quality"] = render_quality


def _temp_beside(path: Path) -> Path:
    return staging_path(path)


def check_writable_target(path: str | os.PathLike, *, overwrite: bool = False, argument: str = "out") -> Path:
    """Check that a demo file can be written at ``path`` (its folder is created if missing).

    Raises:
        ValueError: the folder cannot be made or written to, the file exists (without ``overwrite``), or what
            is there is not a spark-gym demo file (never overwritten).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(_temp_beside(path), "wb") as probe:
            probe_path = probe.name
        os.unlink(probe_path)
    except OSError as exc:
        raise ValueError(f"{argument}={str(path)!r} is not writable ({exc}); pick a folder you can write to") from exc
    if path.exists():
        if not overwrite:
            raise ValueError(f"{argument}={str(path)!r} exists; pass overwrite=True (--overwrite) to replace it")
        DemoFile(path).close()  # refuses anything that is not a readable demo file
    return path


class DemoWriter:
    """Writes a demo file episode by episode into a temporary file, renamed into place by ``close``.

    Args:
        path: the target file.
        overwrite: replace an existing demo file there.

    Example:
        >>> with DemoWriter("demos/x.hdf5") as writer:
        ...     writer.add(episode)
        ...     writer.close(meta)
    """

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False) -> None:
        self.path = check_writable_target(path, overwrite=overwrite)
        self.overwrite = overwrite
        for stale in remove_stale_staging(self.path):
            LOG.warning("removed %s, a demo file left half-written by a writer that died", stale)
        self._temp = _temp_beside(self.path)
        # libver "latest": HDF5 1.10+ metadata with checksums (a damaged chunk index would otherwise read as zeros)
        self._file = _h5py().File(self._temp, "w", libver="latest")
        self._file.create_group("episodes")
        self.count = 0

    def add(self, episode: Episode) -> None:
        """Append one episode."""
        _write_episode(self._file["episodes"].create_group(f"{self.count:06d}"), episode)
        self.count += 1

    def close(self, meta: DemoMeta) -> Path:
        """Write the root attributes, flush, and move the file into place.

        Raises:
            FileExistsError: without ``overwrite``, another writer created the target meanwhile (checked atomically:
                neither result is replaced); this writer's demos are kept beside it, under the name given.
        """
        self._file.attrs.update(meta.to_attrs())
        self._file.attrs["episodes"] = self.count
        self._file.attrs["model_state_fields"] = json.dumps(_model_fields())
        self._file.close()
        try:
            return publish_file(self._temp, self.path, replace=self.overwrite)
        except FileExistsError:
            kept = self.path.with_name(f"{self.path.stem}.{os.getpid()}-{uuid.uuid4().hex[:6]}{self.path.suffix}")
            publish_file(self._temp, kept, replace=False)
            raise FileExistsError(
                f"{str(self.path)!r} was created by another writer while this one collected; it was not replaced. "
                f"These {self.count} episodes were kept as {str(kept)!r}: compare, then rename one or pass overwrite"
            ) from None

    def abort(self) -> None:
        """Drop what was written; the target is left as it was."""
        with contextlib.suppress(Exception):
            self._file.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._temp)

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._temp.exists():
            self.abort()


def _model_fields() -> list[str]:
    from ..envs.base import MODEL_STATE_FIELDS

    return list(MODEL_STATE_FIELDS)


def write_demos(path: str | os.PathLike, meta: DemoMeta, episodes: list[Episode], *, overwrite: bool = False) -> Path:
    """Write ``episodes`` with ``meta`` to ``path`` atomically; returns the path."""
    with DemoWriter(path, overwrite=overwrite) as writer:
        for episode in episodes:
            writer.add(episode)
        return writer.close(meta)


@contextlib.contextmanager
def update_demos(path: str | os.PathLike, out: str | os.PathLike | None = None) -> Iterator[Any]:
    """Edit a copy of a demo file (an ``h5py.File`` opened for appending), then rename it to ``out``.

    ``out`` defaults to ``path`` (in place). On an error the copy is deleted and nothing changes.
    """
    DemoFile(path).close()
    target = Path(path if out is None else out)
    if target.resolve() != Path(path).resolve():
        check_writable_target(target, overwrite=True, argument="out")  # never replaces a foreign file
    temp = _temp_beside(target)
    try:
        shutil.copyfile(path, temp)
        with _h5py().File(temp, "a") as file:
            yield file
        os.replace(temp, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)
