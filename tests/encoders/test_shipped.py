"""The shipped, pretrained preset (vit-mini-sim): its files match the SHA-256 sums of its model card, it loads
offline as the contract promises, it is not its random-weight twin, and its card records what the README claims."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from spark_gym.encoders import PRESETS, list_encoders, load_encoder
from spark_gym.encoders.registry import model_card
from spark_gym.errors import EncoderLoadError

NAME = "vit-mini-sim"
MAX_BYTES = 10 * 1024 * 1024


def test_files_match_the_cards_sha256_and_fit_the_size_budget():
    folder = PRESETS[NAME].weights_dir
    card = model_card(NAME)
    assert card is not None and card["name"] == NAME
    shipped = {p.name for p in folder.iterdir() if p.is_file()}
    assert set(card["sha256"]) == shipped - {"card.json", "README.md"}
    for name, digest in card["sha256"].items():
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest, name
    assert sum((folder / n).stat().st_size for n in shipped) <= MAX_BYTES


def test_card_records_the_run_and_a_probe_that_beats_the_random_twin():
    card = model_card(NAME)
    for key in ("objective", "train", "wall_time_s", "commit", "data", "probe", "sha256"):
        assert key in card, key
    assert card["train"]["encoder"] == card["architecture"] == "vit-mini-random"
    assert card["train"]["seed"] == 0 and card["train"]["steps"] > 0
    held_out = set(card["data"]["held_out"])
    assert len(held_out) == 15 and not held_out & set(card["data"]["tasks"])
    r2 = card["probe"]["mean_r2"]
    assert r2["pretrained"] > r2["random"]


def test_loads_offline_with_the_contracts_shapes_and_differs_from_random():
    code = (
        "import numpy as np\n"
        "from spark_gym.encoders import load_encoder\n"
        f"enc = load_encoder({NAME!r})\n"
        "out = enc(np.zeros((2, 64, 64, 3), np.uint8))\n"
        "print(enc.source, tuple(out.cls.shape), tuple(out.patches.shape))\n"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [NAME, "(2,", "128)", "(2,", "64,", "128)"]
    trained, twin = load_encoder(NAME), load_encoder("vit-mini-random")
    assert trained.base == NAME and trained.provenance["trainer"] == model_card(NAME)["objective"]
    frames = np.random.default_rng(0).integers(0, 256, (3, 64, 64, 3), dtype=np.uint8)
    with torch.no_grad():
        assert not torch.allclose(trained(frames).cls, twin(frames).cls, atol=1e-3)
    assert NAME in list_encoders(pretrained=True) and NAME not in list_encoders(pretrained=False)


def test_missing_weights_name_the_fix(monkeypatch, tmp_path):
    from spark_gym.encoders import registry

    monkeypatch.setattr(registry, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(EncoderLoadError, match=r"shipped weights are missing.*pretrain_sim.py --ship vit-mini-sim"):
        load_encoder(NAME)


def test_quickstart_banner_says_what_the_encoder_is():
    from spark_gym.quickstart import QuickstartConfig, describe_encoder

    assert QuickstartConfig().encoder == NAME
    card = model_card(NAME)
    text = describe_encoder(NAME)
    assert f"pretrained here from scratch with {card['objective']}" in text and "nothing downloaded" in text
    assert f"{card['probe']['mean_r2']['pretrained']:.3f} vs {card['probe']['mean_r2']['random']:.3f}" in text
    assert "random weights" in describe_encoder("vit-mini-random") and describe_encoder("runs/x/encoder") == ""
