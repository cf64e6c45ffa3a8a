"""The on-disk demo format: one HDF5 file per task, versioned, written atomically.

Layout (format ``"spark-gym-demos"``, version ``FORMAT_VERSION`` = 1)::

    /                       attrs: format, format_version, env_id, env_kwargs (JSON: image_size, camera or
                            cameras (a multi-camera env), render_quality), suite, expert, noise, seed, episodes,
                            episodes_requested, episodes_tried, has_success, sim_state_spec, model_state_fields (JSON),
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
        pixels/<camera>/<S> uint8 (T+1, S, S, 3) optional frames; attrs render_quality (one per camera and size:
                            a multi-camera env's cameras are views side by side)

Step ``t`` pairs ``states[t]`` / ``pixels[t]`` (what the policy saw) with ``actions[t]``; index ``T`` is the
final observation. ``sim_states`` plus ``model_state`` re-render any camera at any size (the frames equal
the live ones bit for bit) and restore the physics of any step; ``seed`` replays the episode from reset.
Files are written (by :mod:`spark_gym.demos.writer`) to a temporary file beside the target and renamed into
place, so a reader never sees a half-written file and a failed write leaves the folder as it was.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import require
from .digests import Damaged, digest, episode_digest
from .records import FORMAT_NAME, FORMAT_VERSION, SIM_STATE_SPEC, DemoMeta, Episode, View, library_versions

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "SIM_STATE_SPEC",
    "DemoFile",
    "DemoMeta",
    "Episode",
    "View",
    "library_versions",
    "load_demos",
    "read_meta",
]
# Moved to spark_gym.demos.writer; still importable from here, with a DeprecationWarning (see __getattr__).
_MOVED_TO_WRITER = ("DemoWriter", "check_writable_target", "update_demos", "write_demos", "write_pixels")


def __getattr__(name: str) -> Any:
    if name in _MOVED_TO_WRITER:
        warnings.warn(
            f"spark_gym.demos.storage.{name} moved to spark_gym.demos.writer; import it from there",
            DeprecationWarning,
            stacklevel=2,
        )
        # A lazy import by name: the writer imports this module, so a plain import here would be a cycle.
        return getattr(importlib.import_module("spark_gym.demos.writer"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _h5py() -> Any:
    return require("h5py", "demos")


def _pixel_path(view: View) -> str:
    return f"pixels/{view[0]}/{int(view[1])}"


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

    def camera_frames(
        self, index: int, cameras: Sequence[str] | None = None, size: int | None = None
    ) -> dict[str, np.ndarray]:
        """Episode ``index``'s frames of several cameras at one size, read together: camera -> frames.

        Args:
            index: the episode.
            cameras: camera names (``None``: the file's cameras, ``meta.cameras``), in the order wanted.
            size: frame side, pixels (``None``: the file's ``image_size``).

        Returns:
            camera -> uint8 (T+1, size, size, 3), in the order of ``cameras``.

        Raises:
            ValueError: a view is not stored (render it: ``spark-gym demos render --cameras ...``), or the file
                names no camera and ``cameras`` is ``None``.

        Example:
            >>> with DemoFile("demos/Kitchen-micro-open-v0.hdf5") as demos:
            ...     frames = demos.camera_frames(0, ["left_cap2", "right_cap2"], 224)
        """
        if isinstance(cameras, str):
            raise TypeError(f"cameras={cameras!r} must be a list of camera names, e.g. cameras=[{cameras!r}]")
        cameras = self.meta.cameras if cameras is None else tuple(cameras)
        if not cameras:
            raise ValueError(f"{str(self.path)!r} names no camera in its env_kwargs: pass cameras=[...]")
        if size is None:
            if "image_size" not in self.meta.env_kwargs:
                raise ValueError(f"{str(self.path)!r} records no image_size in its env_kwargs: pass size=...")
            size = int(self.meta.env_kwargs["image_size"])
        views = [(camera, int(size)) for camera in cameras]
        return self.episode(index, pixels=views).camera_frames(cameras, int(size))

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
