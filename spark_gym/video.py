"""Video clips decoded with PyAV: listing a video tree or a list file, and frame-accurate reads.

Shared by the trainer (training clips) and the demos (LeRobot videos) without either importing the other. PyAV is
imported on first use, so importing this module needs only numpy, the standard library, ``spark_gym.errors`` and
``spark_gym.video_decode`` (the frame-accurate decoding of one stream, which ``VideoFolder.read`` drives).

Holds :class:`VideoFolder` (videos as indexed clips: ``num_frames``, ``fps``, ``read``), :class:`ClipReadError` (the
data of a clip cannot be read; defined in ``spark_gym.video_decode``), :func:`frame_indices` (validates requested
frame indices), :func:`read_list_file` (paths listed one a line) and :data:`VIDEO_EXTENSIONS`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from spark_gym.errors import require
from spark_gym.video_decode import (
    ClipReadError,
    Decoder,
    FrameTargets,
    GiveUp,
    count_frames,
    error_reason,
    video_stream,
)

__all__ = ["VIDEO_EXTENSIONS", "ClipReadError", "VideoFolder", "frame_indices", "read_list_file"]

VIDEO_EXTENSIONS: tuple[str, ...] = (".mp4", ".avi", ".mkv", ".webm", ".mov")


def frame_indices(frames: Sequence[int] | np.ndarray, num_frames: int, clip: str) -> np.ndarray:
    """Validate frame indices and return them as int64 (N,), in the order given.

    Raises:
        TypeError: ``frames`` is not a 1-D sequence of integers.
        IndexError: an index is outside ``[0, num_frames)``.
    """
    array = np.asarray(frames)
    if array.ndim != 1 or not (array.size == 0 or np.issubdtype(array.dtype, np.integer)):
        raise TypeError(f"frames must be a 1-D sequence of integer frame indices, got {array.dtype} {array.shape}")
    array = array.astype(np.int64, copy=False)
    bad = array[(array < 0) | (array >= num_frames)]
    if bad.size:
        raise IndexError(
            f"frame {int(bad[0])} is out of range for {clip}, which has {num_frames} frames (0..{num_frames - 1})"
        )
    return array


def read_list_file(path: Path, what: str) -> list[Path]:
    """Paths listed in a text file, one a line; relative ones resolve against the file's folder.

    Blank lines and lines starting with ``#`` are ignored. ``what`` names the expected files in messages.

    Raises:
        ValueError: the file lists nothing, or names files that do not exist (the first few are named).
    """
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{str(path)!r} is neither {what} nor a UTF-8 text file listing one path per line") from exc
    paths = []
    for line in lines:
        entry = line.strip()
        if entry and not entry.startswith("#"):
            listed = Path(entry).expanduser()
            paths.append(listed if listed.is_absolute() else path.parent / listed)
    if not paths:
        raise ValueError(f"list file {str(path)!r} names no files; write one path to {what} per line")
    missing = [p for p in paths if not p.is_file()]
    if missing:
        shown = ", ".join(repr(str(p)) for p in missing[:5])
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise ValueError(
            f"list file {str(path)!r} names {len(missing)} missing file(s): {shown}{more}; "
            "fix or remove those lines (relative paths resolve against the list file's folder)"
        )
    return paths


def _walk_sorted(root: Path, extensions: tuple[str, ...]) -> list[Path]:
    found = []
    # os.walk with followlinks: datasets are often assembled from symlinked folders, which Path.rglob skips.
    for folder, dirs, files in os.walk(root, followlinks=True):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for name in files:
            # Hidden files include macOS '._x.mp4' resource forks, which copy along with datasets and never decode.
            if not name.startswith(".") and name.lower().endswith(extensions):
                found.append(Path(folder) / name)
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


class _Meta(NamedTuple):
    frames: int
    fps: float
    height: int
    width: int
    first_pts: int  # in the stream's time base


class VideoFolder:
    """Video files decoded with PyAV: a folder tree, a single video, or a list file.

    Args:
        root_or_list: a folder (a Kinetics-style ``root/<class>/<video>`` tree or any tree: every file with a video
            extension, sorted by relative path, hidden files skipped), a single video file, or a text file listing
            one video path per line (relative paths resolve against its folder; blank lines and ``#`` comments are
            ignored).
        extensions: file name endings counted as videos (case-insensitive).

    Clip lengths and frame rates are probed lazily, on first use, from the container (no decoding) and cached.
    ``read`` is frame-accurate: frame ``i`` is the frame whose timestamp is ``i / fps`` after the stream's start.
    """

    #: A wanted frame this many frames past the last one decoded is reached by a new seek instead of decoding on.
    #: 256 exceeds x264's default keyframe interval (250), so the seek almost always skips whole GOPs.
    seek_gap_frames: int = 256

    def __init__(self, root_or_list: str | Path, *, extensions: Sequence[str] = VIDEO_EXTENSIONS) -> None:
        if isinstance(extensions, str) or not extensions or not all(isinstance(e, str) and e for e in extensions):
            raise TypeError(
                f"extensions must be a non-empty sequence of suffixes such as ('.mp4',), got {extensions!r}"
            )
        self.extensions = tuple(e.lower() if e.startswith(".") else f".{e.lower()}" for e in extensions)
        if not isinstance(root_or_list, (str, os.PathLike)):
            raise TypeError(f"root_or_list must be a path (str or Path), got {type(root_or_list).__name__}")
        self.root = Path(root_or_list).expanduser()
        if not self.root.exists():
            raise ValueError(
                f"root_or_list {str(self.root)!r} does not exist; pass a folder of videos (e.g. a Kinetics "
                "root/<class>/<video>.mp4 tree), a video file, or a text file listing one video path per line"
            )
        if self.root.is_dir():
            self.paths = _walk_sorted(self.root, self.extensions)
            if not self.paths:
                raise ValueError(
                    f"folder {str(self.root)!r} holds no video files (looked for {', '.join(self.extensions)} at any "
                    "depth); point root_or_list at the dataset's root or pass extensions=..."
                )
        elif self.root.suffix.lower() in self.extensions:
            self.paths = [self.root]
        else:
            self.paths = read_list_file(self.root, "a video")
        self._meta: dict[int, _Meta | str] = {}

    def __len__(self) -> int:
        return len(self.paths)

    def __repr__(self) -> str:
        return f"VideoFolder({str(self.root)!r}, {len(self)} videos)"

    def describe(self, index: int) -> str:
        """The video's path."""
        return str(self.paths[index])

    def num_frames(self, index: int) -> int:
        """Frames in video ``index``, from the container header (or by counting packets where it has none).

        Raises:
            ClipReadError: the file cannot be opened, has no video stream or no frames.
        """
        return self._probe(index)[0]

    def fps(self, index: int) -> float:
        """The video's average frame rate, frames per second."""
        return self._probe(index)[1]

    def _probe(self, index: int) -> _Meta:
        cached = self._meta.get(index)
        if isinstance(cached, str):
            raise ClipReadError(cached)
        if cached is not None:
            return cached
        av = require("av", "train")
        path = self.paths[index]
        try:
            with av.open(str(path)) as container:
                stream, rate = video_stream(container)
                height, width = stream.codec_context.height, stream.codec_context.width
                count, first_pts = count_frames(container, stream)
        except (av.FFmpegError, OSError, ClipReadError) as exc:
            self._meta[index] = message = f"cannot open {path}: {error_reason(exc)}"
            raise ClipReadError(message) from exc
        if count <= 0:
            self._meta[index] = message = f"{path} has no video frames"
            raise ClipReadError(message)
        self._meta[index] = meta = _Meta(count, float(rate), height, width, first_pts)
        return meta

    def read(self, index: int, frames: Sequence[int] | np.ndarray) -> np.ndarray:
        """Decode the frames ``frames`` of video ``index``.

        Seeks to the keyframe before the first wanted frame, decodes forward and takes frames by the index computed
        from their timestamp (``round((pts - start) * time_base * fps)``), seeking again across gaps longer than
        ``seek_gap_frames``. Only wanted frames are converted to RGB.

        Args:
            index: which video.
            frames: frame indices in ``[0, num_frames)``, any order, repeats allowed.

        Returns:
            uint8 (len(frames), H, W, 3) RGB, in the order asked.

        Raises:
            ClipReadError: the file is corrupt or ends before a wanted frame.
        """
        count, _, height, width, _ = self._probe(index)
        wanted_order = frame_indices(frames, count, self.describe(index))
        if wanted_order.size == 0:
            return np.empty((0, height, width, 3), np.uint8)
        wanted = np.unique(wanted_order)
        av = require("av", "train")
        try:
            # Fastest first; each fallback is safer: None means "this mode could not place every frame for sure".
            for seek, skip in ((True, True), (True, False), (False, False)):
                decoded = self._decode(av, index, wanted, seek=seek, skip=skip)
                if decoded is not None:
                    break
            assert decoded is not None  # the last mode never gives up
            out = np.stack([decoded[int(i)] for i in wanted])
        except ClipReadError:
            raise
        except (av.FFmpegError, OSError) as exc:
            raise ClipReadError(f"cannot decode {self.describe(index)}: {error_reason(exc)}") from exc
        except ValueError as exc:  # np.stack: the frame size changed mid-stream
            raise ClipReadError(f"cannot decode {self.describe(index)}: {exc}") from exc
        return out[np.searchsorted(wanted, wanted_order)]

    def _decode(
        self, av: Any, index: int, wanted: np.ndarray, *, seek: bool, skip: bool
    ) -> dict[int, np.ndarray] | None:
        """Sorted unique ``wanted`` -> {frame index: uint8 (H, W, 3)}.

        ``seek``: seek to the keyframe before each run of wanted frames (else decode from the start, and count frames
        without timestamps). ``skip``: skip non-reference frames while far from the next wanted frame. Returns None
        when a seek overshot, or when a frame had to stand in for a missing index while skipping was on.
        """
        # A reformatter of our own: PyAV's shared per-thread one keeps swscale worker threads, which a forked
        # DataLoader worker inherits dead, and its next conversion hangs.
        reformatter = av.video.reformatter.VideoReformatter()
        targets = FrameTargets(
            wanted, lambda frame: reformatter.reformat(frame, format="rgb24", threads=1).to_ndarray()
        )
        with av.open(str(self.paths[index])) as container:
            decoder = Decoder(container, self._probe(index).first_pts, seek=seek, skip=skip, gap=self.seek_gap_frames)
            try:
                while not targets.done:
                    ended = decoder.decode_run(targets)
                    if ended is not None:
                        self._take_tail(index, targets, *ended)
            except GiveUp:
                return None
        return targets.found

    def _take_tail(self, index: int, targets: FrameTargets, last: Any, last_index: int) -> None:
        """The stream ended before the wanted frames did: tolerate a frame or two of rounding at the very end, no more
        (a truncated file)."""
        if targets.skipped:
            raise GiveUp  # the missing frames may have been skipped ones
        if last is None or targets.next - last_index > 2:
            raise ClipReadError(
                f"{self.describe(index)} ends at frame {last_index} but frame {targets.next} was asked for (the "
                f"header says {self.num_frames(index)} frames; truncated file?)"
            )
        targets.fill(last)
