"""``import_lerobot``: a local LeRobot dataset (format v2.0, v2.1 or v3.0) as a demo file.

LeRobot stores one row per frame: the observation at that frame and the action taken there, in Parquet
files, with camera streams as MP4 videos (``dtype: video``) or as encoded images inside the Parquet
(``dtype: image``). v2.x keeps one Parquet (and one video per camera) per episode and lists episodes in
``meta/episodes.jsonl``; v3.0 packs many episodes per file and locates each one through
``meta/episodes/chunk-*/file-*.parquet`` (row range, video file and ``from_timestamp``).

An episode of N frames becomes N - 1 steps: the N frames are the observations (reset + after each step)
and the first N - 1 actions the actions, so frame t + 1 is what action t led to; the last action has no
resulting frame and is dropped, its ``next.reward`` added to the last kept step's and its ``next.success``
or-ed into it, so returns and success match LeRobot's. ``next.reward`` / ``next.success`` become rewards
and success flags where present; ``next.done`` on the last frame gives ``terminated`` (LeRobot does not
tell termination from truncation), else ``truncated``. Numeric ``observation.*`` features become ``states``
(concatenated, float64) and ``observation.state`` also ``proprio``. Camera frames are centre-cropped to a
square and, if ``size`` asks, resized (demo views are square), one view per camera named after its key
(``observation.images.top`` -> ``top``). The result has no simulator states, so it cannot be re-rendered.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import require
from .records import DemoMeta, Episode, View
from .writer import DemoWriter, check_writable_target

EXTRA = "lerobot"
VERSIONS = ("v2.0", "v2.1", "v3.0")
CAMERA_PREFIX = "observation.images."


def _camera_name(key: str) -> str:
    """``observation.images.top`` -> ``top``; ``observation.image`` (one camera, as in pusht) -> ``image``."""
    for prefix in (CAMERA_PREFIX, "observation."):
        if key.startswith(prefix):
            return key[len(prefix) :]
    return key


class LeRobotFolder:
    """A local LeRobot dataset folder: its ``meta/info.json``, episode list and per-episode tables.

    Args:
        root: the dataset folder (the one holding ``meta/info.json``).

    Raises:
        ValueError: not a LeRobot dataset, or a format version other than those in ``VERSIONS``.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root).expanduser()
        info_path = self.root / "meta" / "info.json"
        if not info_path.is_file():
            raise ValueError(
                f"dataset={str(self.root)!r} is not a LeRobot dataset folder (no meta/info.json); pass the folder "
                "a LeRobot dataset was downloaded or recorded to"
            )
        self.info: dict[str, Any] = json.loads(info_path.read_text())
        self.version = str(self.info.get("codebase_version", ""))
        if self.version not in VERSIONS:
            raise ValueError(
                f"{info_path}: LeRobot format {self.version or 'unknown'!r}; spark-gym reads {', '.join(VERSIONS)} "
                "(convert older datasets with LeRobot's own conversion scripts)"
            )
        self.fps = float(self.info["fps"])
        self.features: dict[str, dict[str, Any]] = self.info["features"]
        if "action" not in self.features:
            raise ValueError(f"{info_path}: the dataset has no 'action' feature, so it holds no demonstrations")
        self.cameras = [k for k, f in self.features.items() if f.get("dtype") in ("video", "image")]
        self._pq = require("pyarrow.parquet", EXTRA)
        self.episodes = self._episode_rows()
        self._table_cache: tuple[Path, Any] | None = None
        self.columns: list[str] | None = None  # Parquet columns to read (None: all); set by the importer

    def _episode_rows(self) -> list[dict[str, Any]]:
        if self.version.startswith("v2"):
            path = self.root / "meta" / "episodes.jsonl"
            if not path.is_file():
                raise ValueError(f"{self.root}: a LeRobot {self.version} dataset needs meta/episodes.jsonl")
            rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        else:
            files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
            if not files:
                raise ValueError(f"{self.root}: a LeRobot v3.0 dataset needs meta/episodes/chunk-*/file-*.parquet")
            rows = []
            for f in files:  # only the locating columns: the per-feature stats/* columns can be many
                names = self._pq.read_schema(f).names
                wanted = [n for n in names if n in ("episode_index", "length") or n.startswith(("data/", "videos/"))]
                rows += self._pq.read_table(f, columns=wanted).to_pylist()
        return sorted(rows, key=lambda r: int(r["episode_index"]))

    def _read(self, path: Path) -> Any:
        if self._table_cache is None or self._table_cache[0] != path:
            if not path.is_file():
                raise FileNotFoundError(f"LeRobot dataset {self.root}: {path} is missing")
            names = self._pq.read_schema(path).names
            wanted = None if self.columns is None else [c for c in names if c in self.columns]
            self._table_cache = (path, self._pq.read_table(path, columns=wanted))
        return self._table_cache[1]

    def frames_table(self, row: dict[str, Any]) -> dict[str, list[Any]]:
        """The episode's frame rows as columns (Python lists), sorted by ``frame_index``."""
        episode = int(row["episode_index"])
        if self.version.startswith("v2"):
            chunk = episode // int(self.info.get("chunks_size", 1000))
            path = self.root / self.info["data_path"].format(episode_chunk=chunk, episode_index=episode)
            table = self._read(path)
        else:
            chunk, file = int(row["data/chunk_index"]), int(row["data/file_index"])
            path = self.root / self.info["data_path"].format(chunk_index=chunk, file_index=file)
            table = self._read(path)
            import pyarrow.compute as pc

            table = table.filter(pc.equal(table["episode_index"], episode))
        columns = table.to_pydict()
        if not columns.get("frame_index"):
            raise ValueError(f"LeRobot dataset {self.root}: episode {episode} has no frames in {path}")
        order = np.argsort(columns["frame_index"], kind="stable")
        return {key: [values[i] for i in order] for key, values in columns.items()}

    def _image_bytes(self, cell: Any, key: str) -> bytes:
        if isinstance(cell, (bytes, bytearray)):
            return bytes(cell)
        if isinstance(cell, dict) and cell.get("bytes") is not None:
            return cell["bytes"]
        path = cell.get("path") if isinstance(cell, dict) else None
        if path:  # not embedded: a path as recorded (absolute), or one relative to the dataset
            for candidate in (Path(path), self.root / path):
                if candidate.is_file():
                    return candidate.read_bytes()
            raise FileNotFoundError(f"LeRobot dataset {self.root}: the image {path} of {key!r} is missing")
        raise ValueError(f"LeRobot dataset {self.root}: a {key!r} cell holds neither image bytes nor a path")

    def camera_frames(
        self, key: str, row: dict[str, Any], columns: dict[str, list[Any]], block: int = 256
    ) -> Iterator[np.ndarray]:
        """Camera ``key`` at the episode's frames, uint8 (n, H, W, 3) blocks of up to ``block`` frames in order."""
        if self.features[key]["dtype"] == "image":
            from PIL import Image

            cells = columns[key]
            for begin in range(0, len(cells), block):
                images = [Image.open(io.BytesIO(self._image_bytes(c, key))) for c in cells[begin : begin + block]]
                yield np.stack([np.asarray(image.convert("RGB")) for image in images])
            return
        from ..video import VideoFolder

        episode = int(row["episode_index"])
        if self.version.startswith("v2"):
            chunk = episode // int(self.info.get("chunks_size", 1000))
            path = self.root / self.info["video_path"].format(episode_chunk=chunk, video_key=key, episode_index=episode)
            start = 0.0
        else:
            if f"videos/{key}/from_timestamp" not in row:
                raise ValueError(
                    f"LeRobot dataset {self.root}: meta/episodes has no videos/{key}/* columns for episode {episode}"
                )
            chunk, file = int(row[f"videos/{key}/chunk_index"]), int(row[f"videos/{key}/file_index"])
            path = self.root / self.info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
            start = float(row[f"videos/{key}/from_timestamp"])
        if not path.is_file():
            raise FileNotFoundError(f"LeRobot dataset {self.root}: the video {path} of {key!r} is missing")
        video = VideoFolder(path)
        fps = video.fps(0)
        indices = np.rint((start + np.asarray(columns["timestamp"], np.float64)) * fps).astype(np.int64)
        for begin in range(0, len(indices), block):
            yield video.read(0, indices[begin : begin + block])


