"""SPARK training pairs: two frames ``(x_t, x_{t+k})`` of one clip, cropped and flipped alike.

:class:`PairDataset` turns one clip of a clip source into ``repeats`` pairs per item (the paper's repeated sampling),
with randomness a pure function of ``(seed, epoch, index)``; :func:`offset_range` and :func:`random_resized_crop` are
how it draws offsets and crop boxes. How pairs are drawn is :class:`PairSampling`, a plain config kept in
:mod:`spark_gym.trainer.config`. The clip sources live in :mod:`spark_gym.trainer.sources` (video files in
:mod:`spark_gym.video`); their names are re-exported here, where they used to live.

Example:
    >>> dataset = PairDataset(VideoFolder("kinetics400/train"), PairSampling())
    >>> dataset.check(limit=1000)          # fail fast on a wrong folder or a broken copy
    >>> dataset.set_epoch(epoch)           # before iterating each epoch
    >>> dataset[0]["frames"].shape
    torch.Size([4, 2, 3, 224, 224])
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..video import VIDEO_EXTENSIONS, ClipReadError, VideoFolder
from .config import PairSampling, check_fps
from .sources import ArrayClips, ClipSource, FrameArrays, check_clip

__all__ = [
    "VIDEO_EXTENSIONS",
    "ArrayClips",
    "ClipReadError",
    "ClipSource",
    "FrameArrays",
    "PairDataset",
    "PairSampling",
    "VideoFolder",
    "offset_range",
    "random_resized_crop",
]


def offset_range(fps: float, sampling: PairSampling) -> tuple[int, int]:
    """``[min, max]`` offset in frames of a clip at ``fps``, converted from ``sampling``'s reference rate.

    Each bound is ``min_offset * fps / reference_fps`` (resp. ``max_offset``) rounded half up, at least 1.
    """
    scale = check_fps(fps, "fps") / sampling.reference_fps
    low = max(1, math.floor(sampling.min_offset * scale + 0.5))
    return low, max(low, math.floor(sampling.max_offset * scale + 0.5))


def _named(description: str, reason: str) -> str:
    """``description: reason``, unless the reason names the clip already."""
    return reason if description in reason else f"{description}: {reason}"


def _check_epoch(epoch: Any) -> int:
    if isinstance(epoch, bool) or not isinstance(epoch, (int, np.integer)) or epoch < 0:
        raise ValueError(f"epoch must be a non-negative integer, got {epoch!r}")
    return int(epoch)


def random_resized_crop(
    rng: np.random.Generator, height: int, width: int, scale: tuple[float, float], ratio: tuple[float, float]
) -> tuple[int, int, int, int]:
    """torchvision's RandomResizedCrop box, drawn from ``rng``: (top, left, height, width) in pixels."""
    area = height * width
    log_ratio = (math.log(ratio[0]), math.log(ratio[1]))
    for _ in range(10):
        target = area * rng.uniform(scale[0], scale[1])
        aspect = math.exp(rng.uniform(*log_ratio))
        w, h = round(math.sqrt(target * aspect)), round(math.sqrt(target / aspect))
        if 0 < w <= width and 0 < h <= height:
            return int(rng.integers(0, height - h + 1)), int(rng.integers(0, width - w + 1)), h, w
    # Fall back to a centre crop of the whole frame, clamped to the allowed aspect ratios.
    w, h = width, height
    if width / height < ratio[0]:
        h = round(width / ratio[0])
    elif width / height > ratio[1]:
        w = round(height * ratio[1])
    return (height - h) // 2, (width - w) // 2, h, w


