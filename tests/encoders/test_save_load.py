"""save_pretrained / load_encoder round trips, Hugging Face directories and remote-code towers."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
import torch
import transformers

from spark_gym.encoders import load_encoder
from spark_gym.encoders.encoder import META_FILE
from spark_gym.errors import EncoderLoadError

FAMILIES = {
    "vit-micro-random": "ViTModel",
    "clip-tiny-random": "CLIPVisionModel",
    "siglip-tiny-random": "SiglipVisionModel",
    "dinov2-tiny-random": "Dinov2Model",
}
FRAMES = np.random.default_rng(0).integers(0, 256, size=(2, 40, 40, 3), dtype=np.uint8)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_round_trip_is_exact(name, tmp_path):
    enc = load_encoder(name)
    path = enc.save_pretrained(tmp_path / "enc", provenance={"note": "round trip"})
    again = load_encoder(path)
    assert again.base == name and again.family.name == enc.family.name
    assert again.preprocess_config == enc.preprocess_config
    assert again.provenance["note"] == "round trip"
    for (key, a), (_, b) in zip(enc.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.equal(a, b), key
    with torch.no_grad():
        assert torch.equal(enc(FRAMES).cls, again(FRAMES).cls)
        assert torch.equal(enc(FRAMES).patches, again(FRAMES).patches)


@pytest.mark.parametrize("name", list(FAMILIES))
def test_saved_directory_loads_in_plain_transformers(name, tmp_path):
    enc = load_encoder(name)
    path = enc.save_pretrained(tmp_path / "enc")
    plain = getattr(transformers, FAMILIES[name]).from_pretrained(path).eval()
    pixels = enc.pixel_values(FRAMES)
    with torch.no_grad():
        ours = enc(FRAMES)
        kwargs = {} if name.startswith("dinov2") else {"interpolate_pos_encoding": True}
        theirs = plain(pixel_values=pixels, **kwargs)
    if name.startswith("clip") or name.startswith("siglip"):
        torch.testing.assert_close(ours.cls, theirs.pooler_output, atol=1e-6, rtol=0)
    else:
        torch.testing.assert_close(ours.cls, theirs.last_hidden_state[:, 0], atol=1e-6, rtol=0)


def test_save_replaces_an_encoder_and_refuses_other_directories(tmp_path):
    first = load_encoder("vit-micro-random")
    second = load_encoder("clip-tiny-random")
    target = tmp_path / "enc"
    first.save_pretrained(target)
    second.save_pretrained(target)
    assert load_encoder(target).family.name == "clip"
    assert [p.name for p in tmp_path.iterdir()] == ["enc"]  # no staging or retired folders left
    precious = tmp_path / "notes"
    precious.mkdir()
    (precious / "todo.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not a spark-gym encoder directory"):
        first.save_pretrained(precious)
    assert (precious / "todo.txt").read_text() == "keep me"


def test_interrupted_save_leaves_nothing_loadable(tmp_path, monkeypatch):
    enc = load_encoder("vit-micro-random")

    def fail(*args, **kwargs):
        raise KeyboardInterrupt("killed while writing metadata")

    monkeypatch.setattr(json, "dump", fail)
    with pytest.raises(KeyboardInterrupt):
        enc.save_pretrained(tmp_path / "enc")
    assert list(tmp_path.iterdir()) == []


def test_full_clip_checkpoint_directory_loads_its_vision_tower(tmp_path):
    vision = dict(
        hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2, image_size=32, patch_size=8
    )
    text = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2, vocab_size=99)
    torch.manual_seed(0)
    full = transformers.CLIPModel(transformers.CLIPConfig(vision_config=vision, text_config=text)).eval()
    full.save_pretrained(tmp_path)
    # The Hub's CLIP processor file, written as it is there.
    (tmp_path / "preprocessor_config.json").write_text(
        json.dumps(
            {
                "crop_size": {"height": 32, "width": 32},
                "do_center_crop": True,
                "do_normalize": True,
                "do_resize": True,
                "image_mean": [0.48145466, 0.4578275, 0.40821073],
                "image_std": [0.26862954, 0.26130258, 0.27577711],
                "resample": 3,
                "size": {"shortest_edge": 40},
            }
        )
    )
    enc = load_encoder(f"hf:{tmp_path}")
    assert enc.family.name == "clip"
    assert enc.image_size == 32 and enc.preprocess_config.resize_size == 40
    assert enc.preprocess_config.interpolation == "bicubic"
    frames = np.random.default_rng(1).integers(0, 256, size=(2, 32, 32, 3), dtype=np.uint8)
    with torch.no_grad():
        ref = full.vision_model(pixel_values=enc.pixel_values(frames)).pooler_output
        torch.testing.assert_close(enc(frames).cls, ref, atol=1e-6, rtol=0)
    # A plain Hugging Face directory (no spark metadata) also loads without the prefix.
    assert load_encoder(tmp_path).family.name == "clip"


def test_processor_without_crop_resizes_square(tmp_path):
    enc = load_encoder("siglip-tiny-random")
    enc.backbone.save_pretrained(tmp_path)
    (tmp_path / "preprocessor_config.json").write_text(
        json.dumps(
            {
                "do_resize": True,
                "size": {"height": 32, "width": 32},
                "resample": 2,
                "image_mean": [0.5, 0.5, 0.5],
                "image_std": [0.5, 0.5, 0.5],
            }
        )
    )
    loaded = load_encoder(f"hf:{tmp_path}")
    assert loaded.preprocess_config.image_size == 32
    assert loaded.preprocess_config.resize_size is None
    assert loaded.preprocess_config.interpolation == "bilinear"


REMOTE_CONFIG = """
from transformers import PretrainedConfig