def _square(frames: np.ndarray, size: int | None) -> np.ndarray:
    """Centre-crop (N, H, W, 3) to (N, s, s, 3), s = min(H, W), then resize to ``size`` (antialiased)."""
    _, height, width, _ = frames.shape
    side = min(height, width)
    top, left = (height - side) // 2, (width - side) // 2
    frames = frames[:, top : top + side, left : left + side]
    if size is None or size == side:
        return np.ascontiguousarray(frames)
    from PIL import Image

    return np.stack([np.asarray(Image.fromarray(f).resize((size, size), Image.Resampling.BILINEAR)) for f in frames])


def _column(columns: dict[str, list[Any]], key: str, dtype: type, steps: int) -> np.ndarray:
    return np.asarray(columns[key], dtype).reshape(len(columns[key]), -1)[:steps]


def import_lerobot(
    dataset: str | os.PathLike,
    out: str | os.PathLike,
    *,
    cameras: Sequence[str] | None = None,
    size: int | None = None,
    env_id: str = "",
    overwrite: bool = False,
) -> Path:
    """Write a local LeRobot dataset as a demo file; returns its path.

    Args:
        dataset: the dataset folder (holding ``meta/info.json``), e.g. a ``huggingface-cli download`` of
            ``lerobot/pusht``.
        out: the demo file to write (``.hdf5``).
        cameras: camera feature keys (``observation.images.top``) or their short names (``top``) to import
            (default: every camera); an empty list imports no pixels.
        size: side of the square frames, pixels (default: the shorter side of each camera's frames).
        env_id: the registered env the demos belong to, if any (recorded in the file; default: none).
        overwrite: replace an existing demo file.

    Raises:
        ValueError: not a LeRobot dataset, an unsupported format version, an unknown camera, an episode
            shorter than two frames, or a bad ``size``.
        FileNotFoundError: a data or video file the metadata names is missing.
    """
    if size is not None and (isinstance(size, bool) or not isinstance(size, int) or size < 1):
        raise ValueError(f"size={size!r} must be a positive int (pixels) or None for the cameras' own size")
    if isinstance(cameras, str):
        raise TypeError(f"cameras={cameras!r}: pass a list of camera keys or names, e.g. [{cameras!r}]")
    folder = LeRobotFolder(dataset)
    keys = _camera_keys(folder, cameras)
    out = check_writable_target(out, overwrite=overwrite)
    state_keys = [
        k
        for k, f in folder.features.items()
        if k.startswith("observation.") and k not in folder.cameras and f.get("dtype") not in ("string", "bool")
    ]
    has_success = "next.success" in folder.features
    optional = ["observation.state", "next.reward", "next.success", "next.done"]
    folder.columns = ["frame_index", "episode_index", "timestamp", "action", *state_keys, *optional, *keys]
    views: list[View] = []  # the first episode's views, in camera order: the file's cameras and size
    with DemoWriter(out, overwrite=overwrite) as writer:
        for row in folder.episodes:
            episode = _episode(folder, row, keys, state_keys, size=size, has_success=has_success)
            writer.add(episode)
            views = views or list(episode.pixels)
        kwargs: dict[str, Any] = {}
        if views:
            # A LeRobot camera name is no camera of a registered env: record the cameras only when no env is named,
            # every one of them (``DemoFile.camera_frames`` and the Minari export read them all).
            names = [camera for camera, _ in views]
            cameras = {} if env_id else {"cameras": names} if len(names) > 1 else {"camera": names[0]}
            kwargs = {"image_size": views[0][1]} | cameras
        meta = DemoMeta(
            env_id=env_id,
            env_kwargs=kwargs,
            suite="",
            expert=f"lerobot ({folder.info.get('robot_type') or 'unknown robot'})",
            source=f"lerobot:{folder.root.name} (format {folder.version}, {folder.fps:g} fps)",
            has_success=has_success and writer.count > 0,
            episodes_requested=writer.count,
            episodes_tried=writer.count,
        )
        return writer.close(meta)


