"""``ordered_map``'s spawned workers keep their thread pools to their share of the cores (``spark_gym.processes``),
as the async vector envs' workers do (tests/envs/test_vector.py)."""

from __future__ import annotations

import os

import pytest

from spark_gym.demos.parallel import ordered_map
from spark_gym.processes import THREAD_VARIABLES, thread_share


@pytest.mark.slow
def test_workers_keep_to_their_share_of_the_cores():
    # os.getenv runs in the worker (pickled by reference); os.getpid is a no-op initializer.
    values = list(ordered_map(os.getenv, THREAD_VARIABLES, workers=2, initializer=os.getpid))
    assert values == [str(thread_share(2))] * len(THREAD_VARIABLES)
