"""The worker rules of ``spark_gym.processes``: a worker's share of the cores, and what limiting its threads sets."""

from __future__ import annotations

import os

import pytest
import torch

from spark_gym.processes import THREAD_VARIABLES, available_cores, limit_threads, thread_share


def test_thread_share_is_cores_over_workers_and_at_least_one():
    assert thread_share(1, cores=16) == 16
    assert thread_share(3, cores=16) == 5
    assert thread_share(16, cores=16) == thread_share(40, cores=16) == 1
    assert thread_share(1) == available_cores() >= 1


def test_limit_threads_sets_the_pools_of_libraries_loaded_before_and_after(monkeypatch):
    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    threads = torch.get_num_threads()
    try:
        limit_threads(1)
        assert torch.get_num_threads() == 1  # torch was loaded already: its pool is resized
        assert all(os.environ[name] == "1" for name in THREAD_VARIABLES)  # read by libraries loaded later
    finally:
        torch.set_num_threads(threads)


def test_invalid_input():
    for bad in (0, -1, 1.5, True, None):
        with pytest.raises(ValueError, match=r"thread_share: workers=.* must be an int >= 1"):
            thread_share(bad)
        with pytest.raises(ValueError, match=r"limit_threads: threads=.* must be an int >= 1"):
            limit_threads(bad)
