"""The Table 6 baselines (MAE and SiamMAE post-training) and the options every objective shares (activation
checkpointing), on real test-sized encoders: pixel targets and losses against independent recomputations, which
frame each objective sees, gradients, FLOP estimates, errors."""

from __future__ import annotations

import pytest
import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from spark_gym.encoders import load_encoder
from spark_gym.trainer import OBJECTIVES, MAEModel, SiamMAEModel, SparkLossConfig, SparkModel, build_model
from spark_gym.trainer.baselines import patchify

TEST_SIZED = ["vit-micro-random", "clip-tiny-random", "siglip-tiny-random", "dinov2-tiny-random"]
BASELINES = {"mae": MAEModel, "siammae": SiamMAEModel}


def small_cfg(**overrides) -> SparkLossConfig:
    """mask_ratio 0.75 leaves K = 4 of N = 16 visible; a decoder of milliseconds per step."""
    values = {"mask_ratio": 0.75, "visible_ratio": 0.25, "decoder_width": 64, "decoder_depth": 2, "decoder_heads": 4}
    values.update(overrides)
    return SparkLossConfig(**values)


def frames(encoder, batch: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    size = encoder.image_size
    return torch.rand(batch, 3, size, size, generator=gen), torch.rand(batch, 3, size, size, generator=gen)


def pixel_patches_by_hand(encoder, images: torch.Tensor) -> torch.Tensor:
    """(B, N, p*p*3) normalised pixels cut with slicing loops, patch (row, col) in raster order."""
    pre = encoder.preprocess_config
    pixels = (images - torch.tensor(pre.mean).view(1, 3, 1, 1)) / torch.tensor(pre.std).view(1, 3, 1, 1)
    p, grid = encoder.patch_size, encoder.grid_size
    rows = []
    for b in range(images.shape[0]):
        patches = [
            pixels[b, :, i * p : (i + 1) * p, j * p : (j + 1) * p].permute(1, 2, 0).reshape(-1)
            for i in range(grid)
            for j in range(grid)
        ]
        rows.append(torch.stack(patches))
    return torch.stack(rows)


def test_patchify_matches_slicing():
    encoder = load_encoder("vit-micro-random")
    images, _ = frames(encoder)
    pre = encoder.preprocess_config
    pixels = (images - torch.tensor(pre.mean).view(1, 3, 1, 1)) / torch.tensor(pre.std).view(1, 3, 1, 1)
    torch.testing.assert_close(patchify(pixels, encoder.patch_size), pixel_patches_by_hand(encoder, images))
    with pytest.raises(ValueError, match=r"square with a side divisible by 8"):
        patchify(torch.zeros(1, 3, 30, 30), 8)


@pytest.mark.parametrize("name", TEST_SIZED)
@pytest.mark.parametrize("objective", sorted(BASELINES))
@pytest.mark.parametrize("normalize", [True, False])
def test_reconstruction_loss_matches_independent_recomputation(name, objective, normalize):
    model = BASELINES[objective](load_encoder(name), small_cfg(normalize_targets=normalize))
    x_t, x_tk = frames(model.encoder)
    out = model(x_t, x_tk, torch.Generator().manual_seed(1))
    reconstructed = x_t if objective == "mae" else x_tk
    expected_target = pixel_patches_by_hand(model.encoder, reconstructed)
    expected_target = torch.stack([expected_target[b, out.masked_idx[b]] for b in range(3)])
    if normalize:
        mean = expected_target.mean(-1, keepdim=True)
        var = ((expected_target - mean) ** 2).mean(-1, keepdim=True)
        expected_target = (expected_target - mean) / torch.sqrt(var + 1e-6)
    torch.testing.assert_close(out.target, expected_target, atol=1e-5, rtol=1e-5)
    squared = (out.pred.detach() - expected_target) ** 2
    assert out.loss.item() == pytest.approx(float(squared.sum() / squared.numel()), rel=1e-5)
    assert out.pred.shape == (3, 12, 3 * model.encoder.patch_size**2)
    assert set(out.terms) == {"loss_rec"}


@pytest.mark.parametrize("objective", sorted(BASELINES))
def test_encoder_sees_exactly_the_visible_patches(objective):
    model = BASELINES[objective](load_encoder("vit-micro-random"), small_cfg())
    lengths = []
    handle = model.encoder.blocks[0].register_forward_hook(lambda mod, args, out: lengths.append(args[0].shape[1]))
    x_t, x_tk = frames(model.encoder)
    out = model(x_t, x_tk)
    handle.remove()
    # MAE: one pass over CLS + K patches of x_t. SiamMAE: all of x_t, then CLS + K patches of x_{t+k}.
    assert lengths == ([1 + 4] if objective == "mae" else [1 + 16, 1 + 4])
    for b in range(3):
        assert sorted(torch.cat([out.visible_idx[b], out.masked_idx[b]]).tolist()) == list(range(16))


def test_mae_ignores_the_future_frame_and_siammae_uses_the_past_one():
    masks = (torch.tensor([[0, 5, 10, 15]] * 3), torch.tensor([[i for i in range(16) if i % 5] for _ in range(3)]))
    mae = MAEModel(load_encoder("vit-micro-random"), small_cfg())
    x_t, x_tk = frames(mae.encoder)
    _, other = frames(mae.encoder, seed=7)
    torch.testing.assert_close(mae(x_t, x_tk, masks=masks).loss, mae(x_t, other, masks=masks).loss)
    siam = SiamMAEModel(load_encoder("vit-micro-random"), small_cfg())
    first = siam(x_t, x_tk, masks=masks)
    changed_past = siam(other, x_tk, masks=masks)
    torch.testing.assert_close(first.target, changed_past.target)  # the target is the future frame
    assert not torch.allclose(first.pred, changed_past.pred)  # the prediction reads the past frame


@pytest.mark.parametrize("objective", sorted(BASELINES))
def test_gradients_reach_encoder_and_decoder_and_steps_lower_the_loss(objective):
    torch.manual_seed(0)
    model = BASELINES[objective](load_encoder("vit-micro-random"), small_cfg())
    assert not hasattr(model, "frozen") and model.num_parameters()["frozen"] == 0
    x_t, x_tk = frames(model.encoder, batch=4)
    masks = model.sample_masks(4, torch.Generator().manual_seed(3))
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        optimizer.zero_grad()
        loss = model(x_t, x_tk, masks=masks).loss
        loss.backward()
        losses.append(loss.item())
        optimizer.step()
    assert all(p.grad is not None for p in model.trainable_parameters())
    assert any(p.grad.abs().sum() > 0 for p in model.encoder.parameters() if p.requires_grad)
    assert losses[-1] < 0.8 * losses[0]


@pytest.mark.parametrize("name", TEST_SIZED)
@pytest.mark.parametrize("objective", sorted(BASELINES))
def test_flops_match_torch_flop_counter(name, objective):
    model = BASELINES[objective](load_encoder(name), small_cfg())
    x_t, x_tk = frames(model.encoder, batch=1)
    with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        model(x_t, x_tk)
    # The pixel targets' normalisation and patchify are not matmuls: the counter and the estimate both skip them.
    assert model.flops_per_sample() == pytest.approx(counter.get_total_flops(), rel=0.01)


def test_default_mask_ratios_are_the_methods_own():
    encoder = load_encoder("vit-tiny-random")  # N = 196
    cfg = SparkLossConfig(decoder_width=64, decoder_depth=1, decoder_heads=4)
    assert MAEModel(encoder, cfg).num_visible == 49  # floor(0.25 * 196)
    assert SiamMAEModel(load_encoder("vit-tiny-random"), cfg).num_visible == 9  # floor(0.05 * 196)
    assert SparkModel(load_encoder("vit-tiny-random"), cfg).num_visible == 19  # floor(0.1 * 196)


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_activation_checkpointing_gives_the_same_gradients(objective):
    grads = []
    for checkpointing in (False, True):
        torch.manual_seed(0)
        model = build_model(load_encoder("vit-micro-random"), objective, small_cfg())
        model.set_checkpointing(checkpointing)
        x_t, x_tk = frames(model.encoder)
        masks = model.sample_masks(3, torch.Generator().manual_seed(2))
        model(x_t, x_tk, masks=masks).loss.backward()
        grads.append([p.grad.clone() for p in model.trainable_parameters()])
    for plain, recomputed in zip(*grads, strict=True):
        torch.testing.assert_close(plain, recomputed, atol=1e-6, rtol=1e-5)


def test_bad_input():
    with pytest.raises(ValueError, match=r"objective='byol' is unknown; use one of 'spark', 'mae', 'siammae'"):
        build_model(load_encoder("vit-micro-random"), "byol", small_cfg())
    with pytest.raises(ValueError, match=r"mask_ratio=1\.0 must lie strictly between 0 and 1"):
        small_cfg(mask_ratio=1.0)
    with pytest.raises(ValueError, match=r"mask_ratio=0\.95 \(siammae\) gives K = floor\(\(1 - 0\.95\) \* 16\) = 0"):
        SiamMAEModel(load_encoder("vit-micro-random"), small_cfg(mask_ratio=None))
    model = SiamMAEModel(load_encoder("vit-micro-random"), small_cfg())
    x_t, x_tk = frames(model.encoder)
    with pytest.raises(ValueError, match=r"x_t and x_tk must hold the same number of frames, got 3 and 2"):
        model(x_t, x_tk[:2])
    with pytest.raises(ValueError, match=r"masks must be \(visible \(B, K\), masked \(B, M\)\)"):
        model(x_t, x_tk, masks=(torch.zeros(3, 5, dtype=torch.long), torch.zeros(3, 11, dtype=torch.long)))
