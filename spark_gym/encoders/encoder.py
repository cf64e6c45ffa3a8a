"""``SparkEncoder``: one contract over every supported vision backbone."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.utils.checkpoint
from torch import nn

from ..files import file_sha256, remove_stale_staging, replace_directory, staging_path
from .families import Family
from .preprocess import Normalizer, as_image_tensor, resize_and_crop
from .registry import PreprocessConfig

META_FILE = "spark_encoder.json"
META_FORMAT = "spark-gym-encoder"
META_VERSION = 1

_DTYPES = {"float32": torch.float32, "fp32": torch.float32, "bfloat16": torch.bfloat16, "bf16": torch.bfloat16}


@dataclass
class EncoderOutput:
    """What an encoder returns.

    Attributes:
        cls: float (B, D), the compact feature: the CLS token after the final norm (SigLIP, which has
            no CLS token: the attention-pooling head's output).
        patches: float (B, N, D) patch tokens after the final norm, in raster order; (B, K, D) when
            ``forward_tokens`` was given ``keep``.
    """

    cls: torch.Tensor
    patches: torch.Tensor


def parse_dtype(dtype: str | torch.dtype) -> torch.dtype:
    """``"float32"``/``"bfloat16"`` (or the torch dtypes) -> torch dtype; ``ValueError`` otherwise."""
    if isinstance(dtype, torch.dtype) and dtype in (torch.float32, torch.bfloat16):
        return dtype
    if isinstance(dtype, str) and dtype in _DTYPES:
        return _DTYPES[dtype]
    raise ValueError(
        f"dtype={dtype!r} is not supported; use 'float32' or 'bfloat16' (weights stay float32, "
        "bfloat16 runs the forward under autocast)"
    )


def dtype_name(dtype: torch.dtype) -> str:
    return "bfloat16" if dtype == torch.bfloat16 else "float32"


def parse_device(device: str | torch.device) -> torch.device:
    """A validated torch device; ``ValueError`` naming the fix for bad strings or absent accelerators."""
    if isinstance(device, torch.device):
        parsed = device
    elif isinstance(device, str):
        try:
            parsed = torch.device(device)
        except RuntimeError:
            raise ValueError(
                f"device={device!r} is not a torch device string; use 'cpu', 'cuda', 'cuda:1' or 'mps'"
            ) from None
    else:
        raise TypeError(f"device must be a string such as 'cpu' or 'cuda', got {type(device).__name__}")
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device={device!r} but CUDA is not available here (CPU-only torch or no GPU); use 'cpu'")
        if parsed.index is not None and parsed.index >= torch.cuda.device_count():
            raise ValueError(f"device={device!r} but only {torch.cuda.device_count()} CUDA device(s) exist")
    elif parsed.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"device={device!r} but MPS is not available here; use 'cpu'")
    elif parsed.type not in ("cpu", "cuda", "mps"):
        raise ValueError(f"device={device!r}: only 'cpu', 'cuda' and 'mps' devices are supported")
    return parsed


class SparkEncoder(nn.Module):
    """A vision backbone behind the spark-gym contract.

    Built by :func:`spark_gym.encoders.load_encoder`; wraps the backend's own model (``backbone``)
    and runs its modules unchanged.

    Example:
        >>> enc = load_encoder("vit-micro-random")
        >>> out = enc(np.zeros((2, 32, 32, 3), np.uint8))
        >>> out.cls.shape, out.patches.shape
        (torch.Size([2, 64]), torch.Size([2, 16, 64]))
    """

    def __init__(
        self,
        backbone: nn.Module,
        family: Family,
        preprocess: PreprocessConfig,
        *,
        source: str,
        base: str,
        dtype: str | torch.dtype = "float32",
        provenance: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.backbone = backbone
        self.family = family
        self.preprocess_config = preprocess
        self.normalizer = Normalizer(preprocess)
        self.source = source
        self.base = base
        self.dtype = parse_dtype(dtype)
        self.provenance: dict[str, Any] = dict(provenance or {})
        # Recompute each block's activations in the backward pass (training memory); no effect without gradients.
        self.gradient_checkpointing = False
        self.eval()

    # -- geometry ------------------------------------------------------------------------------
    @property
    def embed_dim(self) -> int:
        """Width D of ``cls`` and ``patches``."""
        return int(self.backbone.config.hidden_size)

    @property
    def patch_size(self) -> int:
        return int(self.backbone.config.patch_size)

    @property
    def image_size(self) -> int:
        """Side of the square input the blocks see, pixels."""
        return self.preprocess_config.image_size

    @property
    def grid_size(self) -> int:
        return self.image_size // self.patch_size

    @property
    def num_patches(self) -> int:
        """N, patches per image."""
        return self.grid_size**2

    @property
    def blocks(self) -> nn.ModuleList:
        """The backbone's transformer blocks, in order (the backend's own modules)."""
        return self.family.blocks(self.backbone)

    @property
    def device(self) -> torch.device:
        return next(self.backbone.parameters()).device

    def with_centre_crop(self, fraction: float) -> SparkEncoder:
        """The same weights behind CortexBench's and R3M's image pipeline: a frame is resized (bicubic) so its
        shorter side is ``round(S / fraction)`` and its central S x S is kept (0.875 = 224 / 256 at S = 224).

        Render frames at ``round(S / fraction)`` px, as those papers do, and the resize is the identity. Frames
        already at S x S pass through uncropped (as for every encoder). The new encoder shares every parameter with
        this one; its metadata (and so feature-cache keys) records the crop.

        Raises:
            ValueError: ``fraction`` is not in (0, 1].
        """
        if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
            raise ValueError(f"with_centre_crop: fraction={fraction!r} must be in (0, 1], e.g. 224 / 256 = 0.875")
        config = dataclasses.replace(
            self.preprocess_config, resize_size=round(self.image_size / fraction), interpolation="bicubic"
        )
        return self.with_preprocess(config)

    def with_preprocess(self, config: PreprocessConfig) -> SparkEncoder:
        """The same weights (shared, not copied) behind another image pipeline ``config``."""
        twin = SparkEncoder(self.backbone, self.family, config, source=self.source, base=self.base,
                            dtype=self.dtype, provenance=self.provenance)  # fmt: skip
        twin.gradient_checkpointing = self.gradient_checkpointing
        twin.train(self.training)
        return twin.to(self.device)

    # -- the contract --------------------------------------------------------------------------
    def pixel_values(self, images: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Raw frames -> normalised float (B, 3, S, S) on the encoder's device.

        Args:
            images: uint8 (B, H, W, 3), or float (B, 3, H, W) in [0, 1]. Frames at S x S are not resized.
        """
        tensor = as_image_tensor(images, self.device)
        return self.normalizer(resize_and_crop(tensor, self.preprocess_config))

    def embed(self, images: np.ndarray | torch.Tensor, *, dtype: str | torch.dtype | None = None) -> torch.Tensor:
        """Patch embeddings plus position encodings, float (B, N, D), without the CLS token."""
        with self._autocast(dtype):
            return self.family.embeddings(self.backbone, self.pixel_values(images))

    def forward_tokens(
        self,
        tokens: torch.Tensor,
        keep: torch.Tensor | None = None,
        *,
        dtype: str | torch.dtype | None = None,
    ) -> EncoderOutput:
        """Run the blocks and final norm on (a subset of) embedded patches.

        Args:
            tokens: float (B, N, D) from :meth:`embed` (or any subset of its patches).
            keep: optional int64 indices of the patches to keep, (K,) for every image or (B, K) per
                image; the blocks then see only the CLS token and those K patches, as SPARK's hints do.
            dtype: override the encoder's compute dtype for this call.

        Returns:
            ``EncoderOutput`` with ``patches`` of shape (B, K, D) in ``keep`` order when given.
        """
        if tokens.ndim != 3 or tokens.shape[-1] != self.embed_dim:
            raise ValueError(f"tokens must be (B, N, {self.embed_dim}), got shape {tuple(tokens.shape)}")
        if keep is not None:
            tokens = _gather_patches(tokens, keep)
        with self._autocast(dtype):
            prefix = self.family.prefix(self.backbone)
            seq = tokens if prefix is None else torch.cat([prefix.expand(tokens.shape[0], -1, -1), tokens], dim=1)
            hidden = self.family.pre_blocks(self.backbone, seq)
            checkpointing = self.gradient_checkpointing and torch.is_grad_enabled()
            for block in self.blocks:
                if checkpointing:
                    hidden = torch.utils.checkpoint.checkpoint(block, hidden, None, use_reentrant=False)
                else:
                    hidden = block(hidden, None)
            cls, patches = self.family.finish(self.backbone, hidden)
        return EncoderOutput(cls=cls, patches=patches)

    def forward(self, images: np.ndarray | torch.Tensor, *, dtype: str | torch.dtype | None = None) -> EncoderOutput:
        """Encode frames.

        Args:
            images: uint8 (B, H, W, 3), or float (B, 3, H, W) in [0, 1].
            dtype: ``"float32"`` or ``"bfloat16"`` (autocast) for this call; default: the encoder's.

        Returns:
            ``EncoderOutput(cls (B, D), patches (B, N, D))``.
        """
        with self._autocast(dtype):
            return self.forward_tokens(self.embed(images))

    @contextlib.contextmanager
    def _autocast(self, dtype: str | torch.dtype | None) -> Iterator[None]:
        compute = self.dtype if dtype is None else parse_dtype(dtype)
        if compute == torch.float32:
            yield
            return
        with torch.autocast(device_type=self.device.type, dtype=compute):
            yield

    # -- persistence ---------------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        from spark_gym.version import __version__

        return {
            "format": META_FORMAT,
            "format_version": META_VERSION,
            "family": self.family.name,
            "model_class": self.family.model_class,
            "model_type": self.backbone.config.model_type,
            "embed_dim": self.embed_dim,
            "patch_size": self.patch_size,
            "preprocess": self.preprocess_config.to_dict(),
            "base": self.base,
            "source": self.source,
            "provenance": self.provenance,
            "spark_gym_version": __version__,
        }

    def fingerprint(self, *, provenance: bool = True) -> str:
        """sha256 over the metadata and every weight's bytes (as float32): equal only for identical encoders.

        ``provenance=False`` hashes only what decides the features (family, preprocessing, weights), not where the
        encoder was loaded from or its history: a saved copy reloaded elsewhere then has the same fingerprint.
        """
        meta = self.metadata()
        if not provenance:
            meta = {key: meta[key] for key in ("family", "model_type", "embed_dim", "patch_size", "preprocess")}
        digest = hashlib.sha256()
        digest.update(json.dumps(meta, sort_keys=True, default=str).encode())
        for name, tensor in self.state_dict().items():
            digest.update(name.encode())
            digest.update(tensor.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
        return digest.hexdigest()

    def save_pretrained(self, directory: str | os.PathLike[str], *, provenance: dict[str, Any] | None = None) -> Path:
        """Write the encoder to ``directory`` atomically and return its path.

        The directory holds the backbone in the backend's own format (it reloads with e.g.
        ``transformers.CLIPVisionModel.from_pretrained``) plus ``spark_encoder.json`` (base spec,
        preprocessing, provenance). It appears complete or not at all: files go to a temporary
        sibling first, which then replaces ``directory``.

        Args:
            directory: target folder; an existing encoder directory there is replaced.
            provenance: extra JSON-serialisable facts to record (merged into ``self.provenance``).
        """
        target = Path(directory).absolute()
        if target.exists() and not target.is_dir():
            raise FileExistsError(f"cannot save the encoder to {str(target)!r}: it is a file; pass a directory path")
        if target.is_dir() and any(target.iterdir()) and not (target / META_FILE).exists():
            raise FileExistsError(
                f"{str(target)!r} exists and is not a spark-gym encoder directory; refusing to replace it. "
                "Pass an empty or new directory"
            )
        if provenance:
            self.provenance.update(provenance)
        target.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(target)
        staging = staging_path(target)
        staging.mkdir()
        try:
            self.backbone.save_pretrained(staging, safe_serialization=True)
            # Digests of the backend's files, checked by load_encoder: safetensors has no checksum of its own.
            files = {p.name: file_sha256(p) for p in sorted(staging.iterdir()) if p.is_file()}
            with open(staging / META_FILE, "w") as fh:
                json.dump({**self.metadata(), "files_sha256": files}, fh, indent=2)
            replace_directory(staging, target)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        self.source = str(target)
        return target

    def extra_repr(self) -> str:
        return (
            f"base={self.base!r}, family={self.family.name}, embed_dim={self.embed_dim}, "
            f"image_size={self.image_size}, patch_size={self.patch_size}, dtype={dtype_name(self.dtype)}"
        )


def _gather_patches(tokens: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    if not isinstance(keep, torch.Tensor) or keep.dtype not in (torch.int64, torch.int32):
        raise TypeError(f"keep must be an int64 tensor of patch indices, got {getattr(keep, 'dtype', type(keep))}")
    batch, count, width = tokens.shape
    if keep.ndim == 1:
        keep = keep.unsqueeze(0).expand(batch, -1)
    if keep.ndim != 2 or keep.shape[0] != batch:
        raise ValueError(f"keep must be (K,) or (B={batch}, K), got shape {tuple(keep.shape)}")
    # A range check on a CUDA tensor would synchronise every step; CUDA's gather asserts anyway.
    if keep.device.type == "cpu" and keep.numel() and (int(keep.min()) < 0 or int(keep.max()) >= count):
        raise ValueError(f"keep holds indices outside [0, {count}) (N = {count} patches)")
    index = keep.to(tokens.device, torch.int64).unsqueeze(-1).expand(-1, -1, width)
    return torch.gather(tokens, 1, index)
