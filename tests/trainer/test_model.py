"""The SPARK objective on real test-sized encoders: losses against independent recomputations, masking, gradients,
the frozen copy, distances, bf16 targets, FLOP estimates and config validation."""

from __future__ import annotations

import math

import pytest
import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from spark_gym.encoders import load_encoder
from spark_gym.trainer.model import DISTANCES, SparkDecoder, SparkLossConfig, SparkModel, patch_distance

TEST_SIZED = ["vit-micro-random", "clip-tiny-random", "siglip-tiny-random", "dinov2-tiny-random"]


def small_cfg(**overrides) -> SparkLossConfig:
    """A decoder small enough for milliseconds per step; r = 0.25 gives K = 4 of N = 16."""
    values = {"visible_ratio": 0.25, "decoder_width": 64, "decoder_depth": 2, "decoder_heads": 4}
    values.update(overrides)
    return SparkLossConfig(**values)


def make_model(name: str = "vit-micro-random", **overrides) -> SparkModel:
    return SparkModel(load_encoder(name), small_cfg(**overrides))


def frame_pair(model: SparkModel, batch: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    size = model.encoder.image_size
    return torch.rand(batch, 3, size, size, generator=gen), torch.rand(batch, 3, size, size, generator=gen)


def backend_patches(encoder, frames: torch.Tensor) -> torch.Tensor:
    """Patch tokens straight from the transformers model, with the normalisation written out here."""
    pre = encoder.preprocess_config
    mean = torch.tensor(pre.mean).view(1, 3, 1, 1)
    std = torch.tensor(pre.std).view(1, 3, 1, 1)
    pixels = (frames - mean) / std
    family = encoder.family.name
    kwargs = {} if family == "dinov2" else {"interpolate_pos_encoding": True}
    hidden = encoder.backbone(pixel_values=pixels, **kwargs).last_hidden_state
    if family == "clip":
        # CLIP's last_hidden_state is before post_layernorm; the contract's patches are after it.
        return encoder.backbone.post_layernorm(hidden[:, 1:])
    return hidden if family == "siglip" else hidden[:, 1:]


def layer_norm_by_hand(x: torch.Tensor) -> torch.Tensor:
    mean = x.mean(dim=-1, keepdim=True)
    var = ((x - mean) ** 2).mean(dim=-1, keepdim=True)
    return (x - mean) / torch.sqrt(var + 1e-6)


def distance_by_hand(a: torch.Tensor, b: torch.Tensor, kind: str) -> float:
    """One patch pair (D,), (D,) -> a Python float, with plain tensor arithmetic."""
    diff = a - b
    if kind == "mse":
        return float((diff * diff).sum() / diff.numel())
    if kind == "cosine":
        return float(1 - (a * b).sum() / (torch.sqrt((a * a).sum()) * torch.sqrt((b * b).sum())))
    huber = torch.where(diff.abs() < 1.0, 0.5 * diff * diff, diff.abs() - 0.5)
    return float(huber.sum() / diff.numel())


@pytest.fixture(params=TEST_SIZED)
def model(request) -> SparkModel:
    return make_model(request.param)


# -- construction and the frozen copy -----------------------------------------------------------
def test_retention_loss_is_zero_at_construction(model):
    x_t, x_tk = frame_pair(model)
    out = model(x_t, x_tk, torch.Generator().manual_seed(0))
    assert out.loss_r.item() == 0.0
    assert out.loss.item() == out.loss_da.item() > 0
    assert model.frozen is not model.encoder
    assert not model.frozen.training and model.encoder.training and model.decoder.training


def test_frozen_copy_is_untouched_by_training(model):
    frozen_before = {k: v.clone() for k, v in model.frozen.state_dict().items()}
    encoder_before = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-2)
    frozen_ids = {id(p) for p in model.frozen.parameters()}
    assert not frozen_ids & {id(p) for p in model.trainable_parameters()}
    x_t, x_tk = frame_pair(model)
    for step in range(3):
        optimizer.zero_grad()
        model(x_t, x_tk, torch.Generator().manual_seed(step)).loss.backward()
        optimizer.step()
    assert all(not p.requires_grad and p.grad is None for p in model.frozen.parameters())
    for key, value in model.frozen.state_dict().items():
        assert torch.equal(value, frozen_before[key]), key
    assert any(not torch.equal(v, encoder_before[k]) for k, v in model.encoder.state_dict().items())
    # f_theta has moved, so the retention loss is no longer zero.
    assert model(x_t, x_tk).loss_r.item() > 0
    model.eval()
    model.train()
    assert not model.frozen.training


