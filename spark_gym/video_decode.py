"""Frame-accurate decoding of one PyAV video stream: the machinery behind :meth:`spark_gym.video.VideoFolder.read`.

Holds :class:`ClipReadError` (the data of a clip cannot be read), :class:`Decoder` (a stream decoded forward in
runs, each frame placed by its timestamp), :class:`FrameTargets` (the frames one pass looks for and those found),
:class:`GiveUp` (a decoding mode cannot place every frame for sure), :func:`video_stream`, :func:`count_frames`
(probing without decoding) and :func:`error_reason`. Nothing here imports PyAV: callers pass open containers.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from fractions import Fraction
from typing import Any

import numpy as np

__all__ = ["ClipReadError", "Decoder", "FrameTargets", "GiveUp", "count_frames", "error_reason", "video_stream"]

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


class GiveUp(Exception):
    """This decoding mode cannot place every wanted frame for sure; ``VideoFolder.read`` tries a safer one."""


class FrameTargets:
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
                raise GiveUp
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


class Decoder:
    """A video stream of an open container, decoded forward in runs; each frame is placed by its timestamp.

    ``seek``, ``skip``: as in ``VideoFolder._decode``; ``gap``: ``VideoFolder.seek_gap_frames``.
    """

    def __init__(self, container: Any, first_pts: int, *, seek: bool, skip: bool, gap: int) -> None:
        self.container = container
        self.stream, self.rate = video_stream(container)
        self.stream.thread_type = "AUTO"
        self.context = self.stream.codec_context
        threads = _DECODE_THREADS if multiprocessing.parent_process() is None else 1
        self.context.thread_count = threads
        self.margin = _SKIP_MARGIN_FRAMES + 2 * threads
        self.start, self.time_base = first_pts, self.stream.time_base
        self.seek, self.skip, self.gap = seek, skip, gap

    def decode_run(self, targets: FrameTargets) -> tuple[Any, int] | None:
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
                raise GiveUp  # the seek overshot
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
        raise GiveUp  # no timestamps: only sequential counting from the start can place frames


def video_stream(container: Any) -> tuple[Any, Fraction]:
    """The container's first video stream and its frame rate.

    Raises:
        ClipReadError: the container has no video stream, or the stream no frame rate.
    """
    if not container.streams.video:
        raise ClipReadError("no video stream")
    stream = container.streams.video[0]
    rate = stream.average_rate or stream.guessed_rate or stream.base_rate
    if not rate or rate <= 0:
        raise ClipReadError("the video stream has no frame rate")
    return stream, Fraction(rate)


def count_frames(container: Any, stream: Any) -> tuple[int, int]:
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


def error_reason(exc: BaseException) -> str:
    """A decoding error in a few words, for a message that already names the file."""
    if isinstance(exc, ClipReadError):
        return str(exc)
    # FFmpeg's own message repeats the file name, which the caller's message already gives.
    return f"{type(exc).__name__}: {getattr(exc, 'strerror', None) or exc}"
