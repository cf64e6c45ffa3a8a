"""The SB3 docstring examples, run as doctests."""

from __future__ import annotations

import pytest

EXAMPLES = [("spark_gym.sb3.env", "make_sb3_env"), ("spark_gym.sb3.vec_env", "SparkVecEnvWrapper"),
            ("spark_gym.sb3.extractor", "SparkFeaturesExtractor"),
            ("spark_gym.sb3.extractor", "TokenNeckExtractor")]  # fmt: skip


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize(("module", "name"), EXAMPLES, ids=[n for _, n in EXAMPLES])
def test_docstring_example_runs(run_docstring_example, module, name):
    run_docstring_example(module, name)