class TinyTheiaConfig(PretrainedConfig):
    model_type = "tiny_theia"

    def __init__(self, backbone=None, **kwargs):
        self.backbone = backbone or {}
        super().__init__(**kwargs)
"""

REMOTE_MODEL = '''
import torch
from transformers import PreTrainedModel, ViTConfig, ViTModel

from .configuration_tiny_theia import TinyTheiaConfig


class TinyTheiaModel(PreTrainedModel):
    """A ViT backbone with a feature translator head, shaped like Theia's remote code."""

    config_class = TinyTheiaConfig

    def __init__(self, config):
        super().__init__(config)
        self.backbone = torch.nn.ModuleDict({"model": ViTModel(ViTConfig(**config.backbone))})
        self.translator = torch.nn.Linear(config.backbone["hidden_size"], 8)
        self.post_init()
'''


def test_remote_code_tower_is_found(tmp_path):
    (tmp_path / "configuration_tiny_theia.py").write_text(textwrap.dedent(REMOTE_CONFIG))
    (tmp_path / "modeling_tiny_theia.py").write_text(textwrap.dedent(REMOTE_MODEL))
    backbone = dict(
        hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64, image_size=32, patch_size=8
    )
    config = {
        "model_type": "tiny_theia",
        "backbone": backbone,
        "auto_map": {
            "AutoConfig": "configuration_tiny_theia.TinyTheiaConfig",
            "AutoModel": "modeling_tiny_theia.TinyTheiaModel",
        },
    }
    (tmp_path / "config.json").write_text(json.dumps(config))
    torch.manual_seed(0)
    vit = transformers.ViTModel(transformers.ViTConfig(**backbone)).eval()
    state = {f"backbone.model.{k}": v for k, v in vit.state_dict().items()}
    state.update({"translator.weight": torch.zeros(8, 32), "translator.bias": torch.zeros(8)})
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in state.items()}, str(tmp_path / "model.safetensors"))
    with pytest.raises(EncoderLoadError, match="trust_remote_code=True"):
        load_encoder(f"hf:{tmp_path}")
    with pytest.warns(UserWarning, match="no preprocessor_config.json"):
        enc = load_encoder(f"hf:{tmp_path}", trust_remote_code=True)
    assert enc.family.name == "vit" and enc.embed_dim == 32
    frames = np.random.default_rng(2).integers(0, 256, size=(1, 32, 32, 3), dtype=np.uint8)
    with torch.no_grad():
        torch.testing.assert_close(
            enc(frames).cls, vit(pixel_values=enc.pixel_values(frames)).last_hidden_state[:, 0], atol=1e-6, rtol=0
        )
    # Saved, a remote-code tower becomes a plain ViT directory.
    saved = enc.save_pretrained(tmp_path / "saved")
    assert json.loads((saved / "config.json").read_text())["model_type"] == "vit"
    assert json.loads((saved / META_FILE).read_text())["family"] == "vit"
