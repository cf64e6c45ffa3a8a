"""The on-disk demo format: one HDF5 file per task, versioned, written atomically.

Layout (format ``"spark-gym-demos"``, version ``FORMAT_VERSION`` = 1)::

    /                       attrs: format, format_version, env_id, env_kwargs (JSON: image_size, camera,
                            render_quality), suite, expert, noise, seed, episodes, episodes_requested,
                            episodes_tried, has_success, sim_state_spec, model_state_fields (JSON),
                            versions (JSON: spark-gym, mujoco, the suite's package...), source, created
    /episodes/000000        attrs: seed, length T, terminated, truncated, success (final step; absent
                            without success), score (DMC: return / 1000), return
        actions             float32 (T, A)      the actions taken
        rewards             float64 (T,)        the rewards received
        successes           bool (T,)           info["success"] after each step (absent without success)
        states              float64 (T+1, S)    info["state"] at reset and after each step (oracle state)
        proprio             float32 (T+1, P)    obs["proprio"] (absent where the task has none)
        sim_states          float64 (T+1, N)    env.get_sim_state() at reset and after each step
        model_state         float64 (M,)        env.get_model_state() after reset
        pixels/<camera>/<S> uint8 (T+1, S, S, 3) optional frames; attrs render_quality

Step ``t`` pairs ``states[t]`` / ``pixels[t]`` (what the policy saw) with ``actions[t]``; index ``T`` is the
final observation. ``sim_states`` plus ``model_state`` re-render any camera at any size (the frames equal
the live ones bit for bit) and restore the physics of any step; ``seed`` replays the episode from reset.
Files are written to a temporary file beside the target and renamed into place, so a reader never sees a
half-written file and a failed write leaves the folder as it was.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import require
from ..files import publish_file, remove_stale_staging, staging_path
from .digests import Damaged, digest, episode_digest
from .records import FORMAT_NAME, FORMAT_VERSION, SIM_STATE_SPEC, DemoMeta, Episode, View, library_versions

LOG = logging.getLogger(__name__)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "SIM_STATE_SPEC",
    "DemoFile",
    "DemoMeta",
    "DemoWriter",
    "Episode",
    "View",
    "check_writable_target",
    "library_versions",
    "load_demos",
    "read_meta",
    "update_demos",
    "write_demos",
    "write_pixels",
]
# fletcher32: HDF5's own per-chunk checksum, verified on every read (a damaged chunk raises instead of loading).
_NUMERIC = {"compression": "gzip", "compression_opts": 4, "shuffle": True, "fletcher32": True}


def _h5py() -> Any:
    return require("h5py", "demos")


def _pixel_path(view: View) -> str:
    return f"pixels/{view[0]}/{int(view[1])}"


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


class DemoFile:
    """A demo file opened for reading; refuses truncated, foreign and newer files with a clear error.

    Args:
        path: a file written by :class:`DemoWriter` (``spark-gym demos collect``).

    Attributes:
        meta: the file's :class:`DemoMeta`.
        views: the pixel views ``(camera, size)`` stored for every episode.
        has_sim_states: whether episodes carry simulator states (needed to re-render).

    Example:
        >>> with DemoFile("demos/Metaworld-assembly-v0.hdf5") as demos:
        ...     print(demos.meta.env_id, len(demos), demos.views)
        ...     first = demos.episode(0, pixels=False)
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"demos={str(self.path)!r}: no such file (collect with: spark-gym demos collect)")
        h5py = _h5py()
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise ValueError(
                f"{str(self.path)!r} is not a readable HDF5 file ({exc}): it is truncated or corrupt (an interrupted "
                "copy?) or not a spark-gym demo file; collect it again with spark-gym demos collect"
            ) from exc
        try:
            self._check()
        except Exception:
            self._file.close()
            raise
        try:
            self.meta = DemoMeta.from_attrs(self._file.attrs)
        except KeyError:
            missing = [f.name for f in dataclasses.fields(DemoMeta) if f.name not in self._file.attrs]
            self._file.close()
            raise ValueError(
                f"{str(self.path)!r} is a damaged spark-gym demo file: its root attribute(s) {missing} are missing; "
                f"collect the demos again (spark-gym demos collect --out {self.path} --overwrite)"
            ) from None
        self._names = sorted(self._file["episodes"].keys())

    def _check(self) -> None:
        attrs, where = self._file.attrs, repr(str(self.path))
        if attrs.get("format") != FORMAT_NAME:
            raise ValueError(
                f"{where} is an HDF5 file but not a spark-gym demo file (its 'format' attribute is "
                f"{attrs.get('format')!r}, expected {FORMAT_NAME!r}); for Minari datasets use import_minari"
            )
        version = int(attrs.get("format_version", -1))
        if version > FORMAT_VERSION:
            raise ValueError(
                f"{where} has demo format version {version}, newer than this spark-gym reads ({FORMAT_VERSION}): "
                "upgrade spark-gym"
            )
        if version < 1 or "episodes" not in self._file or "episodes" not in attrs:
            raise ValueError(f"{where} is an incomplete spark-gym demo file (format version {version})")
        if len(self._file["episodes"]) != int(attrs["episodes"]):
            raise ValueError(
                f"{where} is damaged: it records {int(attrs['episodes'])} episodes but holds "
                f"{len(self._file['episodes'])}"
            )

    def __len__(self) -> int:
        return len(self._names)

    @property
    def views(self) -> list[View]:
        """Pixel views ``(camera, size)`` present in every episode, sorted."""
        common: set[View] | None = None
        for name in self._names:
            group = self._file["episodes"][name]
            here = set()
            if "pixels" in group:
                for camera, sizes in group["pixels"].items():
                    here.update((camera, int(size)) for size in sizes)
            common = here if common is None else common & here
        return sorted(common or ())

    @property
    def has_sim_states(self) -> bool:
        return all("sim_states" in self._file["episodes"][name] for name in self._names)

    def episode(self, index: int, *, pixels: bool | View | list[View] = True) -> Episode:
        """Read episode ``index``; ``pixels``: True (every stored view), False, or the view(s) to read.

        Raises:
            ValueError: the episode's data is damaged (HDF5's per-chunk checksums or decompression failed).
        """
        if not 0 <= index < len(self._names):
            raise IndexError(f"episode index {index} out of range: the file holds {len(self._names)} episodes")
        try:
            return self._read_episode(index, pixels)
        # h5py's checksum failures surface as OSError, KeyError or RuntimeError; a damaged structure as the others.
        except (OSError, KeyError, RuntimeError, TypeError, Damaged) as exc:
            raise ValueError(
                f"{str(self.path)!r}: episode {index} is damaged ({exc}); the file was truncated or changed on disk. "
                "Collect the demos again (spark-gym demos collect ... --overwrite) or restore the file"
            ) from exc

    def _read_episode(self, index: int, pixels: bool | View | list[View]) -> Episode:
        group = self._file["episodes"][self._names[index]]
        attrs = group.attrs

        def read(name: str) -> np.ndarray | None:
            return group[name][()] if name in group else None

        T = int(attrs["length"])
        proprio = read("proprio")
        episode = Episode(
            seed=int(attrs["seed"]),
            actions=read("actions"),
            rewards=read("rewards"),
            states=read("states"),
            proprio=np.zeros((T + 1, 0), np.float32) if proprio is None else proprio,
            successes=read("successes"),
            sim_states=read("sim_states"),
            model_state=read("model_state"),
            terminated=bool(attrs["terminated"]),
            truncated=bool(attrs["truncated"]),
            score=float(attrs["score"]) if "score" in attrs else None,
        )
        if "sha256" in attrs and episode_digest(episode) != attrs["sha256"]:  # files before digests have none
            raise Damaged("its arrays do not match their SHA-256")
        listed = sorted((c, int(s)) for c, sizes in group.get("pixels", {}).items() for s in sizes)
        if "views" in attrs and listed != sorted(tuple(v) for v in json.loads(attrs["views"])):
            raise Damaged(f"it lists the views {listed}, not the {attrs['views']} it was written with")
        if pixels is True:
            wanted = listed
        elif pixels is False:
            wanted = []
        else:
            wanted = [pixels] if isinstance(pixels, tuple) else list(pixels)
        for view in wanted:
            path = _pixel_path(view)
            if path not in group:
                raise ValueError(
                    f"{str(self.path)!r} has no pixels for camera={view[0]!r} size={view[1]} (stored: "
                    f"{self.views or 'none'}); render them: spark-gym demos render --demos {self.path} "
                    f"--camera {view[0]} --size {view[1]}"
                )
            frames = group[path][()]
            if "sha256" in group[path].attrs and digest([("pixels", frames)]) != group[path].attrs["sha256"]:
                raise Damaged(f"the {view} frames do not match their SHA-256")
            episode.pixels[(view[0], int(view[1]))] = frames
        return episode

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> DemoFile:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def load_demos(path: str | os.PathLike, *, pixels: bool | View | list[View] = True) -> list[Episode]:
    """Every episode of a demo file (see :meth:`DemoFile.episode` for ``pixels``)."""
    with DemoFile(path) as demos:
        return [demos.episode(i, pixels=pixels) for i in range(len(demos))]


def read_meta(path: str | os.PathLike) -> DemoMeta:
    """A demo file's :class:`DemoMeta`."""
    with DemoFile(path) as demos:
        return demos.meta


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
