"""The demo file format: lossless round trips, atomic writes, clear refusals of bad files (no simulator)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from spark_gym.demos.storage import FORMAT_NAME, FORMAT_VERSION, DemoFile, DemoMeta, Episode, load_demos, read_meta
from spark_gym.demos.writer import DemoWriter, check_writable_target, update_demos, write_demos

h5py = pytest.importorskip("h5py")


def make_episode(seed: int, T: int = 7, *, success: bool | None = True, proprio: int = 4, pixels: bool = True):
    rng = np.random.default_rng(seed)
    episode = Episode(
        seed=seed,
        actions=rng.uniform(-1, 1, (T, 4)).astype(np.float32),
        rewards=rng.normal(size=T),
        states=rng.normal(size=(T + 1, 39)),
        proprio=rng.normal(size=(T + 1, proprio)).astype(np.float32),
        successes=None if success is None else np.r_[np.zeros(T - 1, bool), success],
        sim_states=rng.normal(size=(T + 1, 50)),
        model_state=rng.normal(size=30),
        terminated=False,
        truncated=True,
        score=None if success is not None else 0.25,
    )
    if pixels:
        episode.pixels[("top_cap2", 16)] = rng.integers(0, 256, (T + 1, 16, 16, 3), dtype=np.uint8)
        episode.pixels[("corner", 8)] = rng.integers(0, 256, (T + 1, 8, 8, 3), dtype=np.uint8)
    return episode


def make_meta(**changes) -> DemoMeta:
    meta = DemoMeta(
        env_id="SparkGym/Metaworld-assembly-v0",
        env_kwargs={"image_size": 16, "camera": "top_cap2", "render_quality": "fast"},
        suite="Meta-World",
        expert="MetaworldExpert",
        noise=0.1,
        seed=3,
        episodes_requested=2,
        episodes_tried=5,
        has_success=True,
        versions={"mujoco": "3.3.0"},
        created="2026-01-01T00:00:00+00:00",
    )
    for key, value in changes.items():
        setattr(meta, key, value)
    return meta


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_round_trip_is_identical(tmp_path, assert_same_episode):
    episodes = [make_episode(0), make_episode(1, T=3, proprio=0, pixels=False)]
    path = write_demos(tmp_path / "d.hdf5", make_meta(), episodes)
    back = load_demos(path)
    assert len(back) == 2
    for a, b in zip(episodes, back, strict=True):
        assert_same_episode(a, b)
    assert back[1].proprio.shape == (4, 0) and back[0].success is True
    assert read_meta(path) == make_meta()
    with DemoFile(path) as demos:
        assert demos.views == [] and demos.has_sim_states  # episode 1 has no pixels
        only = demos.episode(0, pixels=("corner", 8))
        assert list(only.pixels) == [("corner", 8)]
        assert demos.episode(0, pixels=False).pixels == {}
        with pytest.raises(ValueError, match=r"no pixels for camera='top_cap2' size=99.*spark-gym demos render"):
            demos.episode(0, pixels=("top_cap2", 99))
        with pytest.raises(IndexError, match="holds 2 episodes"):
            demos.episode(2)
        raw = h5py.File(path, "r")
        assert raw.attrs["format"] == FORMAT_NAME and raw.attrs["format_version"] == FORMAT_VERSION
        assert json.loads(raw.attrs["env_kwargs"])["camera"] == "top_cap2"
        raw.close()


def test_episodes_without_success_keep_their_score(tmp_path):
    episode = make_episode(4, success=None)
    (back,) = load_demos(write_demos(tmp_path / "dmc.hdf5", make_meta(has_success=False), [episode]))
    assert back.successes is None and back.success is None and back.score == 0.25


def test_truncated_file_is_refused_and_the_folder_is_unharmed(tmp_path):
    good = write_demos(tmp_path / "good.hdf5", make_meta(), [make_episode(0)])
    (tmp_path / "notes.txt").write_text("keep me")
    data = good.read_bytes()
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(data[: len(data) // 2])
    before = digest(tmp_path)
    with pytest.raises(ValueError, match="truncated or corrupt"):
        DemoFile(cut)
    with pytest.raises(ValueError, match="truncated or corrupt"):
        load_demos(cut)
    assert digest(tmp_path) == before
    assert len(load_demos(good)) == 1


def test_a_flipped_byte_anywhere_in_the_data_is_refused_never_loaded(tmp_path):
    """HDF5's per-chunk fletcher32 checksums: 40 random single-byte flips past the superblock, each either refused
    with an error naming the file or (a flip in unused padding) leaving every array equal to the original."""
    episodes = [make_episode(0, T=40), make_episode(1, T=40)]
    good = write_demos(tmp_path / "good.hdf5", make_meta(), episodes)
    data = good.read_bytes()
    rng = np.random.default_rng(0)
    refused = 0
    for _ in range(40):
        harmed = bytearray(data)
        harmed[int(rng.integers(len(data) // 20, len(data)))] ^= 0xFF
        bad = tmp_path / "bad.hdf5"
        bad.write_bytes(bytes(harmed))
        try:
            loaded = load_demos(bad)
        except ValueError as exc:
            assert str(bad) in str(exc)
            refused += 1
            continue
        for a, b in zip(loaded, episodes, strict=True):
            for name in ("actions", "rewards", "states", "proprio", "sim_states", "model_state"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            for view in b.pixels:
                np.testing.assert_array_equal(a.pixels[view], b.pixels[view])
    assert refused >= 30  # almost every byte of the file is data or its index


def test_a_view_added_to_a_file_from_before_the_digests_keeps_every_view_readable(tmp_path):
    from spark_gym.demos.writer import write_pixels

    path = write_demos(tmp_path / "old.hdf5", make_meta(), [make_episode(0), make_episode(1)])
    with update_demos(path) as file:  # as written before views and digests were recorded
        for group in file["episodes"].values():
            del group.attrs["views"], group.attrs["sha256"]
    size = 8
    with update_demos(path) as file:
        for group in file["episodes"].values():
            write_pixels(group, ("other", size), np.zeros((8, size, size, 3), np.uint8))
    for episode in load_demos(path):
        assert len(episode.pixels) == 3 and ("other", size) in episode.pixels  # two from make_episode, one added


def test_foreign_and_newer_files_are_refused(tmp_path):
    foreign = tmp_path / "foreign.hdf5"
    with h5py.File(foreign, "w") as file:
        file["x"] = np.arange(3)
    with pytest.raises(ValueError, match=r"not a spark-gym demo file.*'format' attribute"):
        DemoFile(foreign)
    text = tmp_path / "text.hdf5"
    text.write_text("hello")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        DemoFile(text)
    newer = write_demos(tmp_path / "newer.hdf5", make_meta(format_version=FORMAT_VERSION + 1), [make_episode(0)])
    with pytest.raises(ValueError, match="newer than this spark-gym reads"):
        DemoFile(newer)
    with pytest.raises(FileNotFoundError, match="no such file"):
        DemoFile(tmp_path / "missing.hdf5")


@pytest.mark.parametrize("attribute", ["env_id", "env_kwargs", "versions"])
def test_a_file_missing_a_root_attribute_names_it(tmp_path, attribute):
    path = write_demos(tmp_path / "demos.hdf5", make_meta(), [make_episode(0)])
    with h5py.File(path, "a") as file:
        del file.attrs[attribute]
    with pytest.raises(
        ValueError, match=rf"damaged spark-gym demo file: its root attribute\(s\) \['{attribute}'\] are"
    ):
        DemoFile(path)


def test_a_failed_write_leaves_the_folder_as_it_was(tmp_path):
    target = write_demos(tmp_path / "demos.hdf5", make_meta(), [make_episode(0)])
    (tmp_path / "other.txt").write_text("other")
    before = digest(tmp_path)
    with pytest.raises(RuntimeError, match="interrupted"), DemoWriter(target, overwrite=True) as writer:
        writer.add(make_episode(1))
        raise RuntimeError("interrupted")
    assert digest(tmp_path) == before  # no temp file left, the old file untouched
    with pytest.raises(ValueError, match="episode rewards has shape"), DemoWriter(tmp_path / "new.hdf5") as writer:
        bad = make_episode(2)
        bad.rewards = bad.rewards[:-1]
        writer.add(bad)
    assert digest(tmp_path) == before
    with pytest.raises(KeyError), update_demos(target) as file:
        del file["episodes/missing"]
    assert digest(tmp_path) == before


def test_existing_files_are_replaced_only_when_asked_and_never_foreign_ones(tmp_path):
    target = write_demos(tmp_path / "demos.hdf5", make_meta(), [make_episode(0)])
    with pytest.raises(ValueError, match="exists; pass overwrite=True"):
        write_demos(target, make_meta(), [make_episode(1)])
    write_demos(target, make_meta(), [make_episode(1)], overwrite=True)
    assert load_demos(target)[0].seed == 1
    foreign = tmp_path / "foreign.hdf5"
    foreign.write_text("not demos")
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        write_demos(foreign, make_meta(), [make_episode(1)], overwrite=True)
    assert foreign.read_text() == "not demos"


def test_unwritable_output_is_refused(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(ValueError, match=r"out=.*is not writable"):
        check_writable_target(blocker / "sub" / "demos.hdf5")
