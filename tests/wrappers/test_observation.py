"""SparkObservationWrapper on real MuJoCo envs: features against the encoder, spaces, stacking, specs."""

from __future__ import annotations

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from spark_gym.encoders import load_encoder
from spark_gym.wrappers import SparkObservationWrapper

from .conftest import ENCODER, Tap, collect_freed_renderers, pendulum, pendulum_dict, pendulum_image

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def encoder():
    return load_encoder(ENCODER)


def reference(encoder, frame: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return encoder(frame[None]).cls[0].numpy()


def tapped_rollout(inner: gym.Env, steps: int, seed: int = 0, **kwargs):
    """Yield (raw obs the wrapper saw, wrapped obs, tap) over ``steps`` random steps with resets."""
    tap = Tap(inner)
    env = SparkObservationWrapper(tap, **kwargs)
    try:
        obs, _ = env.reset(seed=seed)
        yield tap.last, obs, tap
        env.action_space.seed(seed)
        for _ in range(steps):
            obs, _, term, trunc, _ = env.step(env.action_space.sample())
            yield tap.last, obs, tap
            if term or trunc:
                obs, _ = env.reset()
                yield tap.last, obs, tap
    finally:
        env.close()


def test_dict_features_equal_encoder_cls_plus_proprio(encoder):
    seen = 0
    for raw, obs, _ in tapped_rollout(pendulum_dict(), 25, encoder=encoder, proprio_key="state"):
        expected = np.concatenate([reference(encoder, raw["pixels"]), raw["state"].astype(np.float32)])
        assert obs.dtype == np.float32 and obs.shape == (encoder.embed_dim + 4,)
        np.testing.assert_allclose(obs, expected, atol=1e-5, rtol=0)
        seen += 1
    assert seen > 26  # at least one reset after termination


def test_image_box_input(encoder):
    for raw, obs, _ in tapped_rollout(pendulum_image(), 5, encoder=encoder):
        np.testing.assert_allclose(obs, reference(encoder, raw), atol=1e-5, rtol=0)


def test_render_based_input(encoder):
    for _, obs, tap in tapped_rollout(pendulum(), 5, encoder=encoder):
        np.testing.assert_allclose(obs, reference(encoder, tap.render()), atol=1e-5, rtol=0)


def test_channels_first_input(encoder):
    chw_space = gym.spaces.Box(0, 255, (3, 32, 32), np.uint8)
    chw = gym.wrappers.TransformObservation(pendulum_image(), lambda o: np.transpose(o, (2, 0, 1)), chw_space)
    for raw, obs, _ in tapped_rollout(chw, 3, encoder=encoder):
        assert raw.shape == (3, 32, 32)
        np.testing.assert_allclose(obs, reference(encoder, np.transpose(raw, (1, 2, 0))), atol=1e-5, rtol=0)


def test_observation_space_holds_every_observation(closing):
    env = SparkObservationWrapper(pendulum_dict(), encoder=ENCODER, proprio_key="state", frame_stack=3, fusion="flare")
    closing.append(env)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (3 * 64 + 4,)
    assert env.observation_space.contains(obs)
    for _ in range(40):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        if term or trunc:
            obs, _ = env.reset()
            assert env.observation_space.contains(obs)


@pytest.mark.parametrize("kwargs", [{}, {"frame_stack": 3, "fusion": "flare", "output": "dict"}])
def test_check_env_passes(kwargs):
    collect_freed_renderers()
    env = SparkObservationWrapper(pendulum_dict(), encoder=ENCODER, proprio_key="state", **kwargs)
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_dict_output(closing, encoder):
    env = SparkObservationWrapper(pendulum_dict(), encoder=encoder, proprio_key="state", output="dict")
    closing.append(env)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"features", "proprio"}
    assert obs["features"].shape == (64,) and obs["proprio"].shape == (4,)
    assert obs["proprio"].dtype == np.float32 and env.observation_space.contains(obs)


def stacked(obs: np.ndarray, k: int, dim: int = 64) -> np.ndarray:
    return obs.reshape(k, dim)


