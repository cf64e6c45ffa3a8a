"""Minari interop: demo file -> Minari dataset (image observations) -> demo file loses nothing."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.demos.collect import record_episode
from spark_gym.demos.minari_io import default_dataset_id, export_minari, import_minari
from spark_gym.demos.render import render_demos
from spark_gym.demos.storage import DemoMeta, library_versions, load_demos, read_meta
from spark_gym.demos.writer import write_demos

minari = pytest.importorskip("minari")
pytestmark = pytest.mark.sim


def episodes(env_id: str, seeds: tuple[int, ...], steps: int = 5, **kwargs) -> list:
    env = gym.make(env_id, **kwargs)
    try:
        out = []
        for seed in seeds:
            rng = np.random.default_rng(seed)
            space = env.action_space
            actions = rng.uniform(space.low, space.high, (steps, *space.shape)).astype(np.float32)
            out.append(record_episode(env, seed, lambda t, a=actions: a[t] if t < len(a) else None, pixels=True))
        return out
    finally:
        env.close()


def meta_for(env_id: str, size: int, camera: str, suite: str) -> DemoMeta:
    kwargs = {"image_size": size, "camera": camera, "render_quality": "fast"}
    return DemoMeta(env_id, kwargs, suite, "random", noise=0.5, seed=4, episodes_requested=2, episodes_tried=3,
                    has_success=suite != "DeepMind Control", versions=library_versions())  # fmt: skip


def test_export_then_import_is_lossless(assert_same_episode, tmp_path):
    env_id = "SparkGym/Metaworld-reach-v0"
    recorded = episodes(env_id, (1, 2), image_size=32)
    path = write_demos(tmp_path / "d.hdf5", meta_for(env_id, 32, "top_cap2", "Meta-World"), recorded)
    folder = export_minari(path, root=tmp_path / "minari")
    dataset_id = default_dataset_id(env_id)
    assert dataset_id == "spark-gym/metaworld-reach/expert-v0" and folder == tmp_path / "minari" / dataset_id
    # Minari's own reader sees a standard dataset with image observations.
    dataset = minari.MinariDataset(folder / "data")
    assert dataset.total_episodes == 2 and dataset.env_spec.id == env_id
    assert dataset.env_spec.kwargs["image_size"] == 32 and dataset.observation_space["pixels"].shape == (32, 32, 3)
    first = dataset[0]
    np.testing.assert_array_equal(first.observations["pixels"], load_demos(path)[0].pixels[("top_cap2", 32)])
    assert first.infos["success"].shape == (6,) and first.infos["sim_state"].shape[0] == 6
    back = import_minari(dataset_id, tmp_path / "back.hdf5", root=tmp_path / "minari")
    assert read_meta(path) == read_meta(back)
    for a, b in zip(load_demos(path), load_demos(back), strict=True):
        assert_same_episode(a, b)
    with pytest.raises(ValueError, match="already exists"):
        export_minari(path, root=tmp_path / "minari")
    with pytest.raises(ValueError, match=r"neither a folder nor a local Minari dataset id.*local ids: spark-gym/"):
        import_minari("spark-gym/nope/expert-v0", tmp_path / "x.hdf5", root=tmp_path / "minari")


def test_export_renders_frames_it_does_not_store_dmc(tmp_path):
    env_id = "SparkGym/DMC-cartpole-balance-v0"
    live = episodes(env_id, (3,), image_size=32)
    stripped = [live[0].__class__(**{**live[0].__dict__, "pixels": {}})]
    path = write_demos(tmp_path / "d.hdf5", meta_for(env_id, 32, "fixed", "DeepMind Control"), stripped)
    folder = export_minari(path, "spark-gym/cartpole/test-v0", root=tmp_path / "m")
    back = load_demos(import_minari(folder, tmp_path / "back.hdf5"))
    np.testing.assert_array_equal(back[0].pixels[("fixed", 32)], live[0].pixels[("fixed", 32)])
    assert back[0].successes is None and back[0].proprio.shape == (6, 0)


def test_a_foreign_dataset_imports_without_states_and_cannot_be_re_rendered(tmp_path, monkeypatch):
    from minari.data_collector import EpisodeBuffer

    space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    rng = np.random.default_rng(0)
    buffer = EpisodeBuffer(
        id=0,
        seed=11,
        observations=rng.uniform(-1, 1, (5, 3)).astype(np.float32),
        actions=rng.uniform(-1, 1, (4, 3)).astype(np.float32),
        rewards=np.arange(4.0),
        terminations=np.array([False, False, False, True]),
        truncations=np.zeros(4, bool),
        infos={},
    )
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "m"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Minari asks for the metadata a toy leaves out
        minari.create_dataset_from_buffers(
            "other/toy-v0", [buffer], observation_space=space, action_space=space, algorithm_name="someone"
        )
    path = import_minari("other/toy-v0", tmp_path / "toy.hdf5")
    (episode,) = load_demos(path)
    meta = read_meta(path)
    assert meta.source == "minari:other/toy-v0" and meta.expert == "someone" and not meta.has_success
    assert episode.seed == 11 and episode.terminated and episode.sim_states is None
    np.testing.assert_array_equal(episode.states, buffer.observations.astype(np.float64))
    np.testing.assert_array_equal(episode.rewards, buffer.rewards)
    with pytest.raises(ValueError, match="stores no simulator states"):
        render_demos(path, workers=1)
