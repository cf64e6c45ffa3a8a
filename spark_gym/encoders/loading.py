"""``load_encoder``: presets, Hugging Face ids or directories, and our own saved encoders."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import warnings
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import torch
from torch import nn

from ..errors import EncoderLoadError
from .encoder import META_FILE, META_FORMAT, SparkEncoder, parse_device, parse_dtype
from .families import FAMILY_TABLE, Family, family_for_model_type, family_of_module
from .registry import (
    CLIP_MEAN,
    CLIP_STD,
    HALF,
    IMAGENET_MEAN,
    IMAGENET_STD,
    PRESETS,
    EncoderPreset,
    PreprocessConfig,
    unknown_preset_message,
)

HF_PREFIX = "hf:"
_PIL_RESAMPLE = {2: "bilinear", 3: "bicubic"}


def load_encoder(
    spec: str | os.PathLike[str],
    *,
    device: str | torch.device = "cpu",
    dtype: str | torch.dtype = "float32",
    trust_remote_code: bool | None = None,
) -> SparkEncoder:
    """Load an encoder by preset name, Hugging Face id or directory.

    Args:
        spec: a preset (``list_encoders()``); ``"hf:<repo id or local dir>"`` for any CLIP, SigLIP,
            DINOv2 or ViT checkpoint on the Hub; or a directory written by ``save_pretrained``
            (a Hugging Face model directory works too).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:1"``, ``"mps"``.
        dtype: ``"float32"`` or ``"bfloat16"`` (autocast over float32 weights).
        trust_remote_code: allow a repository's own code (Theia). ``None``: only for presets that need it.
            Theia cannot be exercised offline here; its loading path finds the ViT backbone inside
            Theia's remote model and adapts that.

    Returns:
        A ``SparkEncoder`` in eval mode on ``device``.

    Raises:
        ValueError: unknown preset (with close matches), bad device or dtype.
        EncoderLoadError: the Hub is unreachable and the files are not cached, a directory that is
            not an encoder, an unsupported architecture, metadata that disagrees with the weights.
    """
    if not isinstance(spec, (str, os.PathLike)):
        raise TypeError(f"encoder spec must be a preset name, 'hf:<id>' or a directory path, got {type(spec).__name__}")
    target = parse_device(device)
    compute = parse_dtype(dtype)
    text = os.fspath(spec)
    if text.startswith(HF_PREFIX):
        encoder = _load_hf(text[len(HF_PREFIX) :], source=text, trust_remote_code=bool(trust_remote_code))
    elif text in PRESETS:
        encoder = _load_preset(PRESETS[text], trust_remote_code)
    elif Path(text).is_dir():
        encoder = _load_directory(Path(text), trust_remote_code=bool(trust_remote_code))
    elif Path(text).exists():
        raise EncoderLoadError(f"encoder path {text!r} is a file; pass the directory that save_pretrained wrote")
    else:
        message = unknown_preset_message(text)
        if "/" in text or os.sep in text:
            message += f" There is no directory {text!r} either; for a Hugging Face repository write 'hf:{text}'."
        raise ValueError(message)
    encoder.dtype = compute
    return encoder.to(target)


# -- presets -------------------------------------------------------------------------------------
def _load_preset(preset: EncoderPreset, trust_remote_code: bool | None) -> SparkEncoder:
    if preset.is_random:
        return build_random(preset)
    if preset.weights_dir is not None:
        return load_shipped(preset)
    remote = preset.remote_code if trust_remote_code is None else trust_remote_code
    encoder = _load_hf(preset.hub_id or "", source=preset.name, trust_remote_code=remote, fallback=preset.preprocess)
    encoder.base = preset.name
    return encoder


def build_random(preset: EncoderPreset) -> SparkEncoder:
    """The preset's architecture with weights drawn from torch's RNG seeded with ``preset.seed``.

    The global RNG state is left as it was.
    """
    family = FAMILY_TABLE[preset.family]
    config = family.config_cls()(**preset.config)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(preset.seed)
        model = family.model_cls()(config)
    model.eval()
    return SparkEncoder(
        model,
        family,
        preset.preprocess,
        source=preset.name,
        base=preset.name,
        provenance={"weights": f"random (seed {preset.seed})"},
    )


def load_shipped(preset: EncoderPreset) -> SparkEncoder:
    """A preset whose weights ship in the package (``spark_gym/encoders/weights/<name>``), offline."""
    folder = preset.weights_dir
    if folder is None or not (folder / META_FILE).exists():
        raise EncoderLoadError(
            f"encoder {preset.name!r}: its shipped weights are missing from this install ({folder}); reinstall "
            "spark-gym, or regenerate them with benchmarks/pretrain_sim.py --ship " + preset.name
        )
    encoder = _load_directory(folder, trust_remote_code=False)
    encoder.source = encoder.base = preset.name
    return encoder


# -- Hugging Face ------------------------------------------------------------------------------
def _load_hf(
    ref: str,
    *,
    source: str,
    trust_remote_code: bool,
    fallback: PreprocessConfig | None = None,
) -> SparkEncoder:
    if not ref:
        raise ValueError("encoder='hf:' names no repository; write 'hf:<org>/<name>' or 'hf:/path/to/dir'")
    is_local = Path(ref).is_dir()
    config = _hf_call(ref, is_local, "config", trust_remote_code=trust_remote_code)
    family = family_for_model_type(config.model_type)
    if family is not None:
        model = _hf_call(ref, is_local, "model", family=family)
    elif trust_remote_code:
        remote = _hf_call(ref, is_local, "remote", trust_remote_code=True)
        model, family = _find_vision_tower(remote, ref)
    else:
        supported = sorted({t for f in FAMILY_TABLE.values() for t in f.model_types})
        raise EncoderLoadError(
            f"{ref!r} is a {config.model_type!r} model, which spark-gym does not adapt (supported model types: "
            f"{', '.join(supported)}). If it wraps a ViT in remote code (as Theia does), pass trust_remote_code=True"
        )
    model.eval()
    preprocess = _read_preprocess(ref, is_local, model.config, family, fallback)
    return SparkEncoder(model, family, preprocess, source=source, base=source, provenance={"weights": ref})


def _hf_call(ref: str, is_local: bool, what: str, *, family: Family | None = None, trust_remote_code: bool = False):
    """Run one from_pretrained, cache first; turn hub failures into an error that names the cause."""
    from transformers import AutoConfig, AutoModel

    def call(local_only: bool):
        with _quiet_transformers():
            if what == "config":
                return AutoConfig.from_pretrained(ref, trust_remote_code=trust_remote_code, local_files_only=local_only)
            if what == "model":
                assert family is not None
                model, info = family.model_cls().from_pretrained(
                    ref, local_files_only=local_only, output_loading_info=True
                )
                _check_complete(ref, family, info)
                return model
            return AutoModel.from_pretrained(ref, trust_remote_code=True, local_files_only=local_only)

    if is_local:
        from safetensors import SafetensorError

        try:
            return call(True)
        except SafetensorError as exc:
            raise EncoderLoadError(
                f"the weights file in {ref!r} is damaged ({exc}): truncated or overwritten. Save or copy the encoder "
                "again"
            ) from exc
        except RuntimeError as exc:
            if "mismatched" not in str(exc) and "size mismatch" not in str(exc):
                raise
            raise EncoderLoadError(
                f"the weights in {ref!r} do not fit its config.json (tensor shapes differ: another model's weights "
                "were copied in). Save the encoder again with save_pretrained"
            ) from exc
        except (OSError, ValueError) as exc:
            raise EncoderLoadError(f"could not load the Hugging Face model directory {ref!r}: {exc}") from exc
    try:
        return call(True)
    except (OSError, ValueError):
        pass
    offline = _hub_offline_reason()
    if offline:
        raise EncoderLoadError(_offline_message(ref, offline)) from None
    try:
        return call(False)
    except (OSError, ValueError) as exc:
        reason = _hub_offline_reason(force_probe=True)
        if reason:
            raise EncoderLoadError(_offline_message(ref, reason)) from exc
        raise EncoderLoadError(f"could not load {ref!r} from the Hugging Face Hub: {exc}") from exc


@contextlib.contextmanager
def _quiet_transformers():
    """Silence transformers' load reports and progress bars; a full CLIP checkpoint lists its text tower
    as unexpected keys, which is how it should be. Missing keys are checked by ``_check_complete``."""
    from transformers.utils import logging as hf_logging

    verbosity = hf_logging.get_verbosity()
    bars = hf_logging.is_progress_bar_enabled()
    hf_logging.set_verbosity_error()
    hf_logging.disable_progress_bar()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        hf_logging.set_verbosity(verbosity)
        if bars:
            hf_logging.enable_progress_bar()


def _check_complete(ref: str, family: Family, info: dict[str, Any]) -> None:
    missing = list(info.get("missing_keys") or [])
    if missing:
        shown = ", ".join(sorted(missing)[:3])
        raise EncoderLoadError(
            f"{ref!r} lacks weights for {len(missing)} tensors of a {family.model_class} (e.g. {shown}); "
            "they would be random. The checkpoint is not a complete model of this architecture"
        )


def _hub_offline_reason(force_probe: bool = False) -> str | None:
    """Why the Hub cannot be reached, or ``None`` when it seems reachable."""
    from huggingface_hub import constants

    if constants.HF_HUB_OFFLINE:
        return "HF_HUB_OFFLINE is set"
    host = urlparse(constants.ENDPOINT).hostname or "huggingface.co"
    # A name lookup fails at once on a machine without network, where the Hub client would retry for ~30 s.
    previous = socket.getdefaulttimeout()
    try:
        socket.setdefaulttimeout(3.0)
        socket.getaddrinfo(host, 443)
    except OSError as exc:
        return f"{host} cannot be resolved from this machine ({exc.strerror or exc})"
    finally:
        socket.setdefaulttimeout(previous)
    return "the Hub did not answer" if force_probe else None


def _offline_message(ref: str, reason: str) -> str:
    from huggingface_hub import constants

    return (
        f"cannot load encoder {ref!r}: it is not in the local Hugging Face cache ({constants.HF_HUB_CACHE}) and the "
        f"Hub is unreachable: {reason}. Fix: on a connected machine run `hf download {ref}` and copy the cache here "
        f"(or set HF_HOME to it), or pass a local copy as 'hf:/path/to/dir'; offline work can use a '*-random' preset"
    )


def _find_vision_tower(remote: nn.Module, ref: str) -> tuple[nn.Module, Family]:
    for module in remote.modules():
        family = family_of_module(module)
        if family is not None:
            return module, family
    raise EncoderLoadError(
        f"{ref!r} loaded through its remote code, but no CLIP, SigLIP, DINOv2 or ViT tower was found inside it"
    )


def _read_preprocess(
    ref: str, is_local: bool, config: Any, family: Family, fallback: PreprocessConfig | None
) -> PreprocessConfig:
    """Preprocessing from the repository's ``preprocessor_config.json``; else the preset's; else the family's."""
    data = _preprocessor_json(ref, is_local)
    if data is not None and "image_mean" in data and "image_std" in data:
        return _parse_processor(data)
    if fallback is not None:
        return fallback
    size = int(config.image_size) if family.name != "dinov2" else 224
    mean, std = {"clip": (CLIP_MEAN, CLIP_STD), "siglip": (HALF, HALF)}.get(family.name, (IMAGENET_MEAN, IMAGENET_STD))
    warnings.warn(
        f"{ref!r} has no preprocessor_config.json; using {family.name}'s usual input ({size} px, mean {mean}, "
        f"std {std})",
        stacklevel=3,
    )
    return PreprocessConfig(size, None, mean, std, "bicubic")


