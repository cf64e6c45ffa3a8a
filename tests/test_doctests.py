"""The runnable docstring examples, run as doctests (the others show calls on a user's own files or Hub models).
The SB3 and Gymnasium-wrapper examples run in tests/sb3 and tests/wrappers, in those folders' own processes."""

from __future__ import annotations

import pytest

EXAMPLES = [
    ("spark_gym.bc.policy", "BCPolicy"),
    ("spark_gym.encoders.encoder", "SparkEncoder"),
    ("spark_gym.envs.metaworld", "MetaworldPixelEnv"),
    ("spark_gym.envs.dmc", "DMCPixelEnv"),
    ("spark_gym.envs.kitchen", "KitchenPixelEnv"),
    ("spark_gym.demos.experts.metaworld", "MetaworldExpert"),
    ("spark_gym.demos.experts.kitchen", "KitchenExpert"),
    ("spark_gym.demos.experts.dmc", "DMCExpert"),
    ("spark_gym.demos.experts.dmc", "DMCStateEnv"),
    ("spark_gym.demos.experts.dmc", "NumpyActor"),
    ("spark_gym.trainer.model", "SparkModel"),
    ("spark_gym.trainer.baselines", "MAEModel"),
    ("spark_gym.trainer.baselines", "SiamMAEModel"),
    ("spark_gym.trainer.ssl", "DINOModel"),
    ("spark_gym.trainer.ssl", "MoCoV3Model"),
    ("spark_gym.trainer.ssl", "SimCLRModel"),
    ("spark_gym.wrappers.pipeline", "FeaturePipeline"),
]


@pytest.mark.sim
@pytest.mark.parametrize(("module", "name"), EXAMPLES, ids=[f"{m}.{n}" for m, n in EXAMPLES])
def test_docstring_example_runs(run_docstring_example, module, name):
    run_docstring_example(module, name)