def test_parameter_counts(model):
    counts = model.num_parameters()
    total = sum(p.numel() for p in model.encoder.parameters())
    assert counts["encoder_total"] == counts["frozen"] == total
    assert 0 < counts["encoder_trainable"] <= total
    assert counts["decoder"] == sum(p.numel() for p in model.decoder.parameters())
    assert counts["trainable"] == sum(p.numel() for p in model.trainable_parameters())


# -- masking ------------------------------------------------------------------------------------
def test_masks_partition_patches_and_exactly_k_hints_reach_the_decoder(model, monkeypatch):
    n = model.encoder.num_patches
    k = math.floor(0.25 * n)
    calls: list[torch.Tensor | None] = []
    original = model.encoder.forward_tokens

    def recording(tokens, keep=None, **kwargs):
        calls.append(keep)
        return original(tokens, keep=keep, **kwargs)

    monkeypatch.setattr(model.encoder, "forward_tokens", recording)
    seen: dict[str, tuple[int, ...]] = {}
    handle = model.decoder.register_forward_hook(
        lambda mod, args, out: seen.update(hints=tuple(args[1].shape), pred=tuple(out.shape))
    )
    try:
        x_t, x_tk = frame_pair(model, batch=4)
        out = model(x_t, x_tk, torch.Generator().manual_seed(1))
    finally:
        handle.remove()
    d = model.encoder.embed_dim
    assert out.visible_idx.shape == (4, k) and out.masked_idx.shape == (4, n - k)
    assert out.visible_idx.dtype == out.masked_idx.dtype == torch.int64
    for b in range(4):
        both = sorted(out.visible_idx[b].tolist() + out.masked_idx[b].tolist())
        assert both == list(range(n))
    hint_calls = [keep for keep in calls if keep is not None]
    assert len(hint_calls) == 1 and torch.equal(hint_calls[0], out.visible_idx)
    assert seen == {"hints": (4, k, d), "pred": (4, n - k, d)}
    assert out.pred.shape == out.target.shape == (4, n - k, d)


def test_masks_are_reproducible_and_differ_per_sample():
    model = make_model()
    a = model.sample_masks(6, torch.Generator().manual_seed(3))
    b = model.sample_masks(6, torch.Generator().manual_seed(3))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert len({tuple(sorted(row.tolist())) for row in a[0]}) > 1


# -- the losses against independent recomputations ----------------------------------------------
@pytest.mark.parametrize("name", TEST_SIZED)
@pytest.mark.parametrize(
    ("normalize", "distance_da", "distance_r"), [(True, "mse", "mse"), (False, "smooth_l1", "cosine")]
)
def test_losses_match_independent_recomputation(name, normalize, distance_da, distance_r):
    model = make_model(name, normalize_targets=normalize, distance_da=distance_da, distance_r=distance_r)
    x_t, x_tk = frame_pair(model, batch=2, seed=5)
    # Move f_theta away from f_theta0 so that L_R is not trivially zero.
    torch.manual_seed(0)
    with torch.no_grad():
        for p in model.encoder.parameters():
            p.add_(0.01 * torch.randn_like(p))
    out = model(x_t, x_tk, torch.Generator().manual_seed(2))
    with torch.no_grad():
        v_t = backend_patches(model.frozen, x_t)
        v_tk = backend_patches(model.frozen, x_tk)
        u_t = backend_patches(model.encoder, x_t)
    da_terms, r_terms = [], []
    for b in range(2):
        for slot, patch in enumerate(out.masked_idx[b].tolist()):
            target = layer_norm_by_hand(v_tk[b, patch]) if normalize else v_tk[b, patch]
            da_terms.append(distance_by_hand(out.pred[b, slot].detach(), target, distance_da))
        for patch in range(model.encoder.num_patches):
            a, t = u_t[b, patch], v_t[b, patch]
            if normalize:
                a, t = layer_norm_by_hand(a), layer_norm_by_hand(t)
            r_terms.append(distance_by_hand(a, t, distance_r))
    assert len(da_terms) == 2 * (model.encoder.num_patches - model.num_visible)
    assert out.loss_r.item() > 0
    assert out.loss_da.item() == pytest.approx(sum(da_terms) / len(da_terms), rel=1e-4, abs=1e-6)
    assert out.loss_r.item() == pytest.approx(sum(r_terms) / len(r_terms), rel=1e-3, abs=1e-6)
    assert out.loss.item() == pytest.approx(out.loss_da.item() + model.cfg.alpha * out.loss_r.item(), rel=1e-6)