def _camera_keys(folder: LeRobotFolder, cameras: Sequence[str] | None) -> list[str]:
    """The feature keys of ``cameras`` (keys or short names; ``None``: every camera of the dataset)."""
    if cameras is None:
        return list(folder.cameras)
    by_name = {_camera_name(k): k for k in folder.cameras}
    unknown = [c for c in cameras if c not in folder.cameras and c not in by_name]
    if unknown:
        raise ValueError(
            f"cameras={list(cameras)!r}: {unknown} not in the dataset; it has {folder.cameras or 'no cameras'}"
        )
    return [c if c in folder.cameras else by_name[c] for c in cameras]


def _episode(
    folder: LeRobotFolder, row: dict[str, Any], keys: list[str], state_keys: list[str], *, size: int | None,
    has_success: bool,
) -> Episode:  # fmt: skip
    """One LeRobot episode (``row`` of its episode list) as N - 1 steps, the cameras ``keys`` as square views."""
    columns = folder.frames_table(row)
    _check_columns(folder, row, columns, keys, state_keys, has_success=has_success)
    frames = len(columns["frame_index"])
    steps = frames - 1
    states = np.concatenate(
        [np.zeros((frames, 0))] + [_column(columns, k, np.float64, frames) for k in state_keys], axis=1
    )
    proprio = (
        _column(columns, "observation.state", np.float32, frames)
        if "observation.state" in columns
        else np.zeros((frames, 0), np.float32)
    )
    pixels: dict[View, np.ndarray] = {}
    for key in keys:
        # Block by block, so only the cropped (and resized) frames of an episode are held at once.
        square = np.concatenate([_square(block, size) for block in folder.camera_frames(key, row, columns)])
        pixels[(_camera_name(key), square.shape[1])] = square
    rewards, successes = _rewards_and_successes(columns, steps, has_success=has_success)
    done = bool(np.asarray(columns["next.done"]).reshape(-1)[-1]) if "next.done" in columns else False
    return Episode(
        seed=-1,
        actions=_column(columns, "action", np.float32, steps),
        rewards=rewards,
        states=states,
        proprio=proprio,
        successes=successes,
        terminated=done,
        truncated=not done,
        pixels=pixels,
    )


