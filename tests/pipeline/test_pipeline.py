"""``FeaturePipeline``: offline rows equal the online wrappers' observations for the same recorded episode (single
and vector, every history and output form); the final observations of autoreset envs; its errors.

On the registered SparkGym envs (mujoco.Renderer), not in tests/wrappers: that folder's gymnasium pendulum viewers
return stale frames once other GL contexts come and go in the same process (see the Makefile).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids)
from spark_gym.encoders import load_encoder
from spark_gym.wrappers import FeaturePipeline, SparkObservationWrapper, SparkVectorObservationWrapper

pytestmark = pytest.mark.sim
ENV = "SparkGym/Metaworld-reach-v0"
ENCODER = "vit-micro-random"


class Tap(gym.ObservationWrapper):
    """Keeps the last raw observation that passed through (batched or not)."""

    def observation(self, obs):
        self.last = obs
        return obs


class VectorTap(gym.vector.VectorObservationWrapper):
    def observations(self, obs):
        self.last = obs
        return obs


@pytest.mark.parametrize("output", ["flat", "dict"])
@pytest.mark.parametrize(("frame_stack", "fusion"), [(1, "concat"), (3, "concat"), (3, "flare")])
def test_episode_inputs_equal_the_single_wrapper_online(closing, frame_stack, fusion, output):
    tap = Tap(gym.make(ENV, image_size=32))
    env = SparkObservationWrapper(tap, encoder=ENCODER, frame_stack=frame_stack, fusion=fusion, output=output)
    closing.append(env)
    obs, _ = env.reset(seed=3)
    online, frames, state = [obs], [tap.last["pixels"]], [tap.last["proprio"]]
    rng = np.random.default_rng(0)
    for _ in range(8):
        obs, *_ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        online.append(obs)
        frames.append(tap.last["pixels"])
        state.append(tap.last["proprio"])
    offline = env.pipeline.episode_inputs(np.stack(frames), np.stack(state))
    if output == "dict":
        for key in ("features", "proprio"):
            np.testing.assert_array_equal(np.stack([o[key] for o in online]), offline[key])
    else:
        np.testing.assert_array_equal(np.stack(online), offline)
        assert offline.dtype == np.float32 and offline.shape == (9, frame_stack * 64 + 4)
    # From cached features instead of frames: the same rows.
    features = env.pipeline.episode_features(np.stack(frames))
    again = env.pipeline.episode_inputs(features=features, proprio=np.stack(state))
    np.testing.assert_array_equal(again["features"] if output == "dict" else again,
                                  offline["features"] if output == "dict" else offline)  # fmt: skip


def test_episode_inputs_equal_each_sub_env_of_the_vector_wrapper(closing):
    tap = VectorTap(gym.make_vec(ENV, num_envs=2, vectorization_mode="sync", image_size=32))
    envs = SparkVectorObservationWrapper(tap, encoder=ENCODER, frame_stack=2, fusion="flare")
    closing.append(envs)
    obs, _ = envs.reset(seed=[1, 2])
    online, frames, state = [obs], [tap.last["pixels"]], [tap.last["proprio"]]
    rng = np.random.default_rng(1)
    for _ in range(5):
        obs, _, term, trunc, _ = envs.step(rng.uniform(-1, 1, (2, 4)).astype(np.float32))
        assert not (term | trunc).any()  # no autoreset inside the compared steps (500-step episodes)
        online.append(obs)
        frames.append(tap.last["pixels"])
        state.append(tap.last["proprio"])
    online_rows, frames, state = np.stack(online), np.stack(frames), np.stack(state)
    for i in range(2):
        offline = envs.pipeline.episode_inputs(frames[:, i], state[:, i])
        np.testing.assert_array_equal(online_rows[:, i], offline)


def test_final_observations_are_encoded_on_the_history_before_the_reset():
    encoder = load_encoder(ENCODER)
    space = spaces.Dict({"pixels": spaces.Box(0, 255, (32, 32, 3), np.uint8)})
    pipe = FeaturePipeline(space, encoder, num_envs=2, frame_stack=2)
    rng = np.random.default_rng(0)
    f = [{"pixels": rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)} for _ in range(3)]
    last = {"pixels": rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)}
    pipe.reset(f[0])
    pipe.step(f[1])
    inputs, final = pipe.step(f[2], done=np.array([False, True]), final_obs={1: last})
    enc = pipe.encode
    assert list(final) == [1]
    np.testing.assert_array_equal(final[1], np.concatenate([enc(f[1]["pixels"])[1], enc(last["pixels"][None])[0]]))
    np.testing.assert_array_equal(inputs[0], np.concatenate([enc(f[1]["pixels"])[0], enc(f[2]["pixels"])[0]]))
    restarted = enc(f[2]["pixels"])[1]
    np.testing.assert_array_equal(inputs[1], np.concatenate([restarted, restarted]))  # a new history


@pytest.fixture
def closing():
    envs: list = []
    yield envs
    for env in envs:
        env.close()


def test_bad_input():
    space = spaces.Dict({"pixels": spaces.Box(0, 255, (32, 32, 3), np.uint8)})
    pipe = FeaturePipeline(space, ENCODER)
    with pytest.raises(ValueError, match="takes frames or features"):
        pipe.episode_inputs()
    with pytest.raises(ValueError, match=r"features must be \(T \+ 1, 64\)"):
        pipe.episode_inputs(features=np.zeros((3, 5), np.float32))
    with pytest.raises(ValueError, match="takes no proprio"):
        pipe.episode_inputs(features=np.zeros((3, 64), np.float32), proprio=np.zeros((3, 4), np.float32))
    with pytest.raises(ValueError, match="frame_stack=0 must be >= 1"):
        FeaturePipeline(space, ENCODER, frame_stack=0)
    with pytest.raises(ValueError, match="holds no image"):
        FeaturePipeline(spaces.Box(-1, 1, (4,)), ENCODER)