class PairDataset(torch.utils.data.Dataset):
    """Items of ``repeats`` training pairs, one decoded clip per item; ``len`` is the number of clips.

    Item ``i`` uses clip ``i``; a clip that is unusable (too short for the minimum offset, or unreadable) is skipped
    in favour of the next usable one, deterministically. For each pair the offset ``k`` is uniform over
    :func:`offset_range` (capped at ``T - 1`` for short clips), then ``t`` uniform over ``[0, T - 1 - k]``. One crop
    box and one flip are drawn per pair and applied to both frames; the crop is resized to ``image_size`` with
    antialiased bilinear interpolation on uint8 (torchvision's RandomResizedCrop default; bicubic overshoots).

    Randomness is a pure function of ``(seed, epoch, i)``, whatever the DataLoader's worker layout. The epoch set by
    :meth:`set_epoch` is per process (workers never race on it): call it before creating the DataLoader's iterator,
    or, with ``persistent_workers=True``, inside the workers (e.g. a wrapper dataset that calls ``sample(i, epoch)``).

    Args:
        source: the clips.
        sampling: offsets, repeats and augmentation (default :class:`PairSampling`).
        seed: a non-negative integer.
        max_bad_fraction: :meth:`check` fails when more than this fraction of the clips it probes is unusable.

    Items are dicts:
        ``frames``: float32 (repeats, 2, 3, S, S) in [0, 1]; pair ``j`` is ``[x_t, x_{t+k}]``.
        ``offsets``: int64 (repeats,) ``k`` in frames of the clip. ``times``: int64 (repeats, 2) frame indices.
        ``boxes``: int64 (repeats, 4) crop boxes (top, left, height, width) in source pixels.
        ``flips``: bool (repeats,), whether the pair was flipped horizontally (after the crop). ``clip``: int.
    """

    def __init__(
        self,
        source: ClipSource,
        sampling: PairSampling | None = None,
        *,
        seed: int = 0,
        max_bad_fraction: float = 0.5,
    ) -> None:
        missing = [m for m in ("__len__", "num_frames", "fps", "read", "describe") if not hasattr(source, m)]
        if missing:
            raise TypeError(
                f"source must be a ClipSource (VideoFolder, FrameArrays, ArrayClips), got {type(source).__name__} "
                f"without {', '.join(missing)}"
            )
        self.sampling = PairSampling() if sampling is None else sampling
        if not isinstance(self.sampling, PairSampling):
            raise TypeError(f"sampling must be a PairSampling, got {type(sampling).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if not 0 <= max_bad_fraction <= 1:
            raise ValueError(f"max_bad_fraction must lie in [0, 1], got {max_bad_fraction!r}")
        self.source, self.seed, self.max_bad_fraction = source, int(seed), float(max_bad_fraction)
        if len(source) == 0:
            raise ValueError(f"source {source!r} holds no clips; expected uint8 (T, H, W, 3) clips or video files")
        self._epoch = 0
        self._info: dict[int, tuple[int, float] | str] = {}
        self._skipped: dict[str, str] = {}
        if len(source) == 1:  # one clip is cheap to probe, and a short one would make every item fail
            reason = self._clip_info(0)
            if isinstance(reason, str):
                raise ValueError(f"the only clip is unusable: {source.describe(0)}: {reason}")

    def __len__(self) -> int:
        return len(self.source)

    @property
    def epoch(self) -> int:
        return self._epoch

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose samples ``__getitem__`` draws (in this process); call before iterating."""
        self._epoch = _check_epoch(epoch)

    @property
    def skipped(self) -> dict[str, str]:
        """Clips skipped so far in this process: description -> reason."""
        return dict(self._skipped)

    def _clip_info(self, clip: int) -> tuple[int, float] | str:
        """(frames, fps) of a usable clip, else the reason it is not; cached, and a function of the clip alone."""
        info = self._info.get(clip)
        if info is None:
            try:
                frames, fps = int(self.source.num_frames(clip)), float(self.source.fps(clip))
                low = offset_range(fps, self.sampling)[0]
                info = (frames, fps)
                if frames <= low:
                    info = (
                        f"too short: {frames} frames at {fps:g} fps, the minimum offset ({self.sampling.min_offset} "
                        f"frames at {self.sampling.reference_fps:g} fps) needs {low + 1}; lower "
                        "PairSampling.min_offset or drop the clip"
                    )
            except OSError as exc:  # ClipReadError included
                info = str(exc)
            self._info[clip] = info
        if isinstance(info, str):
            self._skipped[self.source.describe(clip)] = info
        return info

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.sample(index, self._epoch)

    def sample(self, index: int, epoch: int) -> dict[str, Any]:
        """Item ``index`` of epoch ``epoch`` (what ``__getitem__`` returns after ``set_epoch(epoch)``)."""
        count = len(self.source)
        if not -count <= index < count:
            raise IndexError(f"index {index} is out of range for {count} clips")
        index %= count
        seeds = np.random.SeedSequence((self.seed, _check_epoch(epoch), index))
        rng = np.random.Generator(np.random.PCG64(seeds))
        reasons = []
        for attempt in range(count):
            clip = (index + attempt) % count
            info = self._clip_info(clip)
            item = info if isinstance(info, str) else self._sample(rng, clip, *info)
            if isinstance(item, str):
                reasons.append(_named(self.source.describe(clip), item))
                continue
            return item
        raise ValueError(f"all {count} clips unusable: {'; '.join(reasons[:3])}")

    def _sample(self, rng: np.random.Generator, clip: int, frames: int, fps: float) -> dict[str, Any] | str:
        """One item from ``clip``, or the reason its frames could not be read."""
        sampling, repeats = self.sampling, self.sampling.repeats
        low, high = offset_range(fps, sampling)
        offsets = rng.integers(low, min(high, frames - 1) + 1, size=repeats)
        starts = rng.integers(0, frames - offsets)
        times = np.stack([starts, starts + offsets], axis=1)
        wanted = np.unique(times)
        try:
            decoded = self.source.read(clip, wanted)
        except OSError as exc:  # ClipReadError included
            reason = self._skipped[self.source.describe(clip)] = f"read failed: {exc}"
            return reason
        check_clip(decoded, f"{type(self.source).__name__}.read() output for {self.source.describe(clip)}")
        if len(decoded) != len(wanted):
            raise ValueError(f"{self.source.describe(clip)}: read() gave {len(decoded)} frames for {len(wanted)} asked")
        height, width = decoded.shape[1:3]
        size = sampling.image_size
        slots = np.searchsorted(wanted, times)
        out = torch.empty((repeats, 2, 3, size, size), dtype=torch.float32)
        boxes = np.empty((repeats, 4), dtype=np.int64)
        flips = np.zeros(repeats, dtype=bool)
        for j in range(repeats):
            top, left, h, w = boxes[j] = random_resized_crop(
                rng, height, width, sampling.crop_scale, sampling.crop_ratio
            )
            flips[j] = sampling.flip and rng.random() < 0.5
            # A channels-last uint8 view: torch's antialiased bilinear resize is ~5x faster on uint8 than on float,
            # and rounds to the nearest level (at most 0.5 / 255 off).
            pair = torch.from_numpy(np.ascontiguousarray(decoded[slots[j], top : top + h, left : left + w]))
            pair = pair.permute(0, 3, 1, 2)
            if (h, w) != (size, size):
                pair = F.interpolate(pair, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
            out[j] = pair.flip(-1) if flips[j] else pair
        return {
            "frames": out.div_(255.0),
            "offsets": torch.from_numpy(offsets.astype(np.int64)),
            "times": torch.from_numpy(times.astype(np.int64)),
            "boxes": torch.from_numpy(boxes),
            "flips": torch.from_numpy(flips),
            "clip": clip,
        }

    def check(self, limit: int | None = None) -> dict[str, str]:
        """Probe clips (length, frame rate and a decode of frame 0) and fail fast on a broken dataset.

        Args:
            limit: probe only the first ``limit`` clips (all when None).

        Returns:
            The unusable clips probed: description -> reason.

        Raises:
            ValueError: no probed clip is usable, or more than ``max_bad_fraction`` of them are not.
        """
        count = len(self.source) if limit is None else min(int(limit), len(self.source))
        if limit is not None and (isinstance(limit, bool) or int(limit) < 1):
            raise ValueError(f"limit must be a positive number of clips or None, got {limit!r}")
        bad: dict[str, str] = {}
        for clip in range(count):
            info = self._clip_info(clip)
            if isinstance(info, str):
                bad[self.source.describe(clip)] = info
                continue
            try:
                self.source.read(clip, [0])
            except OSError as exc:
                # Reported, not cached: whether an item can use the clip depends only on the frames it draws.
                bad[self.source.describe(clip)] = self._skipped[self.source.describe(clip)] = f"read failed: {exc}"
        scope = "" if count == len(self.source) else f" (checked the first {count} of {len(self.source)})"
        examples = "; ".join(_named(name, why) for name, why in list(bad.items())[:3])
        if len(bad) == count:
            raise ValueError(f"all {count} clips unusable: {examples}{scope}")
        if len(bad) > self.max_bad_fraction * count:
            raise ValueError(
                f"{len(bad)} of {count} clips unusable, more than max_bad_fraction={self.max_bad_fraction:g}: "
                f"{examples}{scope}; fix or remove those files, or raise max_bad_fraction"
            )
        return bad
