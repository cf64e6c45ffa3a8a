"""The ridge probe against independent references: a known linear state is recovered (R^2 near 1), noise gives
R^2 near 0, the fit equals least squares, R^2 equals its textbook formula, constant dimensions are left out."""

from __future__ import annotations

import numpy as np
import pytest

from spark_gym.probe import fit_ridge, probe_features, r2_per_dim, split_episodes


def synthetic(rows: int, dims: int = 16, states: int = 5, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(rows, dims)) * rng.uniform(0.1, 10, size=dims) + rng.normal(size=dims)
    mixing = rng.normal(size=(dims, states))
    return features, features @ mixing + rng.normal(size=states), mixing


def test_a_linear_state_is_recovered():
    x, y, _ = synthetic(600)
    result = probe_features(x[:400], y[:400], x[400:], y[400:])
    assert result.r2 > 0.999
    assert all(v > 0.999 for v in result.r2_per_dim)
    assert (result.train_frames, result.test_frames) == (400, 200)


def test_noise_gives_r2_near_zero():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2000, 16))
    y = rng.normal(size=(2000, 4))  # independent of x
    result = probe_features(x[:1500], y[:1500], x[1500:], y[1500:])
    assert -0.05 < result.r2 < 0.03
    assert result.alpha >= 100  # the validation split picks strong shrinkage for pure noise


def test_fit_equals_least_squares_at_small_alpha():
    x, y, _ = synthetic(200, dims=6, states=3, seed=2)
    y = y + np.random.default_rng(3).normal(size=y.shape)
    probe = fit_ridge(x, y, alpha=1e-9)
    design = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    np.testing.assert_allclose(probe.predict(x), design @ coef, rtol=1e-7, atol=1e-7)


def test_ridge_shrinks_towards_the_mean():
    x, y, _ = synthetic(100, seed=4)
    strong = fit_ridge(x, y, alpha=1e12)
    np.testing.assert_allclose(strong.predict(x), np.broadcast_to(y.mean(0), y.shape), atol=1e-6 * np.abs(y).max())


def test_r2_matches_the_textbook_formula_and_skips_constant_dims():
    rng = np.random.default_rng(5)
    y = rng.normal(size=(50, 3))
    y[:, 2] = 4.0  # a padding dimension, as in Meta-World's state
    pred = y + rng.normal(scale=0.5, size=y.shape)
    r2 = r2_per_dim(y, pred)
    for j in range(2):
        expected = 1 - np.sum((y[:, j] - pred[:, j]) ** 2) / np.sum((y[:, j] - y[:, j].mean()) ** 2)
        assert r2[j] == pytest.approx(expected, rel=1e-12)
    assert np.isnan(r2[2])
    x = rng.normal(size=(50, 4))
    targets = np.stack([x @ rng.normal(size=4), np.full(50, 1.0)], axis=1)
    result = probe_features(x[:40], targets[:40], x[40:], targets[40:])
    assert result.r2_per_dim[1] is None and result.r2 > 0.99


def test_episode_split_and_bad_input():
    assert split_episodes(10, 0.2) == (list(range(8)), [8, 9])
    assert split_episodes(2, 0.2) == ([0], [1])
    with pytest.raises(ValueError, match="at least 2 episodes"):
        split_episodes(1, 0.2)
    with pytest.raises(ValueError, match="holdout"):
        split_episodes(10, 1.0)
    with pytest.raises(ValueError, match="alpha"):
        fit_ridge(np.ones((4, 2)), np.ones((4, 1)), alpha=0)
    with pytest.raises(ValueError, match=r"\(N, D\) features"):
        fit_ridge(np.ones(4), np.ones((4, 1)), alpha=1)
    with pytest.raises(ValueError, match="held-out frames"):
        probe_features(np.ones((10, 2)), np.ones((10, 1)), np.ones((1, 2)), np.ones((1, 1)))
