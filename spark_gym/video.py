"""Video clips decoded with PyAV: listing a video tree or a list file, and frame-accurate reads.

Shared by the trainer (training clips) and the demos (LeRobot videos) without either importing the other. PyAV is
imported on first use, so importing this module needs only numpy, the standard library and ``spark_gym.errors``.

Holds :class:`VideoFolder` (videos as indexed clips: ``num_frames``, ``fps``, ``read``), :class:`ClipReadError` (the
data of a clip cannot be read), :func:`frame_indices` (validates requested frame indices), :func:`read_list_file`
(paths listed one a line) and :data:`VIDEO_EXTENSIONS`.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from spark_gym.errors import require

__all__ = ["VIDEO_EXTENSIONS", "ClipReadError", "VideoFolder", "frame_indices", "read_list_file"]

VIDEO_EXTENSIONS: tuple[str, ...] = (".mp4", ".avi", ".mkv", ".webm", ".mov")
# Decoder threads: a few help a lone process; in a child process (a DataLoader worker) the workers already fill
# the cores, and more threads per decoder only contend.
_DECODE_THREADS = min(4, os.cpu_count() or 1)
# Skipping non-reference frames stops this many frames before a wanted one, plus two per decoder thread (frame
# threads delay output). Too small a margin costs a second decode (detected), never a wrong frame.
_SKIP_MARGIN_FRAMES = 8


class ClipReadError(OSError):
    """A clip's data could not be read (corrupt or truncated file, no video stream, zero frames).

    Clip sources raise it for problems of the data itself, never for bad arguments; the trainer's ``PairDataset``
    skips such clips.
    """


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
                stream, rate = _video_stream(container)
                height, width = stream.codec_context.height, stream.codec_context.width
                count, first_pts = _count_frames(container, stream)
        except (av.FFmpegError, OSError, ClipReadError) as exc:
            self._meta[index] = message = f"cannot open {path}: {_reason(exc)}"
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
            raise ClipReadError(f"cannot decode {self.describe(index)}: {_reason(exc)}") from exc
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
        targets = _Targets(wanted, lambda frame: reformatter.reformat(frame, format="rgb24", threads=1).to_ndarray())
        with av.open(str(self.paths[index])) as container:
            decoder = _Decoder(container, self._probe(index).first_pts, seek=seek, skip=skip, gap=self.seek_gap_frames)
            try:
                while not targets.done:
                    ended = decoder.decode_run(targets)
                    if ended is not None:
                        self._take_tail(index, targets, *ended)
            except _GiveUp:
                return None
        return targets.found

    def _take_tail(self, index: int, targets: _Targets, last: Any, last_index: int) -> None:
        """The stream ended before the wanted frames did: tolerate a frame or two of rounding at the very end, no more
        (a truncated file)."""
        if targets.skipped:
            raise _GiveUp  # the missing frames may have been skipped ones
        if last is None or targets.next - last_index > 2:
            raise ClipReadError(
                f"{self.describe(index)} ends at frame {last_index} but frame {targets.next} was asked for (the "
                f"header says {self.num_frames(index)} frames; truncated file?)"
            )
        targets.fill(last)


class _GiveUp(Exception):
    """This decoding mode cannot place every wanted frame for sure; ``VideoFolder.read`` tries a safer one."""


class _Targets:
    """The frames one decoding pass looks for (sorted, unique indices) and the RGB frames found so far."""

    def __init__(self, wanted: np.ndarray, rgb: Callable[[Any], np.ndarray]) -> None:
        self.wanted, self.rgb = wanted, rgb
        self.found: dict[int, np.ndarray] = {}
        self.pos = 0  # wanted[pos] is the next frame to find
        self.skipped = False  # non-reference frames were skipped at some point

    @property
    def done(self) -> bool:
        return self.pos == len(self.wanted)

    @property
    def next(self) -> int:
        return int(self.wanted[self.pos])

    def place(self, frame: Any, current: int, last: Any) -> None:
        """Take ``frame``, decoded as index ``current`` (``last``: the frame decoded before it in this run, or None)."""
        # A variable frame rate leaves some indices without a frame of their own: the frame on screen at that time
        # (the previous one; the first frame for times before it) stands in. A skipped non-reference frame would look
        # the same, so then decode again without skipping.
        while not self.done and self.next < current:
            if self.skipped:
                raise _GiveUp
            self._take(frame if last is None else last)
        if not self.done and self.next == current:
            self._take(frame)

    def fill(self, frame: Any) -> None:
        """``frame`` stands in for every frame still wanted."""
        tail = self.rgb(frame)
        for i in self.wanted[self.pos :]:
            self.found[int(i)] = tail
        self.pos = len(self.wanted)

    def _take(self, frame: Any) -> None:
        self.found[self.next] = self.rgb(frame)
        self.pos += 1


class _Decoder:
    """A video stream of an open container, decoded forward in runs; each frame is placed by its timestamp.

    ``seek``, ``skip``: as in ``VideoFolder._decode``; ``gap``: ``VideoFolder.seek_gap_frames``.
    """

    def __init__(self, container: Any, first_pts: int, *, seek: bool, skip: bool, gap: int) -> None:
        self.container = container
        self.stream, self.rate = _video_stream(container)
        self.stream.thread_type = "AUTO"
        self.context = self.stream.codec_context
        threads = _DECODE_THREADS if multiprocessing.parent_process() is None else 1
        self.context.thread_count = threads
        self.margin = _SKIP_MARGIN_FRAMES + 2 * threads
        self.start, self.time_base = first_pts, self.stream.time_base
        self.seek, self.skip, self.gap = seek, skip, gap

    def decode_run(self, targets: _Targets) -> tuple[Any, int] | None:
        """Decode until every target is found or the next one is more than ``gap`` frames ahead (None: call again,
        which seeks), or until the stream ends: then (the last frame decoded or None, its index or -1)."""
        target, found_before = targets.next, targets.pos
        seeked = self.seek and target > 0
        if seeked:
            self._seek_before(target)
        last, last_index = None, -1
        for frame in self.container.decode(self.stream):
            current = self._index_of(frame, last_index)
            if last is None and seeked and current > target:
                raise _GiveUp  # the seek overshot
            targets.place(frame, current, last)
            last, last_index = frame, current
            if targets.done:
                return None
            # Seek again only once this run has found a frame: a seek lands on the keyframe before its target, which
            # may lie more than a gap before it (a long keyframe interval), and seeking there again never ends.
            if self.seek and targets.pos > found_before and targets.next - current > self.gap:
                return None
            if self.skip:
                # Non-reference frames (about half of an x264 stream) are needed by no other frame; skip them only
                # far from the next wanted frame, beyond the decoder's reordering and threading.
                far = targets.next - current > self.margin
                self.context.skip_frame = "NONREF" if far else "DEFAULT"
                targets.skipped = targets.skipped or far
        return last, last_index

    def _seek_before(self, target: int) -> None:
        # Half a frame early, so rounding of the target's own timestamp cannot put the seek past it.
        offset = int((target - 0.5) / self.rate / self.time_base)
        self.container.seek(self.start + offset, stream=self.stream, backward=True)
        if self.skip:
            self.context.skip_frame = "DEFAULT"

    def _index_of(self, frame: Any, last_index: int) -> int:
        if frame.pts is not None:
            return round(Fraction(frame.pts - self.start) * self.time_base * self.rate)
        if not self.seek:
            return last_index + 1
        raise _GiveUp  # no timestamps: only sequential counting from the start can place frames


def _video_stream(container: Any) -> tuple[Any, Fraction]:
    if not container.streams.video:
        raise ClipReadError("no video stream")
    stream = container.streams.video[0]
    rate = stream.average_rate or stream.guessed_rate or stream.base_rate
    if not rate or rate <= 0:
        raise ClipReadError("the video stream has no frame rate")
    return stream, Fraction(rate)


def _count_frames(container: Any, stream: Any) -> tuple[int, int]:
    """(frames, the pts of frame 0) of ``stream``, from its header and its first packets (no decoding)."""
    count = stream.frames
    # Frame 0 is the first frame shown, the smallest timestamp among the first packets (decode order): an AVI with
    # B-frames starts at pts 1 while its stream start_time says 0.
    first_pts, seen = None, 0
    for packet in container.demux(stream):
        if packet.size:
            seen += 1
            if packet.pts is not None and seen <= 32:
                first_pts = packet.pts if first_pts is None else min(first_pts, packet.pts)
        # Matroska/WebM headers carry no frame count: demuxing (no decoding) counts one packet a frame.
        if seen >= 32 and count > 0:
            break
    if count <= 0:
        count = seen
    if first_pts is None:
        first_pts = stream.start_time or 0
    return count, first_pts


def _reason(exc: BaseException) -> str:
    if isinstance(exc, ClipReadError):
        return str(exc)
    # FFmpeg's own message repeats the file name, which the caller's message already gives.
    return f"{type(exc).__name__}: {getattr(exc, 'strerror', None) or exc}"
