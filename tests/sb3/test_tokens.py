"""SB3 on token features and several cameras: the extractor against per-camera encodings, a trained neck with a
frozen encoder, learn(64) on tokens through the wrapper and through the extractor, SB3's check_env, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_checker import check_env

from spark_gym.encoders import load_encoder
from spark_gym.sb3 import SparkFeaturesExtractor, TokenNeckExtractor, make_sb3_env
from spark_gym.wrappers import FeatureKind, SparkObservationWrapper

from .conftest import DIM, DMC, ENCODER, SIZE


def tokens(encoder, frames: np.ndarray, spec: str) -> np.ndarray:
    with torch.no_grad():
        return FeatureKind.parse(spec).extract(encoder(frames)).numpy()


def test_extractor_fuses_cameras_and_pools_tokens():
    encoder = load_encoder(ENCODER)
    rng = np.random.default_rng(0)
    left, right = (rng.integers(0, 256, (3, SIZE, SIZE, 3), dtype=np.uint8) for _ in range(2))
    image = spaces.Box(0, 255, (3, SIZE, SIZE), np.uint8)
    space = spaces.Dict({"pixels/left": image, "pixels/right": image})
    frames = {"pixels/left": left, "pixels/right": right}
    obs = {key: torch.from_numpy(v).permute(0, 3, 1, 2).float() / 255.0 for key, v in frames.items()}
    plain = SparkFeaturesExtractor(space, encoder=ENCODER, features="tokens:2x2", neck="none")
    assert plain.features_dim == 2 * DIM * 4
    expected = np.concatenate([tokens(encoder, left, "tokens:2x2"), tokens(encoder, right, "tokens:2x2")], axis=1)
    np.testing.assert_allclose(plain(obs).numpy(), expected, atol=1e-5, rtol=0)
    averaged = SparkFeaturesExtractor(space, encoder=ENCODER, features="mean", camera_fusion="mean")
    mean = (tokens(encoder, left, "mean") + tokens(encoder, right, "mean")) / 2
    np.testing.assert_allclose(averaged(obs).numpy(), mean, atol=1e-5, rtol=0)
    # A conv neck (the auto choice for tokens) trains while the frozen encoder does not.
    necked = SparkFeaturesExtractor(space, encoder=ENCODER, features="tokens:2x2", neck_kwargs={"flat_size": 32})
    assert necked.neck is not None and necked.features_dim == 2 * 8 * 4
    necked(obs).sum().backward()
    assert necked.neck.layers[0].weight.grad is not None
    assert all(p.grad is None for p in necked.encoder.parameters())


@pytest.mark.sim
def test_ppo_learns_on_wrapper_tokens_through_a_neck(closing):
    env = make_sb3_env(DMC, 2, encoder=ENCODER, image_size=SIZE, seed=0, frame_stack=2, features="tokens:2x2")
    closing.append(env)
    assert env.observation_space.shape == (2 * DIM * 4,)
    layout = env.feature_layout.to_dict()
    assert layout == {"kind": "tokens:2x2", "dim": DIM, "views": 2, "proprio_dim": 0}
    kwargs = dict(features_extractor_class=TokenNeckExtractor,
                  features_extractor_kwargs=dict(layout=layout, neck="attention"))  # fmt: skip
    model = PPO("MlpPolicy", env, policy_kwargs=kwargs, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    assert model.num_timesteps == 64 and model.policy.features_extractor.features_dim == 2 * DIM


@pytest.mark.sim
def test_sac_learns_with_the_extractor_on_tokens():
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(DMC, env_kwargs=dict(image_size=SIZE))
    kwargs = dict(features_extractor_class=SparkFeaturesExtractor,
                  features_extractor_kwargs=dict(encoder=ENCODER, features="tokens:2x2", neck="conv",
                                                 neck_kwargs={"flat_size": 16}))  # fmt: skip
    try:
        model = SAC("MultiInputPolicy", env, policy_kwargs=kwargs, buffer_size=200, learning_starts=16, seed=0)
        model.learn(64)
        assert model.num_timesteps == 64
    finally:
        env.close()


@pytest.mark.sim
def test_sb3_check_env_on_token_features(closing):
    single = SparkObservationWrapper(gym.make(DMC, image_size=SIZE), encoder=ENCODER, features="tokens:4x4")
    closing.append(single)
    assert single.observation_space.shape == (DIM * 16,)
    check_env(single, warn=True, skip_render_check=True)


def test_invalid_input():
    image = spaces.Box(0, 255, (3, SIZE, SIZE), np.uint8)
    with pytest.raises(ValueError, match=r"neck='conv' reads a token grid, but the features are 'cls'"):
        SparkFeaturesExtractor(image, encoder=ENCODER, neck="conv")
    with pytest.raises(ValueError, match=r"neck_kwargs=\{'flat_size': 64\} but no neck runs"):
        SparkFeaturesExtractor(image, encoder=ENCODER, neck_kwargs={"flat_size": 64})
    with pytest.raises(ValueError, match=r"K = 3 does not divide the encoder's 4 x 4 patch grid"):
        SparkFeaturesExtractor(image, encoder=ENCODER, features="tokens:3x3")
    layout = {"kind": "tokens:2x2", "dim": DIM, "views": 2, "proprio_dim": 0}
    with pytest.raises(ValueError, match=r"reads 512 values, but observations have 256.*feature_layout"):
        TokenNeckExtractor(spaces.Box(-np.inf, np.inf, (256,), np.float32), layout=layout)
    with pytest.raises(ValueError, match=r"neck='none' leaves nothing to do"):
        TokenNeckExtractor(spaces.Box(-np.inf, np.inf, (512,), np.float32), layout=layout, neck="none")
    two = spaces.Dict({"pixels/a": image, "pixels/b": spaces.Box(0, 255, (3, 2 * SIZE, 2 * SIZE), np.uint8)})
    with pytest.raises(ValueError, match=rf"different shapes or dtypes \(pixels/a: \(3, {SIZE}, {SIZE}\) uint8"):
        SparkFeaturesExtractor(two, encoder=ENCODER)
    # A float camera beside a uint8 one would be scaled by the first one's rule: refused, before the encoder loads.
    mixed = spaces.Dict({"pixels/a": image, "pixels/b": spaces.Box(0.0, 1.0, (3, SIZE, SIZE), np.float32)})
    with pytest.raises(ValueError, match=rf"pixels/b: \(3, {SIZE}, {SIZE}\) float32\); one batched forward needs one"):
        SparkFeaturesExtractor(mixed, encoder="no-such-encoder")
