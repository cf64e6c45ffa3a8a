"""The sim-foundation corpus: non-paper tasks only, several cameras, experts with noise and random actions,
reproducible clip by clip, resumable, readable by the trainer; bad configurations refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spark_gym.demos.corpus import CorpusConfig, _policy, build_corpus, corpus_tasks
from spark_gym.envs.registration import ENV_TABLE
from spark_gym.trainer.data import FrameArrays

pytestmark = pytest.mark.sim
TASKS = ("SparkGym/Metaworld-reach-v0", "SparkGym/DMC-cartpole-swingup-v0")


def small(out, **overrides) -> CorpusConfig:
    values = dict(out=str(out), tasks=TASKS, image_size=32, episodes_per_task=2, steps=6,
                  metaworld_cameras=("top_cap2", "corner"))  # fmt: skip
    values.update(overrides)
    return CorpusConfig(**values)


def test_corpus_tasks_hold_every_paper_task_out():
    tasks = corpus_tasks(("Meta-World", "DMC"))
    paper = {row.env_id for row in ENV_TABLE if row.paper}
    assert len(tasks) == 45 + 23 and not set(tasks) & paper
    assert corpus_tasks(("Kitchen",)) == []  # Kitchen registers only the paper's five tasks


def test_policies_take_turns():
    cfg = CorpusConfig(noise_levels=(0.1, 0.3), random_every=3)
    assert [_policy(cfg, True, i) for i in range(6)] == [
        ("expert", 0.1), ("expert", 0.3), ("random", 0.0), ("expert", 0.1), ("expert", 0.3), ("random", 0.0)
    ]  # fmt: skip
    assert {_policy(cfg, False, i)[0] for i in range(4)} == {"random"}


def test_a_corpus_is_reproducible_resumable_and_trainer_readable(tmp_path):
    out = build_corpus(small(tmp_path / "a"))
    names = sorted(p.name for p in out.glob("*.npz"))
    assert names == [
        "DMC-cartpole-swingup-v0-cam0-000.npz", "DMC-cartpole-swingup-v0-cam0-001.npz",
        "Metaworld-reach-v0-corner-001.npz", "Metaworld-reach-v0-top_cap2-000.npz",
    ]  # fmt: skip
    manifest = json.loads((out / "corpus.json").read_text())
    assert manifest["clips"] == 4 and manifest["frames"] == 4 * 7 and list(manifest["tasks"]) == list(TASKS)
    assert len(manifest["held_out"]) == 15
    clips = {n: np.load(out / n)["frames"] for n in names}
    assert all(c.shape == (7, 32, 32, 3) and c.dtype == np.uint8 for c in clips.values())
    assert all(c.std() > 0 and not np.array_equal(c[0], c[-1]) for c in clips.values())  # things move
    # A second build elsewhere gives the same frames; a deleted clip is rebuilt identically, the rest are kept.
    again = build_corpus(small(tmp_path / "b"))
    assert all(np.array_equal(np.load(again / n)["frames"], clips[n]) for n in names)
    kept = out / names[0]
    stamp = kept.stat().st_mtime_ns
    (out / names[2]).unlink()
    build_corpus(small(tmp_path / "a"))
    assert np.array_equal(np.load(out / names[2])["frames"], clips[names[2]]) and kept.stat().st_mtime_ns == stamp
    source = FrameArrays(out, fps=30.0)
    assert len(source) == 4 and source.read(0, [0, 6]).shape == (2, 32, 32, 3)


def test_bad_configurations(tmp_path):
    with pytest.raises(ValueError, match=r"\['SparkGym/Metaworld-assembly-v0'\] are not non-paper tasks"):
        build_corpus(small(tmp_path, tasks=("SparkGym/Metaworld-assembly-v0",)))
    with pytest.raises(ValueError, match=r"suites=\['Atari'\]: \['Atari'\] unknown"):
        build_corpus(small(tmp_path, suites=("Atari",)))
    with pytest.raises(ValueError, match=r"image_size=8 must be >= 16"):
        build_corpus(small(tmp_path, image_size=8))
    with pytest.raises(ValueError, match=r"noise_levels=\(\) must be non-empty"):
        build_corpus(small(tmp_path, noise_levels=()))
