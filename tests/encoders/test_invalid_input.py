"""Bad input to the encoder API fails with errors that name the argument and the fix."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from spark_gym.encoders import load_encoder
from spark_gym.encoders.encoder import META_FILE
from spark_gym.errors import EncoderLoadError


@pytest.fixture(scope="module")
def enc():
    return load_encoder("vit-micro-random")


def test_unknown_preset_suggests_close_names():
    with pytest.raises(ValueError, match=r"'dinov2-s41' is not a preset.*Did you mean 'dinov2-s14'"):
        load_encoder("dinov2-s41")


def test_slash_spec_that_is_no_directory_hints_hf_prefix():
    with pytest.raises(ValueError, match=r"for a Hugging Face repository write 'hf:facebook/dinov2-small'"):
        load_encoder("facebook/dinov2-small")


def test_spec_of_wrong_type():
    with pytest.raises(TypeError, match="encoder spec must be a preset name"):
        load_encoder(42)  # type: ignore[arg-type]


def test_empty_hf_spec():
    with pytest.raises(ValueError, match="names no repository"):
        load_encoder("hf:")


def test_directory_that_is_not_an_encoder(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(EncoderLoadError, match=f"is not an encoder: it has neither {META_FILE}"):
        load_encoder(tmp_path)


def test_file_instead_of_directory(tmp_path):
    path = tmp_path / "model.safetensors"
    path.write_bytes(b"\0" * 8)
    with pytest.raises(EncoderLoadError, match="is a file; pass the directory"):
        load_encoder(path)


def test_damaged_metadata(enc, tmp_path):
    path = enc.save_pretrained(tmp_path / "enc")
    (path / META_FILE).write_text("{not json")
    with pytest.raises(EncoderLoadError, match=r"not valid JSON.*damaged"):
        load_encoder(path)


@pytest.mark.parametrize("harm", ["truncate", "flip", "other model"])
def test_damaged_or_foreign_weights_are_named_with_the_fix(enc, tmp_path, harm):
    path = enc.save_pretrained(tmp_path / "enc")
    weights = path / "model.safetensors"
    data = bytearray(weights.read_bytes())
    if harm == "truncate":
        del data[len(data) // 2 :]
    elif harm == "flip":
        data[-100] ^= 0xFF  # inside a tensor: safetensors itself would not notice
    else:
        data = bytearray(
            (load_encoder("vit-tiny-random").save_pretrained(tmp_path / "tiny") / weights.name).read_bytes()
        )
    weights.write_bytes(bytes(data))
    with pytest.raises(EncoderLoadError, match=r"model\.safetensors' does not match the SHA-256 .* Save or copy"):
        load_encoder(path)
    # A directory saved before digests were recorded: the formats' own checks, still named and with the fix.
    meta = json.loads((path / META_FILE).read_text())
    del meta["files_sha256"]
    (path / META_FILE).write_text(json.dumps(meta))
    if harm == "flip":
        assert load_encoder(path).embed_dim == enc.embed_dim  # undetectable without the digest
        return
    match = "is damaged .* truncated" if harm == "truncate" else "do not fit its config.json"
    with pytest.raises(EncoderLoadError, match=match):
        load_encoder(path)


def test_metadata_from_another_model(enc, tmp_path):
    path = enc.save_pretrained(tmp_path / "enc")
    meta = json.loads((path / META_FILE).read_text())
    meta["family"] = "dinov2"
    (path / META_FILE).write_text(json.dumps(meta))
    with pytest.raises(EncoderLoadError, match=r"says family 'dinov2' but config\.json holds a 'vit' model"):
        load_encoder(path)


def test_weights_of_another_architecture(tmp_path):
    clip = load_encoder("clip-tiny-random")
    clip.backbone.save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    config.update(model_type="vit", architectures=["ViTModel"])
    (tmp_path / "config.json").write_text(json.dumps(config))
    with pytest.raises(EncoderLoadError, match=r"lacks weights for .* tensors of a ViTModel"):
        load_encoder(f"hf:{tmp_path}")


def test_unsupported_dtype():
    with pytest.raises(ValueError, match=r"dtype='float16' is not supported; use 'float32' or 'bfloat16'"):
        load_encoder("vit-micro-random", dtype="float16")


def test_bad_device_string():
    with pytest.raises(ValueError, match=r"device='gpu' is not a torch device string; use 'cpu', 'cuda'"):
        load_encoder("vit-micro-random", device="gpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on machines without CUDA")
def test_cuda_without_cuda():
    with pytest.raises(ValueError, match=r"device='cuda' but CUDA is not available here"):
        load_encoder("vit-micro-random", device="cuda")


@pytest.mark.parametrize(
    ("images", "error", "match"),
    [
        (np.zeros((2, 32, 32, 4), np.uint8), ValueError, r"must have 3 RGB channels.*4 channels.*drop alpha"),
        (np.zeros((2, 3, 32, 32), np.uint8), ValueError, r"must be channels-last \(B, H, W, 3\).*permute"),
        (np.zeros((32, 32, 3), np.uint8), ValueError, r"a single image; add a batch axis"),
        (np.full((1, 3, 8, 8), 255.0, np.float32), ValueError, r"must lie in \[0, 1\], got values in \[255, 255\]"),
        (np.zeros((1, 8, 8, 3), np.float32), ValueError, r"must be \(B, 3, H, W\).*channels-last: permute"),
        (np.zeros((1, 8, 8, 3), np.int64), TypeError, r"dtype torch.int64 is not supported; use uint8"),
        ([[0, 1]], TypeError, r"must be a numpy array or torch tensor, got list"),
        (np.zeros((0, 8, 8, 3), np.uint8), ValueError, r"empty batch"),
        (np.zeros((1, 0, 0, 3), np.uint8), ValueError, r"shape \(1, 0, 0, 3\): frames of 0 x 0 pixels are empty"),
        (np.zeros((1, 3, 0, 8), np.float32), ValueError, r"frames of 0 x 8 pixels are empty"),
        (np.full((1, 3, 8, 8), np.nan, np.float32), ValueError, r"hold 192 NaN or inf values \(of 192\)"),
        (
            np.where(np.eye(8) > 0, np.inf, 0.5)[None, None].repeat(3, 1).astype(np.float32),
            ValueError,
            r"hold 24 NaN or inf values: a damaged frame|hold 24 NaN or inf values \(of 192\)",
        ),
    ],
)
def test_bad_images(enc, images, error, match):
    with pytest.raises(error, match=match):
        enc(images)


def test_bad_keep(enc):
    tokens = enc.embed(np.zeros((2, 32, 32, 3), np.uint8))
    with pytest.raises(ValueError, match=r"indices outside \[0, 16\)"):
        enc.forward_tokens(tokens, keep=torch.tensor([0, 16]))
    with pytest.raises(TypeError, match="keep must be an int64 tensor"):
        enc.forward_tokens(tokens, keep=torch.tensor([0.0, 1.0]))
    with pytest.raises(ValueError, match=r"keep must be \(K,\) or \(B=2, K\)"):
        enc.forward_tokens(tokens, keep=torch.zeros(3, 2, dtype=torch.int64))
    with pytest.raises(ValueError, match=r"tokens must be \(B, N, 64\)"):
        enc.forward_tokens(tokens[..., :10])


def test_hub_id_offline_names_the_id_and_cause():
    # conftest sets HF_HUB_OFFLINE=1, as an air-gapped user would.
    with pytest.raises(EncoderLoadError, match=r"'openai/clip-vit-base-patch16'.*HF_HUB_OFFLINE is set.*hf download"):
        load_encoder("clip-b16")


def test_unreachable_hub_fails_fast_with_the_cause(tmp_path):
    """Without HF_HUB_OFFLINE, a Hub that cannot be resolved is reported at once (no 30 s of retries)."""
    env = {k: v for k, v in os.environ.items() if k != "HF_HUB_OFFLINE"}
    env.update(HF_HOME=str(tmp_path), HF_ENDPOINT="https://hub.invalid")
    code = (
        "from spark_gym.encoders import load_encoder\n"
        "try:\n    load_encoder('hf:facebook/dinov2-small')\n"
        "except OSError as exc:\n    print(type(exc).__name__, exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert "EncoderLoadError" in out.stdout, out.stderr
    assert "'facebook/dinov2-small'" in out.stdout and "hub.invalid cannot be resolved" in out.stdout
