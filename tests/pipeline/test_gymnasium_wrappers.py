"""Gymnasium's own wrappers below and above the Spark wrapper, on a registered SparkGym task: RecordVideo and
RecordEpisodeStatistics below it (they see the pixel env), FrameStackObservation and NormalizeObservation above it
(they see features), make_vec with the wrapper in each sub-env (sync and async), and gym.make(env.spec) rebuilding
the whole stack from the spec the wrapper records."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids)
from spark_gym.wrappers import SparkObservationWrapper

pytestmark = pytest.mark.sim

ENV = "SparkGym/Metaworld-reach-v0"
ENCODER = "vit-micro-random"
DIM = 64 + 4  # CLS + proprio


def spark(env: gym.Env) -> SparkObservationWrapper:
    return SparkObservationWrapper(env, encoder=ENCODER)


def test_record_video_and_episode_statistics_below_the_wrapper(tmp_path):
    pytest.importorskip("moviepy")
    base = gym.make(ENV, image_size=32, max_episode_steps=12)
    base = gym.wrappers.RecordVideo(base, str(tmp_path), episode_trigger=lambda i: True, disable_logger=True)
    env = spark(gym.wrappers.RecordEpisodeStatistics(base))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (DIM,)
    done, info = False, {}
    while not done:
        obs, _, terminated, truncated, info = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    assert info["episode"]["l"] == 12  # RecordEpisodeStatistics under the wrapper
    (video,) = tmp_path.glob("*.mp4")  # RecordVideo of the pixel env's own frames
    assert video.stat().st_size > 0


def test_frame_stack_and_normalize_above_the_wrapper():
    env = gym.wrappers.FrameStackObservation(spark(gym.make(ENV, image_size=32)), stack_size=3)
    env = gym.wrappers.NormalizeObservation(env)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, DIM) and obs.dtype == np.float32
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == (3, DIM) and np.isfinite(obs).all()
    env.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_with_the_wrapper_in_every_sub_env(mode):
    kwargs = {"vector_kwargs": {"context": "spawn"}} if mode == "async" else {}
    envs = gym.make_vec(ENV, num_envs=2, vectorization_mode=mode, wrappers=[spark], image_size=32, **kwargs)
    try:
        obs, _ = envs.reset(seed=[1, 2])
        assert obs.shape == (2, DIM) and not np.allclose(obs[0], obs[1])  # two starts, two features
        obs, *_ = envs.step(envs.action_space.sample())
        assert obs.shape == (2, DIM)
    finally:
        envs.close()


def test_gym_make_of_the_wrapped_spec_rebuilds_the_same_stack():
    env = spark(gym.make(ENV, image_size=32))
    again = gym.make(env.spec)
    try:
        assert isinstance(again, SparkObservationWrapper)
        assert again.spec.additional_wrappers == env.spec.additional_wrappers
        np.testing.assert_array_equal(env.reset(seed=4)[0], again.reset(seed=4)[0])
    finally:
        env.close()
        again.close()