def _check_columns(
    folder: LeRobotFolder, row: dict[str, Any], columns: dict[str, list[Any]], keys: list[str], state_keys: list[str],
    *, has_success: bool,
) -> None:  # fmt: skip
    """Raise ``ValueError`` when the episode's data lacks a column its metadata lists, or has under two frames."""
    required = ["action", "timestamp", *state_keys, *(k for k in keys if folder.features[k]["dtype"] == "image")]
    missing = [k for k in required if k not in columns] + (
        ["next.success"] if has_success and "next.success" not in columns else []
    )
    if missing:
        raise ValueError(
            f"LeRobot dataset {folder.root}: meta/info.json lists {missing} but the data of episode "
            f"{row['episode_index']} has no such column"
        )
    frames = len(columns["frame_index"])
    if frames < 2:
        raise ValueError(
            f"LeRobot dataset {folder.root}: episode {row['episode_index']} has {frames} frame(s); "
            "a demo needs at least two (an observation, an action, the next observation)"
        )


def _rewards_and_successes(
    columns: dict[str, list[Any]], steps: int, *, has_success: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """float64 (steps,) rewards and bool (steps,) success flags (``None`` without them): the dropped last
    action's reward is added to the last kept step's and its success or-ed into it."""
    rewards = np.zeros(steps)
    if "next.reward" in columns:
        all_rewards = np.asarray(columns["next.reward"], np.float64).reshape(-1)
        rewards = all_rewards[:steps].copy()
        rewards[-1] += all_rewards[steps]
    successes = None
    if has_success:
        all_successes = np.asarray(columns["next.success"], bool).reshape(-1)
        successes = all_successes[:steps].copy()
        successes[-1] |= all_successes[steps]
    return rewards, successes
