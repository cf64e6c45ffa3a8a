"""``evaluate_agent`` and ``run_bc`` in sync and async vector envs: the same episodes, one encoder forward per step
in this process either way; bad ``vectorization`` values named with their fix."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from spark_gym.bc import BCAgent, evaluate_agent, preset, run_bc
from spark_gym.bc.policy import BCPolicy
from spark_gym.encoders import load_encoder

ENV = "SparkGym/Metaworld-reach-v0"
KWARGS = {"image_size": 32, "camera": "top_cap2"}
pytestmark = pytest.mark.sim


def agent(oracle: bool = False) -> BCAgent:
    """A small random agent whose actions move the arm (so episodes differ by seed)."""
    torch.manual_seed(0)
    encoder = None if oracle else load_encoder("vit-micro-random")
    input_dim = 39 if oracle else 3 * encoder.embed_dim + 4
    policy = BCPolicy(input_dim, 4, (16,), last_layer_scale=1.0)
    policy.train()
    policy(torch.randn(32, input_dim))  # running statistics that differ from the initial ones
    return BCAgent.create(policy, env_id=ENV, env_kwargs=KWARGS, encoder=encoder, chunk=1,
                          pipeline=preset("cortexbench-metaworld").pipeline_options(),
                          action_space=spaces.Box(-1.0, 1.0, (4,), np.float32))  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("inputs", ["features", "oracle-state"])
def test_sync_and_async_evaluations_give_the_same_episodes_and_encode_once_per_step_here(inputs):
    a = agent(oracle=inputs == "oracle-state")
    batches: list[torch.Tensor] = []
    if a.encoder is not None:  # runs in this process only: the workers have no model to call it
        a.encoder.register_forward_hook(lambda module, args, out: batches.append(args[0].clone()))
    results, frames = {}, {}
    for mode in ("sync", "async"):
        batches.clear()
        # 3 episodes, 2 envs: a full batch, then one whose second env's episode is discarded.
        results[mode] = evaluate_agent(a, episodes=3, num_envs=2, horizon=12, vectorization=mode)
        frames[mode] = list(batches)
    assert results["sync"].per_episode == results["async"].per_episode
    assert [r["seed"] for r in results["async"].per_episode] == [10_000, 10_001, 10_002]
    assert len({r["return"] for r in results["sync"].per_episode}) == 3  # the seeds gave different episodes
    if a.encoder is not None:
        # One batched forward per reset and step (2 batches x (1 + 12)), each of both envs' frames, identical.
        assert len(frames["async"]) == len(frames["sync"]) == 2 * 13
        assert all(batch.shape[0] == 2 for batch in frames["async"])
        for x, y in zip(frames["sync"], frames["async"], strict=True):
            assert torch.equal(x, y)


@pytest.mark.slow
def test_run_bc_threads_the_option_through_to_its_evaluations(tmp_path):
    from spark_gym.demos.collect import collect_demos

    demos = collect_demos(ENV, episodes=2, out=tmp_path / "demos", noise=0.1, image_size=32, workers=1, pixels=True)
    protocol = preset("cortexbench-metaworld").replace(demos=2, image_size=32, centre_crop=None, epochs=1,
                                                       eval_every=1, eval_episodes=2, seeds=(1,), horizon=12,
                                                       hidden=(32, 32), batch_size=64)  # fmt: skip
    curves = {}
    for mode in ("sync", "async"):
        result = run_bc(demos, protocol, encoder="vit-micro-random", out_dir=tmp_path / mode, cache_dir=tmp_path,
                        num_envs=2, vectorization=mode, progress=False)  # fmt: skip
        curves[mode] = result.seeds[0].curve
    assert curves["sync"] == curves["async"] and len(curves["sync"]) == 1


def test_invalid_input(tmp_path):
    a = agent(oracle=True)
    message = r"vectorization='parallel' is not a vectorization mode; use one of 'auto', 'sync', 'async'"
    with pytest.raises(ValueError, match=f"evaluate_agent: {message}"):
        evaluate_agent(a, episodes=1, vectorization="parallel")
    with pytest.raises(ValueError, match=f"run_bc: {message}"):  # before anything runs: there are no demos
        run_bc(tmp_path / "no-demos.hdf5", preset("cortexbench-metaworld"), vectorization="parallel")
    with pytest.raises(ValueError, match=r"BCAgent.make_envs: vectorization='Async' is not a vectorization mode"):
        a.make_envs(2, vectorization="Async")
