"""SparkVectorObservationWrapper: one batched forward equals per-env encoding; histories follow autoreset."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

from spark_gym.encoders import load_encoder
from spark_gym.wrappers import SparkObservationWrapper, SparkVectorObservationWrapper

from .conftest import ENCODER, VectorTap, pendulum, pendulum_vec

pytestmark = pytest.mark.sim
DIM = 64


@pytest.fixture(scope="module")
def encoder():
    return load_encoder(ENCODER)


def per_env_reference(encoder, pixels: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return np.stack([encoder(frame[None]).cls[0].numpy() for frame in pixels])


def test_batch_equals_per_env_results(encoder):
    tap = VectorTap(pendulum_vec(3))
    envs = SparkVectorObservationWrapper(tap, encoder=encoder, proprio_key="state")
    try:
        assert envs.single_observation_space.shape == (DIM + 4,)
        assert envs.observation_space.shape == (3, DIM + 4)
        obs, _ = envs.reset(seed=0)
        envs.action_space.seed(0)
        for step in range(12):
            raw = tap.last
            expected = np.concatenate([per_env_reference(encoder, raw["pixels"]), raw["state"]], axis=1)
            np.testing.assert_allclose(obs, expected, atol=1e-5, rtol=0, err_msg=f"step {step}")
            assert envs.observation_space.contains(obs)
            obs, *_ = envs.step(envs.action_space.sample())
    finally:
        envs.close()


def run_until_done(envs, steps: int = 200):
    """Step with strong random actions until some sub-env ends; return (obs, done mask, info)."""
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, _, term, trunc, info = envs.step(rng.uniform(-3, 3, size=envs.action_space.shape).astype(np.float32))
        done = np.logical_or(term, trunc)
        if done.any():
            return obs, done, info
    raise AssertionError("no sub-env terminated")


def test_next_step_autoreset_restarts_history():
    envs = SparkVectorObservationWrapper(
        pendulum_vec(2), encoder=ENCODER, proprio_key=None, frame_stack=3, fusion="flare"
    )
    try:
        obs, _ = envs.reset(seed=0)
        np.testing.assert_array_equal(obs[:, : 2 * DIM], 0.0)  # a new history has zero deltas
        _, done, _ = run_until_done(envs)
        obs, *_ = envs.step(np.zeros((2, 1), np.float32))  # the reset step of the finished sub-envs
        np.testing.assert_array_equal(obs[done, : 2 * DIM], 0.0)
        if (~done).any():
            assert np.abs(obs[~done, DIM : 2 * DIM]).max() > 0  # running sub-envs keep their history
    finally:
        envs.close()


def test_same_step_autoreset_wraps_final_obs():
    envs = SparkVectorObservationWrapper(
        pendulum_vec(2, autoreset_mode=AutoresetMode.SAME_STEP), encoder=ENCODER, frame_stack=2, fusion="flare"
    )
    try:
        envs.reset(seed=0)
        obs, done, info = run_until_done(envs)
        np.testing.assert_array_equal(obs[done, :DIM], 0.0)  # already the new episode's first frame
        for i in np.flatnonzero(done):
            final = info["final_obs"][i]
            assert final.shape == (2 * DIM,) and np.abs(final[:DIM]).max() > 0
            assert envs.single_observation_space.contains(final.astype(np.float32))
    finally:
        envs.close()


def test_reset_mask_resets_only_masked_histories():
    envs = SparkVectorObservationWrapper(
        pendulum_vec(2, autoreset_mode=AutoresetMode.DISABLED), encoder=ENCODER, frame_stack=2
    )
    try:
        envs.reset(seed=0)
        before, *_ = envs.step(np.full((2, 1), 0.5, np.float32))
        after, _ = envs.reset(options={"reset_mask": np.array([True, False])})
        np.testing.assert_array_equal(after[0, :DIM], after[0, DIM:])  # env 0 starts over
        np.testing.assert_array_equal(after[1], before[1])  # env 1 is untouched
    finally:
        envs.close()


def test_vector_matches_single_wrapper_frame_stacks(encoder):
    """One history logic drives both wrappers: each sub-env of a vector equals a single wrapped env."""
    vec = SparkVectorObservationWrapper(
        pendulum_vec(2, render_only=True), encoder=encoder, frame_stack=3, fusion="flare"
    )
    singles = [SparkObservationWrapper(pendulum(), encoder=encoder, frame_stack=3, fusion="flare") for _ in range(2)]
    try:
        batch, _ = vec.reset(seed=[5, 6])
        for i, env in enumerate(singles):
            np.testing.assert_allclose(batch[i], env.reset(seed=5 + i)[0], atol=1e-5, rtol=0)
        actions = np.linspace(-0.4, 0.4, 2, dtype=np.float32)[:, None]
        for _ in range(4):
            batch, *_ = vec.step(actions)
            for i, env in enumerate(singles):
                np.testing.assert_allclose(batch[i], env.step(actions[i])[0], atol=1e-5, rtol=0)
    finally:
        vec.close()
        for env in singles:
            env.close()


def test_async_vector_env_encodes_in_main_process():
    # Forked workers hang in their first GL call once the parent has rendered: spawn them.
    envs = gym.make_vec(
        "InvertedPendulum-v5",
        num_envs=2,
        vectorization_mode="async",
        render_mode="rgb_array",
        width=32,
        height=32,
        wrappers=[gym.wrappers.AddRenderObservation],
        vector_kwargs={"context": "spawn"},
    )
    wrapped = SparkVectorObservationWrapper(envs, encoder=ENCODER)
    try:
        obs, _ = wrapped.reset(seed=0)
        assert obs.shape == (2, DIM) and obs.dtype == np.float32
        obs, *_ = wrapped.step(np.zeros((2, 1), np.float32))
        assert np.isfinite(obs).all()
    finally:
        wrapped.close()
