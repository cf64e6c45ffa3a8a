"""Shared fixtures. Tests build every model they use from configs; nothing is downloaded."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

if "PYTEST_XDIST_WORKER_COUNT" in os.environ:
    # Each pytest-xdist worker gets its share of the cores before torch is imported: with torch's default of one
    # thread per core in every worker, two workers on two cores stall 10-30x.
    _share = max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))
    for _name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_name, str(_share))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    try:
        import torch

        has_cuda = torch.cuda.is_available()
    except ImportError:
        has_cuda = False
    skip_gpu = pytest.mark.skip(reason="needs CUDA")
    for item in items:
        if "gpu" in item.keywords and not has_cuda:
            item.add_marker(skip_gpu)


@pytest.fixture
def opened():
    """A list to append envs to; each is closed when the test ends (pass or fail)."""
    envs: list = []
    yield envs
    for env in envs:
        env.close()


@pytest.fixture
def run_docstring_example():
    """Run the docstring example of ``module.name`` as a doctest (ELLIPSIS, NORMALIZE_WHITESPACE) and fail with its
    report. Globals: the module's, plus gym, np, torch, load_encoder, SparkLossConfig, SSLConfig and two frame
    batches x_t, x_tk (float (2, 3, 32, 32) in [0, 1]) that the trainer's examples take."""
    import doctest
    import importlib
    import io

    def run(module: str, name: str) -> None:
        import gymnasium as gym
        import numpy as np
        import torch

        import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids)
        from spark_gym.encoders import load_encoder
        from spark_gym.trainer import SparkLossConfig
        from spark_gym.trainer.ssl import SSLConfig

        extra = dict(gym=gym, np=np, torch=torch, load_encoder=load_encoder, SparkLossConfig=SparkLossConfig,
                     SSLConfig=SSLConfig, x_t=torch.rand(2, 3, 32, 32), x_tk=torch.rand(2, 3, 32, 32))  # fmt: skip
        found = {t.name: t for t in doctest.DocTestFinder().find(importlib.import_module(module), extraglobs=extra)}
        test = found[f"{module}.{name}"] if name else found[module]
        assert test.examples, f"{module}.{name} has no example"
        report = io.StringIO()
        runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
        runner.run(test, out=report.write)
        assert runner.failures == 0, report.getvalue()

    return run
