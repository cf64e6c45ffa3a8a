"""Frames -> CLS features with a shared, frozen encoder."""

from __future__ import annotations

import os
import threading
from typing import Any

import numpy as np

_SHARED: dict[tuple[str, str], Any] = {}
_LOCK = threading.Lock()


def shared_encoder(spec: str | os.PathLike[str], device: str) -> Any:
    """Load ``spec`` once per (spec, device) in this process; every wrapper then uses that one model."""
    from spark_gym.encoders import load_encoder

    key = (os.fspath(spec), device)
    with _LOCK:
        if key not in _SHARED:
            _SHARED[key] = load_encoder(spec, device=device)
        return _SHARED[key]


class FrameEncoder:
    """Encodes batches of frames with a frozen encoder, one forward per call.

    Args:
        encoder: a preset name, ``"hf:<id>"``, a saved directory or a loaded ``SparkEncoder``
            (used as it is, not copied).
        device: where to run; ``None`` keeps a loaded encoder's device (``"cpu"`` for a spec).
        dtype: ``"float32"`` or ``"bfloat16"`` autocast.
        channels_first: frames arrive (B, 3, H, W) rather than (B, H, W, 3).
        owner: the wrapper's name, for messages.
    """

    def __init__(
        self,
        encoder: Any,
        *,
        device: str | None,
        dtype: str,
        channels_first: bool,
        owner: str,
    ) -> None:
        import torch

        from spark_gym.encoders.encoder import SparkEncoder, dtype_name, parse_device, parse_dtype

        self._torch = torch
        self.dtype = parse_dtype(dtype)
        if isinstance(encoder, SparkEncoder):
            if device is not None and parse_device(device) != encoder.device:
                raise ValueError(
                    f"{owner}: device={device!r} but the given encoder lives on {encoder.device}; move it first "
                    f"(encoder.to({device!r})) or pass the encoder spec string instead"
                )
            self.encoder = encoder
        else:
            resolved = parse_device("cpu" if device is None else device)
            self.encoder = shared_encoder(encoder, str(resolved))
        self.device = str(self.encoder.device)
        self.dtype_name = dtype_name(self.dtype)
        self.channels_first = channels_first

    @property
    def embed_dim(self) -> int:
        return self.encoder.embed_dim

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        """Encode frames: uint8 or [0, 1] float, (B, H, W, 3) or (B, 3, H, W) -> float32 (B, D)."""
        torch = self._torch
        batch = torch.from_numpy(np.ascontiguousarray(frames))
        if batch.is_floating_point():
            if not self.channels_first:
                batch = batch.permute(0, 3, 1, 2)
        elif self.channels_first:
            batch = batch.permute(0, 2, 3, 1)
        with torch.inference_mode():
            cls = self.encoder(batch, dtype=self.dtype).cls
        return cls.float().cpu().numpy()