def _preprocessor_json(ref: str, is_local: bool) -> dict[str, Any] | None:
    path: Path | None
    if is_local:
        path = Path(ref) / "preprocessor_config.json"
    else:
        from transformers.utils import cached_file

        try:
            found = cached_file(ref, "preprocessor_config.json", _raise_exceptions_for_missing_entries=False)
        except (OSError, ValueError):
            return None
        path = Path(found) if found else None
    if path is None or not path.exists():
        return None
    return json.loads(path.read_text())


def _side(value: Any) -> tuple[int | None, bool]:
    """(length, is_shortest_edge) from a processor's ``size``/``crop_size`` entry."""
    if isinstance(value, int):
        return value, True
    if isinstance(value, dict):
        if "shortest_edge" in value:
            return int(value["shortest_edge"]), True
        if "height" in value:
            return int(value["height"]), False
    return None, False


def _parse_processor(data: dict[str, Any]) -> PreprocessConfig:
    size, shortest = _side(data.get("size"))
    crop, _ = _side(data.get("crop_size"))
    do_crop = bool(data.get("do_center_crop", crop is not None)) and crop is not None
    if size is None:
        size = crop or 224
    image_size = crop if do_crop else size
    resize = size if (do_crop or shortest) else None
    return PreprocessConfig(
        image_size=int(image_size),  # type: ignore[arg-type]
        resize_size=resize,
        mean=tuple(float(v) for v in data["image_mean"]),  # type: ignore[arg-type]
        std=tuple(float(v) for v in data["image_std"]),  # type: ignore[arg-type]
        interpolation=_PIL_RESAMPLE.get(int(data.get("resample", 3)), "bicubic"),
    )


