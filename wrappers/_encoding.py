"""Frames -> per-frame features (CLS, pooled or patch-token grid) with a shared, frozen encoder."""

from __future__ import annotations

import os
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._kinds import FeatureKind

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
        features: which output becomes a frame's feature (:class:`~spark_gym.wrappers.FeatureKind` or its spec:
            ``"cls"``, ``"mean"``, ``"cls+mean"``, ``"tokens:KxK"``).
    """

    def __init__(
        self,
        encoder: Any,
        *,
        device: str | None,
        dtype: str,
        channels_first: bool,
        owner: str,
        features: str | FeatureKind = "cls",
    ) -> None:
        from spark_gym.encoders.encoder import SparkEncoder, dtype_name, parse_device, parse_dtype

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
        self.kind = FeatureKind.parse(features, owner)
        self.kind.check_encoder(self.encoder, owner)
        self.device = str(self.encoder.device)
        self.dtype_name = dtype_name(self.dtype)
        self.channels_first = channels_first

    @property
    def embed_dim(self) -> int:
        """D, the encoder's token width."""
        return self.encoder.embed_dim

    @property
    def feature_dim(self) -> int:
        """F, one frame's feature width (D for ``cls`` and ``mean``, 2 D for ``cls+mean``, D K^2 for tokens)."""
        return self.kind.dim(self.encoder.embed_dim)

    def __deepcopy__(self, memo: dict[int, Any]) -> FrameEncoder:
        """A copy that shares the encoder: wrapped envs copy without copying the model's weights."""
        twin = object.__new__(FrameEncoder)  # not copy.copy: that would go through __reduce__ (reload by spec)
        twin.__dict__.update(self.__dict__)
        memo[id(self)] = twin
        return twin

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled by the encoder's spec (a preset or a saved directory), loaded again where it is unpickled:
        subprocesses get the spec, never pickled weights."""
        spec = str(self.encoder.source)
        if not _loadable(spec):
            raise TypeError(
                f"cannot pickle a wrapper whose encoder ({spec!r}) exists only in memory: save it "
                "(encoder.save_pretrained('dir')) and wrap with encoder='dir', which pickles as that path"
            )
        fingerprint = self.encoder.fingerprint(provenance=False)
        preprocess = self.encoder.preprocess_config.to_dict()  # a centre crop is not part of the spec
        args = (spec, self.device, self.dtype_name, self.channels_first, fingerprint, preprocess, self.kind.spec)
        return (_by_spec, args)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        """Encode frames: uint8 or [0, 1] float, (B, H, W, 3) or (B, 3, H, W) -> float32 (B, F)."""
        import torch

        batch = torch.from_numpy(np.ascontiguousarray(frames))
        if batch.is_floating_point():
            if not self.channels_first:
                batch = batch.permute(0, 3, 1, 2)
        elif self.channels_first:
            batch = batch.permute(0, 2, 3, 1)
        with torch.inference_mode():
            features = self.kind.extract(self.encoder(batch, dtype=self.dtype))
        return features.float().cpu().numpy()

    def encode_views(self, views: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Several cameras' frames of the same B envs -> one float32 (B, F) per camera.

        Views of one shape and dtype go through a single forward of C x B frames; views of different sizes get one
        forward per shape (the encoder resizes every frame to its own input, so the features match either way).
        """
        if len(views) == 1:
            return [self(views[0])]
        groups: dict[tuple[Any, ...], list[int]] = {}
        for index, view in enumerate(views):
            groups.setdefault((view.shape, view.dtype.str), []).append(index)
        out: list[np.ndarray | None] = [None] * len(views)
        for members in groups.values():
            encoded = self(np.concatenate([views[i] for i in members])) if len(members) > 1 else None
            for position, index in enumerate(members):
                if encoded is None:
                    out[index] = self(views[index])
                else:
                    rows = len(views[index])
                    out[index] = encoded[position * rows : (position + 1) * rows]
        return [view for view in out if view is not None]


def _loadable(spec: str) -> bool:
    from spark_gym.encoders import list_encoders

    return spec in list_encoders() or spec.startswith("hf:") or Path(spec).is_dir()


def _by_spec(spec: str, device: str, dtype: str, channels_first: bool, fingerprint: str,
             preprocess: dict[str, Any], features: str = "cls") -> FrameEncoder:  # fmt: skip
    from spark_gym.encoders.registry import PreprocessConfig

    frames = FrameEncoder(spec, device=device, dtype=dtype, channels_first=channels_first, owner="unpickled wrapper",
                          features=features)  # fmt: skip
    if frames.encoder.preprocess_config.to_dict() != preprocess:
        frames.encoder = frames.encoder.with_preprocess(PreprocessConfig.from_dict(preprocess))
    if frames.encoder.fingerprint(provenance=False) != fingerprint:
        raise ValueError(
            f"the wrapper was pickled with an encoder named {spec!r} whose weights differ from what {spec!r} loads "
            "here (changed in memory, or another version on this machine); save the encoder (save_pretrained) and "
            "wrap with its directory"
        )
    return frames
