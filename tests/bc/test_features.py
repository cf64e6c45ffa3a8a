"""BC on token features (a conv neck) and on several cameras fused: the cache keyed by kind and camera, float16
storage, offline rows equal to the online observations of a replay, and tiny end-to-end runs."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from spark_gym.bc import BCAgent, BCProtocol, run_bc
from spark_gym.bc.dataset import cache_key, cached_features
from spark_gym.encoders import load_encoder

from .conftest import ENV, tiny_protocol

CAMERAS = ("corner", "top_cap2")
pytestmark = pytest.mark.sim


def tiny(**overrides) -> BCProtocol:
    return tiny_protocol(**{"eval_every": 2, **overrides})


def test_cls_keys_are_the_keys_before_feature_kinds():
    record = {"encoder": "e", "demos": "d/2", "camera": "top_cap2", "size": 32, "dtype": "float32"}
    before = hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:32]
    assert cache_key("e", "d/2", "top_cap2", 32, "float32") == before
    assert len({before, cache_key("e", "d/2", "top_cap2", 32, "float32", "tokens:2x2"),
                cache_key("e", "d/2", "top_cap2", 32, "float32", "mean"),
                cache_key("e", "d/2", "top_cap2", 32, "float32", "mean", "float16")}) == 4  # fmt: skip


def test_token_cache_in_float16_is_half_the_size_and_rounds(demos, tmp_path):
    from spark_gym.demos.storage import load_demos, read_meta

    meta = read_meta(demos)
    view = (meta.env_kwargs["camera"], 32)
    episodes = load_demos(demos, pixels=[view])
    encoder = load_encoder("vit-micro-random")
    kwargs = dict(env_id=ENV, env_kwargs=meta.env_kwargs, camera=view[0], image_size=32, features="tokens:2x2")
    full = cached_features(demos, episodes, encoder, cache_dir=tmp_path / "a", **kwargs)
    half = cached_features(demos, episodes, encoder, cache_dir=tmp_path / "b", storage="float16", **kwargs)
    assert full.features[0].shape == (episodes[0].length + 1, 64 * 4)
    assert half.features[0].dtype == np.float32
    np.testing.assert_array_equal(half.features[0], full.features[0].astype(np.float16).astype(np.float32))
    assert 0.4 < half.size_bytes / full.size_bytes < 0.6
    again = cached_features(demos, episodes, encoder, cache_dir=tmp_path / "b", storage="float16", **kwargs)
    assert again.from_cache and again.frames_encoded == 0
    np.testing.assert_array_equal(again.features[1], half.features[1])
    with pytest.raises(ValueError, match=r"storage='int8' is unknown; use 'float32' or 'float16'"):
        cached_features(demos, episodes, encoder, cache_dir=tmp_path, storage="int8", **kwargs)


def replay(envs, episode, steps: int) -> np.ndarray:
    obs, _ = envs.reset(seed=episode.seed)
    online = [obs[0]]
    for action in episode.actions[: steps - 1]:
        online.append(envs.step(action[None])[0][0])
    return np.stack(online)


@pytest.mark.parametrize(
    "overrides",
    [dict(features="tokens:2x2"), dict(features="cls+mean", fusion="concat"),
     dict(cameras=CAMERAS, camera_mode="fuse"), dict(cameras=CAMERAS, camera_mode="fuse", features="tokens:2x2",
                                                     camera_fusion="mean")],
    ids=["tokens", "cls+mean", "two-cameras", "two-cameras-tokens-mean"],
)  # fmt: skip
def test_offline_rows_equal_the_online_observations_of_a_replay(demos, tmp_path, overrides):
    import gymnasium as gym

    from spark_gym.bc.run import load_training_data
    from spark_gym.demos.storage import load_demos
    from spark_gym.wrappers import SparkVectorObservationWrapper

    protocol = tiny(**overrides)
    encoder = load_encoder("vit-micro-random")
    x, _, env_kwargs, info = load_training_data(demos, protocol, encoder=encoder, env_id=ENV, cache_dir=tmp_path)
    if protocol.fused_cameras:
        assert env_kwargs["cameras"] == list(CAMERAS) and "camera" not in env_kwargs and len(info["cache"]) == 2
    episode = load_demos(demos)[1]
    offline = x[len(x) // 2 :][:12]
    envs = SparkVectorObservationWrapper(gym.make_vec(ENV, num_envs=1, vectorization_mode="sync", **env_kwargs),
                                         encoder=encoder, **protocol.pipeline_options())  # fmt: skip
    try:
        online = replay(envs, episode, len(offline))
        assert envs.pipeline.feature_layout.to_dict() == info["layout"]
    finally:
        envs.close()
    np.testing.assert_allclose(online, offline, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "overrides",
    [dict(features="tokens:2x2", neck_flat_size=32), dict(features="tokens:2x2", neck="attention"),
     dict(cameras=CAMERAS, camera_mode="fuse")],
    ids=["tokens-conv", "tokens-attention", "two-cameras"],
)  # fmt: skip
def test_tiny_bc_runs_end_to_end(demos, tmp_path, overrides):
    protocol = tiny(**overrides)
    result = run_bc(demos, protocol, encoder="vit-micro-random", out_dir=tmp_path / "bc", cache_dir=tmp_path,
                    num_envs=2, progress=False)  # fmt: skip
    assert result.train_samples == 2 * 500 and 0 <= result.best_mean <= 1
    agent = BCAgent.load(result.agents[0])
    neck = protocol.resolved_neck
    assert (agent.policy.neck is None) == (neck == "none")
    if neck == "conv":
        assert agent.policy.neck.output_dim == 3 * 32 + 4  # 3 frames x (8 channels x 2 x 2) + proprio
    layout = result.features["layout"]
    assert layout["views"] == 3 * (2 if protocol.fused_cameras else 1) and layout["proprio_dim"] == 4
    envs = agent.make_envs(num_envs=1)
    try:
        obs, info = envs.reset(seed=3)
        assert agent.select_action(obs, info).shape == (1, 4)
    finally:
        envs.close()


def test_bad_protocol_options():
    with pytest.raises(ValueError, match=r"features='cls2' is unknown"):
        tiny(features="cls2")
    with pytest.raises(ValueError, match=r"neck='conv' reads a token grid, but the features are 'cls'"):
        tiny(neck="conv")
    with pytest.raises(ValueError, match=r"camera_mode='stack' is unknown; use 'average'"):
        tiny(camera_mode="stack")
    with pytest.raises(ValueError, match=r"camera_fusion='max' is unknown"):
        tiny(camera_fusion="max")
    with pytest.raises(ValueError, match=r"cache_storage='bf16' is unknown"):
        tiny(cache_storage="bf16")
    assert tiny(cameras=CAMERAS).fused_cameras is None  # averaging is a study's, one camera per run
    with pytest.raises(ValueError, match=r"camera_mode='fuse' fuses several cameras, but cameras=\('corner',\)"):
        tiny(cameras=("corner",), camera_mode="fuse")
