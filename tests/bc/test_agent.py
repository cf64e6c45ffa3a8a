"""``BCAgent``: its action-chunk queue, one-directory save / load (preset, encoder directory, copied encoder,
oracle), a saved agent replaying its training run's final evaluation exactly, and its errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium import spaces

from spark_gym.bc import BCAgent, evaluate_agent, preset, run_bc
from spark_gym.bc.policy import BCPolicy
from spark_gym.encoders import load_encoder

ENV = "SparkGym/Metaworld-reach-v0"
KWARGS = {"image_size": 32, "camera": "top_cap2"}
BOX = spaces.Box(-1.0, 1.0, (4,), np.float32)
pytestmark = pytest.mark.sim


def agent(encoder="vit-micro-random", chunk=1, **overrides) -> BCAgent:
    torch.manual_seed(0)
    enc = load_encoder(encoder) if isinstance(encoder, str) else encoder
    input_dim = 39 if enc is None else 3 * enc.embed_dim + 4
    policy = BCPolicy(input_dim, 4 * chunk, (16,), last_layer_scale=1.0)
    policy.train()
    policy(torch.randn(32, input_dim))  # running statistics that differ from the initial ones
    pipeline = preset("cortexbench-metaworld").pipeline_options()
    return BCAgent.create(policy, env_id=ENV, env_kwargs=KWARGS, encoder=enc, pipeline=pipeline, chunk=chunk,
                          action_space=BOX, **overrides)  # fmt: skip


def test_the_queue_hands_out_a_chunk_in_order_and_calls_the_policy_once_per_chunk():
    a = agent(chunk=3)
    calls = []
    a.policy.register_forward_hook(lambda module, args, out: calls.append(out.clone()))
    obs = np.random.default_rng(0).normal(size=(2, a.policy.input_dim)).astype(np.float32)
    actions = [a.select_action(obs) for _ in range(4)]
    assert len(calls) == 2  # steps 0 and 3
    chunk = calls[0].numpy().reshape(2, 3, 4)
    for k in range(3):
        np.testing.assert_array_equal(actions[k], np.clip(chunk[:, k], -1, 1))
    a.reset()
    a.select_action(obs)
    assert len(calls) == 3  # reset empties the queue


@pytest.mark.parametrize("kind", ["preset", "directory", "copied", "oracle"])
def test_save_then_load_acts_exactly_like_the_agent_in_memory(tmp_path, kind):
    encoder = {"preset": "vit-micro-random", "oracle": None}.get(kind)
    if kind == "directory":
        encoder = load_encoder(load_encoder("vit-micro-random").save_pretrained(tmp_path / "enc"))
    if kind == "copied":
        encoder = load_encoder("vit-micro-random")
        with torch.no_grad():
            next(encoder.parameters()).add_(0.5)  # changed in memory: its preset name no longer describes it
    original = agent(encoder)
    saved = original.save(tmp_path / "agent", copy_encoder=True if kind == "copied" else None)
    stored = json.loads((saved / "agent.json").read_text())
    assert (saved / "encoder").is_dir() == (kind == "copied")
    assert stored["inputs"] == ("oracle-state" if kind == "oracle" else "features")
    loaded = BCAgent.load(saved)
    for a in (original, loaded):
        envs = a.make_envs(2)
        try:
            obs, info = envs.reset(seed=[5, 6])
            a.reset()
            trace = []
            for _ in range(6):
                action = a.select_action(obs, info)
                trace.append(action)
                obs, _, _, _, info = envs.step(action)
        finally:
            envs.close()
        a.trace = np.stack(trace)
    np.testing.assert_array_equal(original.trace, loaded.trace)
    assert np.abs(original.trace).max() > 0


def test_a_run_saves_agents_that_replay_its_final_evaluation(tmp_path):
    from spark_gym.demos.collect import collect_demos

    demos = collect_demos(ENV, episodes=2, out=tmp_path / "demos", noise=0.1, image_size=32, workers=1, pixels=True)
    protocol = preset("cortexbench-metaworld").replace(demos=2, image_size=32, centre_crop=None, epochs=1,
                                                       eval_every=1, eval_episodes=2, seeds=(1,), horizon=12,
                                                       hidden=(32, 32), batch_size=64)  # fmt: skip
    result = run_bc(demos, protocol, encoder="vit-micro-random", out_dir=tmp_path / "bc", cache_dir=tmp_path,
                    num_envs=2, progress=False)  # fmt: skip
    assert result.agents == [str((tmp_path / "bc" / "agents" / "seed-1").absolute())]
    replay = evaluate_agent(BCAgent.load(result.agents[0]), episodes=2, num_envs=2, horizon=12)
    final = result.seeds[0].curve[-1]
    assert replay.success_last == final["success_last"] and replay.success_any == final["success_any"]
    loaded = BCAgent.load(result.agents[0])
    assert loaded.config.env_kwargs == {**KWARGS, **{k: v for k, v in loaded.config.env_kwargs.items()
                                                     if k not in KWARGS}}  # fmt: skip
    assert loaded.config.protocol["epochs"] == 1 and loaded.config.pipeline["frame_stack"] == 3


def test_saving_a_copy_keeps_the_encoder_live_and_a_loaded_copy_is_copied_again(tmp_path, monkeypatch):
    encoder = load_encoder("vit-micro-random")
    with torch.no_grad():
        next(encoder.parameters()).add_(0.5)
    first = agent(encoder).save(tmp_path / "a", copy_encoder=True)
    assert encoder.source == "vit-micro-random"  # not the staging folder save_pretrained wrote into
    monkeypatch.chdir(tmp_path)
    (tmp_path / "encoder").mkdir()  # an unrelated folder of that name where the process runs
    second = BCAgent.load(first).save(tmp_path / "b")
    assert json.loads((second / "agent.json").read_text())["encoder"] == "encoder" and (second / "encoder").is_dir()
    np.testing.assert_array_equal(
        next(BCAgent.load(second).encoder.parameters()).detach(), next(encoder.parameters()).detach()
    )


def test_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="is not a BC agent directory"):
        BCAgent.load(tmp_path)
    saved = agent(load_encoder(load_encoder("vit-micro-random").save_pretrained(tmp_path / "enc"))).save(
        tmp_path / "agent"
    )
    other = load_encoder("vit-micro-random")
    with torch.no_grad():
        next(other.parameters()).mul_(2.0)
    other.save_pretrained(tmp_path / "enc")  # the referenced encoder replaced by another model
    with pytest.raises(ValueError, match="is not the one it was trained with"):
        BCAgent.load(saved)
    oracle = agent(None)
    with pytest.raises(ValueError, match=r"reads info\['state'\]"):
        oracle.select_action(np.zeros((1, 39), np.float32))
    with pytest.raises(ValueError, match="needs its encoder"):
        BCAgent(oracle.policy, agent().config)
    assert Path(saved).is_dir()


def test_for_frames_matches_a_registered_env_space():
    import gymnasium as gym

    from spark_gym.wrappers import FeaturePipeline

    ENCODER = "vit-micro-random"
    env = gym.make("SparkGym/Metaworld-reach-v0", image_size=32)
    try:
        online = FeaturePipeline(env.observation_space, ENCODER, frame_stack=3, fusion="flare")
    finally:
        env.close()
    offline = FeaturePipeline.for_frames(ENCODER, 32, proprio_dim=4, frame_stack=3, fusion="flare")
    assert online.observation_space.shape == offline.observation_space.shape == (3 * 64 + 4,)
    assert online.options() == offline.options()


def test_a_damaged_agent_directory_is_named_and_never_loaded(tmp_path):
    saved = agent(None).save(tmp_path / "agent")
    weights, config = saved / "policy.safetensors", saved / "agent.json"
    stored = json.loads(config.read_text())
    assert len(stored["policy_sha256"]) == 64
    good = weights.read_bytes()
    flipped = bytearray(good)
    flipped[-5] ^= 0xFF  # a weight's byte: safetensors itself would load it silently
    weights.write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match=r"policy\.safetensors' does not match the SHA-256.*save the agent again"):
        BCAgent.load(saved)
    weights.write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match=r"policy\.safetensors' does not match the SHA-256"):
        BCAgent.load(saved)
    # An agent saved before digests were recorded: the truncated file is still named, in our error type.
    config.write_text(json.dumps({**stored, "policy_sha256": None}))
    with pytest.raises(ValueError, match=r"policy\.safetensors' is damaged"):
        BCAgent.load(saved)
    config.write_text(config.read_text()[:40])
    with pytest.raises(ValueError, match=r"agent\.json' is damaged"):
        BCAgent.load(saved)
    weights.write_bytes(good)
    config.write_text(json.dumps(stored))
    assert torch.equal(BCAgent.load(saved).policy.net[0].weight, agent(None).policy.net[0].weight)