def test_hints_are_the_adapted_encoder_on_visible_patches_only():
    model = make_model("clip-tiny-random")
    x_t, x_tk = frame_pair(model, batch=2, seed=7)
    captured = {}
    handle = model.decoder.register_forward_hook(lambda mod, args, out: captured.update(hints=args[1]))
    out = model(x_t, x_tk, torch.Generator().manual_seed(4))
    handle.remove()
    with torch.no_grad():
        tokens = model.encoder.embed(x_tk)
        for b in range(2):
            picked = torch.stack([tokens[b, i] for i in out.visible_idx[b].tolist()]).unsqueeze(0)
            expected = model.encoder.forward_tokens(picked).patches[0]
            torch.testing.assert_close(captured["hints"][b], expected, atol=1e-5, rtol=0)


def test_alpha_scales_the_retention_loss():
    model = make_model(alpha=0.5)
    with torch.no_grad():
        model.encoder.blocks[-1].mlp.fc2.weight.add_(0.05)
    out = model(*frame_pair(model), torch.Generator().manual_seed(0))
    assert out.loss_r.item() > 0
    assert out.loss.item() == pytest.approx(out.loss_da.item() + 0.5 * out.loss_r.item(), rel=1e-6)


# -- distances ----------------------------------------------------------------------------------
def test_distances_on_known_tensors():
    pred = torch.tensor([[[1.0, 2.0, 0.5], [1.0, 1.0, 1.0]]])
    target = torch.tensor([[[3.0, 0.0, 0.0], [2.0, 2.0, 2.0]]])
    # Differences (-2, 2, 0.5) and (-1, -1, -1).
    torch.testing.assert_close(patch_distance(pred, target, "mse"), torch.tensor([[(4 + 4 + 0.25) / 3, 1.0]]))
    torch.testing.assert_close(
        patch_distance(pred, target, "smooth_l1"), torch.tensor([[(1.5 + 1.5 + 0.125) / 3, 0.5]])
    )
    torch.testing.assert_close(
        patch_distance(pred, target, "cosine"), torch.tensor([[1 - 3 / (math.sqrt(5.25) * 3), 0.0]]), atol=1e-6, rtol=0
    )
    assert patch_distance(pred, target, "mse").shape == (1, 2)
    with pytest.raises(ValueError, match=r"kind='l2'.*'mse'"):
        patch_distance(pred, target, "l2")


