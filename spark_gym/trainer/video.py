"""The trainer's old home of the video reader, kept so that existing imports work: it lives in :mod:`spark_gym.video`
now (the demos read videos with it too), and this module only re-exports its names."""

from __future__ import annotations

from ..video import VIDEO_EXTENSIONS, ClipReadError, VideoFolder, frame_indices, read_list_file

__all__ = ["VIDEO_EXTENSIONS", "ClipReadError", "VideoFolder", "frame_indices", "read_list_file"]
