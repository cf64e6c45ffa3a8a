"""The necks over token-grid features: shapes, the conv neck against torch's conv on the hand-reshaped grids,
gradients, the attention pool's invariance to token order, and bad input."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from spark_gym.necks import TokenAttentionPool, TokenConvNeck, build_neck, resolve_neck


def test_conv_neck_equals_a_conv_over_each_view():
    torch.manual_seed(0)
    views, dim, grid, proprio = 3, 8, 2, 4
    neck = TokenConvNeck(views, dim, grid, proprio, flat_size=20, norm="group").eval()
    assert neck.channels == 5 and neck.output_dim == views * 5 * 4 + proprio
    x = torch.randn(6, views * dim * grid * grid + proprio)
    out = neck(x)
    conv, norm = neck.layers[0], neck.layers[1]
    expected = []
    for view in range(views):
        # View v's block of the flat input, as the pipeline lays it out: (D, K, K) channels-first.
        block = x[:, view * dim * 4 : (view + 1) * dim * 4].reshape(6, dim, grid, grid)
        expected.append(F.relu(norm(F.conv2d(block, conv.weight, padding=1))).flatten(1))
    expected.append(x[:, -proprio:])
    torch.testing.assert_close(out, torch.cat(expected, dim=1))
    out.sum().backward()
    assert conv.weight.grad is not None and conv.weight.grad.abs().sum() > 0


def test_attention_pool_shape_and_token_order():
    torch.manual_seed(1)
    pool = TokenAttentionPool(views=2, dim=8, grid=2, proprio_dim=0).eval()
    x = torch.randn(4, 2 * 8 * 4)
    out = pool(x)
    assert out.shape == (4, 16) and pool.output_dim == 16
    # Attention pooling ignores the order of a view's tokens (no position encoding): permute the 4 cells.
    grids = x.reshape(4, 2, 8, 4)[..., [2, 0, 3, 1]].reshape(4, -1)
    torch.testing.assert_close(pool(grids), out)


def test_build_neck_reads_a_feature_layout():
    layout = {"kind": "tokens:2x2", "dim": 8, "views": 3, "proprio_dim": 4}
    assert isinstance(build_neck("conv", layout, flat_size=16), TokenConvNeck)
    assert build_neck("attention", layout).output_dim == 3 * 8 + 4
    assert build_neck("none", layout) is None
    assert resolve_neck("auto", "tokens:2x2", "t") == "conv" and resolve_neck("auto", "cls", "t") == "none"


def test_bad_input():
    with pytest.raises(ValueError, match=r"neck='mlp' is unknown; use 'auto'"):
        resolve_neck("mlp", "tokens:2x2", "BCProtocol")
    with pytest.raises(ValueError, match=r"neck='conv' reads a token grid, but the features are 'cls'.*tokens:KxK"):
        resolve_neck("conv", "cls", "BCProtocol")
    with pytest.raises(ValueError, match=r"norm='layer' is unknown; use 'batch' or 'group'"):
        TokenConvNeck(1, 8, 2, norm="layer")
    with pytest.raises(ValueError, match=r"heads=3 must be an int >= 1 that divides D = 8"):
        TokenAttentionPool(1, 8, 2, heads=3)
    with pytest.raises(ValueError, match=r"views=0 must be an int >= 1"):
        TokenConvNeck(0, 8, 2)
    neck = TokenConvNeck(2, 8, 2, 3, flat_size=8)
    with pytest.raises(ValueError, match=r"expects inputs \(B, 67\) \(2 views of \(8, 2, 2\) \+ 3 proprio\), got"):
        neck(torch.zeros(2, 64))