def test_normalized_targets_are_unit_variance_and_scale_free():
    model = make_model()
    # Random-init ViT tokens leave the final LayerNorm already unit-variance; scaling the frozen copy's norm makes
    # the targets 3x larger, which only the normalised losses ignore.
    with torch.no_grad():
        model.frozen.backbone.layernorm.weight.mul_(3.0)
    x_t, x_tk = frame_pair(model)
    on = model(x_t, x_tk, torch.Generator().manual_seed(0))
    torch.testing.assert_close(on.target.mean(-1), torch.zeros(on.target.shape[:2]), atol=1e-5, rtol=0)
    torch.testing.assert_close(on.target.var(-1, unbiased=False), torch.ones(on.target.shape[:2]), atol=1e-3, rtol=0)
    assert on.loss_r.item() < 1e-8
    model.cfg.normalize_targets = False
    off = model(x_t, x_tk, torch.Generator().manual_seed(0))
    assert torch.equal(on.masked_idx, off.masked_idx)
    assert off.target.var(-1, unbiased=False).mean().item() == pytest.approx(9.0, rel=0.01)
    assert off.loss_r.item() == pytest.approx(4.0, rel=0.01)  # mean of (u - 3u)^2 with unit-variance, zero-mean u
    assert off.loss_da.item() > 2 * on.loss_da.item()


# -- the decoder --------------------------------------------------------------------------------
def test_decoder_reads_predictions_in_masked_order():
    torch.manual_seed(0)
    decoder = SparkDecoder(32, 16, 4, small_cfg(decoder_width=32)).eval()
    cls, hints = torch.randn(2, 32), torch.randn(2, 4, 32)
    order = torch.rand(2, 16).argsort(1)
    visible, masked = order[:, :4], order[:, 4:]
    pred = decoder(cls, hints, visible, masked)
    assert pred.shape == (2, 12, 32)
    flip = torch.arange(11, -1, -1)
    torch.testing.assert_close(decoder(cls, hints, visible, masked[:, flip]), pred[:, flip], atol=1e-5, rtol=0)
    shuffle = torch.tensor([2, 0, 3, 1])
    torch.testing.assert_close(decoder(cls, hints[:, shuffle], visible[:, shuffle], masked), pred, atol=1e-5, rtol=0)
    # Positions matter: the same mask token at another patch predicts something else.
    assert not torch.allclose(pred[:, 0], pred[:, 1])
    assert decoder.pos_embed.shape == (16, 32) and "pos_embed" not in decoder.state_dict()


# -- gradients and training ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["vit-micro-random", "siglip-tiny-random"])
def test_gradients_reach_encoder_and_decoder(name):
    model = make_model(name)
    model(*frame_pair(model), torch.Generator().manual_seed(0)).loss.backward()
    for key, p in list(model.encoder.named_parameters()) + list(model.decoder.named_parameters()):
        if p.requires_grad:
            assert p.grad is not None and p.grad.abs().sum() > 0, key


@pytest.mark.parametrize("name", ["vit-micro-random", "siglip-tiny-random"])
def test_trainable_last_block_only(name):
    model = make_model(name, trainable="last:1")
    last = len(model.encoder.blocks) - 1
    prefix = {"vit-micro-random": f"layers.{last}.", "siglip-tiny-random": f"encoder.layers.{last}."}[name]
    after = {"vit-micro-random": ("layernorm.",), "siglip-tiny-random": ("post_layernorm.", "head.")}[name]
    model(*frame_pair(model), torch.Generator().manual_seed(0)).loss.backward()
    trainable = {id(p) for p in model.trainable_parameters()}
    for key, p in model.encoder.backbone.named_parameters():
        expected = key.startswith(prefix) or key.startswith(after)
        assert p.requires_grad == expected, key
        assert (id(p) in trainable) == expected, key
        assert (p.grad is not None) == expected, key
    assert all(p.grad is not None for p in model.decoder.parameters())
    counts = model.num_parameters()
    assert counts["encoder_trainable"] < counts["encoder_total"]


def test_optimizer_steps_lower_the_loss():
    torch.manual_seed(0)
    model = make_model()
    x_t, x_tk = frame_pair(model, batch=4)
    masks = model.sample_masks(4, torch.Generator().manual_seed(0))
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        optimizer.zero_grad()
        out = model(x_t, x_tk, masks=masks)
        out.loss.backward()
        optimizer.step()
        losses.append(out.loss.item())
    assert losses[-1] < 0.8 * losses[0]


