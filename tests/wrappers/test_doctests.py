"""The Gymnasium wrappers' docstring examples, run as doctests."""

from __future__ import annotations

import pytest

EXAMPLES = [("spark_gym.wrappers.observation", "SparkObservationWrapper"),
            ("spark_gym.wrappers.vector", "SparkVectorObservationWrapper")]  # fmt: skip


@pytest.mark.sim
@pytest.mark.parametrize(("module", "name"), EXAMPLES, ids=[n for _, n in EXAMPLES])
def test_docstring_example_runs(run_docstring_example, module, name):
    run_docstring_example(module, name)
