"""``make_vector_env``: async workers follow the worker rules (their thread share, die with the parent) and give
the same episodes as sync envs, pixels included; bad input is named."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from spark_gym.envs import make_vector_env
from spark_gym.envs.vector import AUTO_ASYNC_MIN_STEPS, resolve_vectorization
from spark_gym.processes import THREAD_VARIABLES, available_cores, thread_share

ENV = "SparkGym/Metaworld-reach-v0"
pytestmark = pytest.mark.sim


def probe_wrapper() -> type:
    """A wrapper whose ``worker_report()`` runs in the env's own process (a local class: cloudpickle sends it by
    value, so the spawned worker needs no test module)."""

    class Probe(gym.Wrapper):
        def worker_report(self) -> dict:
            import ctypes
            import ctypes.util
            import os

            import torch  # loaded now, with the environment the worker set

            signal = ctypes.c_int(0)
            ctypes.CDLL(ctypes.util.find_library("c")).prctl(2, ctypes.byref(signal), 0, 0, 0)  # PR_GET_PDEATHSIG
            return {
                "pid": os.getpid(),
                "torch_threads": torch.get_num_threads(),
                "environ": {name: os.environ.get(name) for name in THREAD_VARIABLES},
                "death_signal": signal.value,
            }

    return Probe


@pytest.mark.slow
@pytest.mark.parametrize("workers", [None, 1])
def test_async_workers_keep_to_their_share_of_the_cores_and_die_with_the_parent(workers):
    import os
    import signal

    envs = make_vector_env(ENV, 2, vectorization="async", workers=workers, wrappers=[probe_wrapper()], image_size=32)
    try:
        reports = envs.call("worker_report")
    finally:
        envs.close()
    share = thread_share(min(workers or available_cores(), 2))
    assert len({r["pid"] for r in reports}) == 2 and os.getpid() not in {r["pid"] for r in reports}
    for report in reports:
        assert report["torch_threads"] == share
        assert report["environ"] == dict.fromkeys(THREAD_VARIABLES, str(share))
        assert report["death_signal"] == signal.SIGKILL


@pytest.mark.slow
def test_async_and_sync_envs_give_the_same_episodes_frame_for_frame():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (8, 2, 4)).astype(np.float32)
    traces = {}
    for mode in ("sync", "async"):
        envs = make_vector_env(ENV, 2, vectorization=mode, image_size=32)
        try:
            obs, _ = envs.reset(seed=[3, 4])
            frames, rewards = [obs["pixels"]], []
            for action in actions:
                obs, reward, *_ = envs.step(action)
                frames.append(obs["pixels"])
                rewards.append(reward)
        finally:
            envs.close()
        traces[mode] = np.stack(frames), np.stack(rewards)
    np.testing.assert_array_equal(traces["sync"][0], traces["async"][0])
    np.testing.assert_array_equal(traces["sync"][1], traces["async"][1])
    assert traces["sync"][0].std() > 0  # real frames, not blank ones


def test_auto_is_async_only_for_long_pixel_evaluations_with_two_envs_stepping_at_once():
    long, short = AUTO_ASYNC_MIN_STEPS, AUTO_ASYNC_MIN_STEPS - 1
    assert resolve_vectorization("auto", pixels=True, vector_steps=long, workers=2) == "async"
    assert resolve_vectorization("auto", pixels=True, vector_steps=short, workers=2) == "sync"  # starts not paid back
    assert resolve_vectorization("auto", pixels=False, vector_steps=10 * long, workers=2) == "sync"  # oracle state
    assert resolve_vectorization("auto", pixels=True, vector_steps=long, workers=1) == "sync"  # one at a time
    default = "async" if available_cores() >= 2 else "sync"
    assert resolve_vectorization("auto", pixels=True, vector_steps=long) == default
    for mode in ("sync", "async"):  # explicit modes are kept
        assert resolve_vectorization(mode, pixels=False, vector_steps=1, workers=1) == mode
    with pytest.raises(ValueError, match=r"vectorization='fast' is not a vectorization mode; use one of 'auto', "):
        resolve_vectorization("fast", pixels=True, vector_steps=long)


def test_invalid_input():
    with pytest.raises(ValueError, match=r"vectorization='parallel' is not a vectorization mode; use one of 'sync'"):
        make_vector_env(ENV, 2, vectorization="parallel")
    with pytest.raises(ValueError, match=r"num_envs=0 must be an int >= 1"):
        make_vector_env(ENV, 0)
    with pytest.raises(ValueError, match=r"workers=0 must be an int >= 1, or None for one per core"):
        make_vector_env(ENV, 2, vectorization="async", workers=0)