def test_bfloat16_frozen_targets_stay_close_to_float32():
    model = make_model()
    x_t, x_tk = frame_pair(model)
    masks = model.sample_masks(3, torch.Generator().manual_seed(0))
    fp32 = model(x_t, x_tk, masks=masks)
    model.cfg.frozen_dtype = "bfloat16"
    bf16 = model(x_t, x_tk, masks=masks)
    bf16.loss.backward()
    assert bf16.target.dtype == torch.float32
    assert bf16.loss_da.item() == pytest.approx(fp32.loss_da.item(), rel=0.05)
    assert 0 < bf16.loss_r.item() < 0.05
    torch.testing.assert_close(bf16.target, fp32.target, atol=0.1, rtol=0.05)


# -- FLOPs --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", TEST_SIZED)
def test_flops_match_torch_flop_counter(name):
    model = make_model(name)
    x_t, x_tk = frame_pair(model, batch=1)
    # The math attention kernel runs as matmuls, which the counter sees (the fused CPU kernel it does not count).
    with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        model(x_t, x_tk)
    assert model.flops_per_sample() == pytest.approx(counter.get_total_flops(), rel=0.01)


# -- validation ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"visible_ratio": 0.0}, r"visible_ratio=0\.0 must lie strictly between 0 and 1"),
        ({"visible_ratio": 1.0}, r"visible_ratio=1\.0 must lie strictly between 0 and 1"),
        ({"alpha": -0.1}, r"alpha=-0\.1 must be >= 0"),
        ({"distance_da": "l2"}, r"distance_da='l2' is not a distance; use one of 'mse', 'cosine', 'smooth_l1'"),
        ({"distance_r": "kl"}, r"distance_r='kl' is not a distance"),
        ({"decoder_width": 100, "decoder_heads": 16}, r"decoder_width=100 is not divisible by decoder_heads=16"),
        ({"decoder_width": 6, "decoder_heads": 3}, r"decoder_width=6 must be a multiple of 4"),
        ({"decoder_depth": 0}, r"decoder_depth=0 must be >= 1"),
        ({"decoder_mlp_ratio": 0.0}, r"decoder_mlp_ratio=0\.0 must be > 0"),
        ({"trainable": "last:0"}, r"trainable='last:0' is not understood; use 'all' or 'last:<n>'"),
        ({"trainable": "last:x"}, r"trainable='last:x' is not understood"),
        ({"trainable": "some"}, r"trainable='some' is not understood"),
        ({"frozen_dtype": "float16"}, r"frozen_dtype='float16' is not supported; use one of 'float32', 'bfloat16'"),
    ],
)
def test_bad_config_raises(overrides, match):
    with pytest.raises(ValueError, match=match):
        SparkLossConfig(**overrides)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"visible_ratio": 0.05}, r"visible_ratio=0\.05 gives K = floor\(0\.05 \* 16\) = 0 .*between 1 and N - 1"),
        # floor(r N) < N for any r < 1 in exact arithmetic; the round-off guard can still reach N.
        ({"visible_ratio": 1 - 1e-12}, r"gives K = floor\(.* \* 16\) = 16 visible patches of N = 16"),
        ({"trainable": "last:3"}, r"trainable='last:3' but the encoder has only 2 blocks"),
    ],
)
def test_bad_config_for_the_encoder_raises(overrides, match):
    with pytest.raises(ValueError, match=match):
        make_model(**overrides)


def test_bad_inputs_raise():
    model = make_model()
    x_t, x_tk = frame_pair(model, batch=2)
    with pytest.raises(ValueError, match="same number of frames, got 2 and 1"):
        model(x_t, x_tk[:1])
    with pytest.raises(ValueError, match="masks must be"):
        model(x_t, x_tk, masks=(torch.zeros(2, 3, dtype=torch.int64), torch.zeros(2, 13, dtype=torch.int64)))


def test_distances_constant_matches_config_choices():
    assert DISTANCES == ("mse", "cosine", "smooth_l1")
    for kind in DISTANCES:
        SparkLossConfig(distance_da=kind, distance_r=kind)