def test_frame_stack_concat_resets_on_reset(closing, encoder):
    env = SparkObservationWrapper(pendulum_image(), encoder=encoder, frame_stack=3)
    closing.append(env)
    first, _ = env.reset(seed=0)
    slots = stacked(first, 3)
    np.testing.assert_array_equal(slots[0], slots[1])
    np.testing.assert_array_equal(slots[1], slots[2])
    frames = [slots[2]]
    for _ in range(2):
        obs, *_ = env.step(np.zeros(1))
        frames.append(stacked(obs, 3)[2])
    # Oldest first: after two steps the slots are exactly [f0, f1, f2].
    np.testing.assert_array_equal(stacked(obs, 3), np.stack(frames))
    assert not np.allclose(frames[0], frames[2])
    again, _ = env.reset(seed=5)
    slots = stacked(again, 3)
    np.testing.assert_array_equal(slots[0], slots[2])  # nothing of the last episode remains
    np.testing.assert_allclose(slots[2], reference(encoder, env.unwrapped.render()), atol=1e-5)


def test_frame_stack_flare_is_deltas_then_latest(closing, encoder):
    concat = SparkObservationWrapper(pendulum(), encoder=encoder, frame_stack=3)
    flare = SparkObservationWrapper(pendulum(), encoder=encoder, frame_stack=3, fusion="flare")
    closing += [concat, flare]
    c, _ = concat.reset(seed=1)
    f, _ = flare.reset(seed=1)
    np.testing.assert_array_equal(stacked(f, 3)[:2], 0.0)
    for _ in range(3):
        c, *_ = concat.step(np.full(1, 0.5))
        f, *_ = flare.step(np.full(1, 0.5))
    cs = stacked(c, 3)
    expected = np.concatenate([cs[1] - cs[0], cs[2] - cs[1], cs[2]])
    np.testing.assert_allclose(f, expected, atol=1e-6)


def test_bfloat16_features_close_to_float32(closing):
    fp32 = SparkObservationWrapper(pendulum(), encoder=ENCODER)
    bf16 = SparkObservationWrapper(pendulum(), encoder=ENCODER, dtype="bfloat16")
    closing += [fp32, bf16]
    a, _ = fp32.reset(seed=0)
    b, _ = bf16.reset(seed=0)
    assert b.dtype == np.float32
    cosine = float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    assert cosine > 0.99 and not np.array_equal(a, b)


def test_spec_round_trip_shares_the_encoder(closing):
    env = SparkObservationWrapper(pendulum(), encoder=ENCODER, frame_stack=2, fusion="flare")
    closing.append(env)
    text = env.spec.to_json()
    kwargs = json.loads(text)["additional_wrappers"][-1]["kwargs"]
    assert kwargs == {
        "encoder": ENCODER,
        "pixel_key": None,
        "proprio_key": None,
        "frame_stack": 2,
        "fusion": "flare",
        "device": "cpu",
        "dtype": "float32",
        "output": "flat",
        "features": "cls",
        "camera_fusion": "concat",
    }
    remade = gym.make(gym.envs.registration.EnvSpec.from_json(text))
    closing.append(remade)
    assert isinstance(remade, SparkObservationWrapper)
    assert remade.encoder is env.encoder  # one model per process, not one per env
    np.testing.assert_array_equal(remade.reset(seed=4)[0], env.reset(seed=4)[0])
    pickle.loads(pickle.dumps(env.spec))


def test_loaded_encoder_is_used_as_is(closing, encoder, tmp_path):
    saved = encoder.save_pretrained(tmp_path / "enc")
    mine = load_encoder(saved)
    env = SparkObservationWrapper(pendulum_image(), encoder=mine)
    closing.append(env)
    assert env.encoder is mine
    assert json.loads(env.spec.to_json())["additional_wrappers"][-1]["kwargs"]["encoder"] == str(saved)


def test_seeded_determinism(closing):
    a = SparkObservationWrapper(pendulum(), encoder=ENCODER)
    b = SparkObservationWrapper(pendulum(), encoder=ENCODER)
    closing += [a, b]
    np.testing.assert_array_equal(a.reset(seed=11)[0], b.reset(seed=11)[0])
    for _ in range(5):
        action = np.full(1, 0.3)
        np.testing.assert_array_equal(a.step(action)[0], b.step(action)[0])
