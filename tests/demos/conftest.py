"""What the demo tests share: an exact, field-by-field comparison of two episodes."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

FIELDS = ("seed", "actions", "rewards", "states", "proprio", "successes", "sim_states", "model_state", "terminated")
FIELDS += ("truncated", "score")


def _assert_same_episode(a, b) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.pixels.keys() == b.pixels.keys()
    for view in a.pixels:
        np.testing.assert_array_equal(a.pixels[view], b.pixels[view])


@pytest.fixture
def assert_same_episode() -> Callable:
    """``assert_same_episode(a, b)``: every stored field and every pixel view equal, dtypes and shapes included."""
    return _assert_same_episode