# -- our own directories -----------------------------------------------------------------------
def _verify_files(path: Path, digests: dict[str, str] | None) -> None:
    """Check the backend's files against the digests save_pretrained recorded (directories saved before digests
    were recorded, and Hugging Face directories, have none)."""
    from ..files import file_sha256

    for name, expected in (digests or {}).items():
        file = path / name
        if not file.is_file():
            raise EncoderLoadError(f"{str(file)!r} is missing from the encoder directory; save the encoder again")
        if file_sha256(file) != expected:
            raise EncoderLoadError(
                f"{str(file)!r} does not match the SHA-256 recorded when it was saved: the file is damaged (truncated "
                "or changed on disk). Save or copy the encoder again"
            )


def _load_directory(path: Path, *, trust_remote_code: bool) -> SparkEncoder:
    meta_path = path / META_FILE
    if not meta_path.exists():
        if (path / "config.json").exists():
            return _load_hf(str(path), source=str(path), trust_remote_code=trust_remote_code)
        raise EncoderLoadError(
            f"directory {str(path)!r} is not an encoder: it has neither {META_FILE} (written by save_pretrained) "
            "nor config.json (a Hugging Face model directory)"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise EncoderLoadError(f"{str(meta_path)!r} is not valid JSON ({exc}); the directory is damaged") from exc
    if meta.get("format") != META_FORMAT or meta.get("family") not in FAMILY_TABLE:
        raise EncoderLoadError(f"{str(meta_path)!r} is not spark-gym encoder metadata (format/family missing)")
    family = FAMILY_TABLE[meta["family"]]
    _verify_files(path, meta.get("files_sha256"))
    config = _hf_call(str(path), True, "config")
    if config.model_type not in family.model_types:
        raise EncoderLoadError(
            f"{str(path)!r}: {META_FILE} says family {family.name!r} but config.json holds a {config.model_type!r} "
            "model; the directory mixes two models. Save the encoder again with save_pretrained"
        )
    model = _hf_call(str(path), True, "model", family=family)
    if int(model.config.hidden_size) != int(meta.get("embed_dim", model.config.hidden_size)):
        raise EncoderLoadError(
            f"{str(path)!r}: {META_FILE} records embed_dim {meta['embed_dim']} but the weights have "
            f"{model.config.hidden_size}; the directory mixes two models"
        )
    model.eval()
    return SparkEncoder(
        model,
        family,
        PreprocessConfig.from_dict(meta["preprocess"]),
        source=str(path),
        base=str(meta.get("base", path)),
        provenance=meta.get("provenance") or {},
    )
