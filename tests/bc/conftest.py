"""A real demo file of one Meta-World task (2 episodes, 32 px, live frames stored) and a protocol small enough for
a CPU test, shared by the BC test modules."""

from __future__ import annotations

from pathlib import Path

import pytest

from spark_gym.bc import BCProtocol, preset

ENV = "SparkGym/Metaworld-reach-v0"


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    from spark_gym.demos.collect import collect_demos

    folder = tmp_path_factory.mktemp("demos")
    # Live frames stored, so the tests encode them instead of re-rendering 1000 frames each time.
    return collect_demos(ENV, episodes=2, out=folder, noise=0.1, image_size=32, workers=1, pixels=True)


def tiny_protocol(**overrides) -> BCProtocol:
    """cortexbench-metaworld cut down: 2 demos at 32 px, 2 epochs, 2 rollouts of 12 steps, one seed."""
    values = dict(demos=2, image_size=32, centre_crop=None, epochs=2, eval_every=1, eval_episodes=2, seeds=(1,),
                  horizon=12, hidden=(32, 32), batch_size=64)  # fmt: skip
    values.update(overrides)
    return preset("cortexbench-metaworld").replace(**values)
