"""``collect_demos`` and ``spark-gym demos``: what a file records, success filtering, bad input (real simulators)."""

from __future__ import annotations

import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.cli import main as cli
from spark_gym.demos.collect import collect_demos, default_path
from spark_gym.demos.storage import DemoFile, load_demos

pytestmark = pytest.mark.sim
TASK = "SparkGym/Metaworld-drawer-open-v0"


def test_a_collected_file_records_how_it_was_made(tmp_path, capsys):
    path = collect_demos(TASK, episodes=1, out=tmp_path, seed=7, image_size=24, workers=1, progress=True)
    assert path == tmp_path / "Metaworld-drawer-open-v0.hdf5"
    shown = capsys.readouterr()
    assert shown.out == "" and f"demos {TASK}" in shown.err and "1/1" in shown.err and "tried" in shown.err
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp file left behind
    with DemoFile(path) as demos:
        meta = demos.meta
        (episode,) = [demos.episode(0)]
        assert demos.views == [] and demos.has_sim_states  # states only by default
    assert meta.env_id == TASK and meta.expert == "MetaworldExpert" and meta.suite == "Meta-World"
    assert meta.env_kwargs == {"image_size": 24, "camera": "top_cap2", "render_quality": "fast"}
    assert meta.episodes_requested == 1 and meta.episodes_tried >= 1 and meta.has_success
    assert {"spark-gym", "mujoco", "metaworld", "h5py"} <= set(meta.versions)
    assert episode.seed >= 7 and episode.success and episode.length == 500
    assert episode.actions.dtype == np.float32 and episode.actions.shape == (500, 4)
    assert episode.states.shape == (501, 39) and episode.proprio.shape == (501, 4)
    assert episode.sim_states.shape[0] == 501 and episode.successes.shape == (500,)


@pytest.mark.slow
def test_a_hopeless_expert_stops_with_a_clear_error(tmp_path):
    # Noise of 10 action units turns the script into a random policy.
    with pytest.raises(RuntimeError, match=r"succeeded in 0 of 2 episodes \(0%\).*nothing was written"):
        collect_demos("SparkGym/Metaworld-assembly-v0", episodes=1, noise=10.0, max_attempts=2, out=tmp_path, workers=1)
    assert list(tmp_path.iterdir()) == []


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match=r"env='SparkGym/Metaworld-asembly-v0' is not a registered.*Did you mean"):
        collect_demos("SparkGym/Metaworld-asembly-v0", out=tmp_path)
    with pytest.raises(ValueError, match="missing its namespace: env='SparkGym/Metaworld-assembly-v0'"):
        collect_demos("Metaworld-assembly-v0", out=tmp_path)
    for episodes in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match=f"episodes={episodes!r} must be a positive int"):
            collect_demos(TASK, episodes=episodes, out=tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ValueError, match=r"out=.* is not writable"):
        collect_demos(TASK, episodes=1, out=blocker / "demos")
    with pytest.raises(ValueError, match=r"camera='top_cap' is not a Meta-World camera.*Did you mean 'top_cap2'"):
        collect_demos(TASK, episodes=1, out=tmp_path, camera="top_cap", workers=1)
    with pytest.raises(ValueError, match="workers=0 must be a positive int"):
        collect_demos(TASK, episodes=1, out=tmp_path, workers=0)
    with pytest.raises(ValueError, match="max_attempts=1 must be >= episodes=2"):
        collect_demos(TASK, episodes=2, out=tmp_path, max_attempts=1)
    existing = default_path(tmp_path, TASK)
    existing.write_text("someone else's file")
    with pytest.raises(ValueError, match="exists; pass overwrite=True"):
        collect_demos(TASK, episodes=1, out=tmp_path)
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        collect_demos(TASK, episodes=1, out=tmp_path, overwrite=True)  # never replaces a foreign file
    assert existing.read_text() == "someone else's file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["Metaworld-drawer-open-v0.hdf5", "file"]


def test_cli_reports_bad_input_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit, match=r"spark-gym demos: error: env='SparkGym/Metaworld-asembly-v0'.*Did you mean"):
        cli(["demos", "collect", "--env", "SparkGym/Metaworld-asembly-v0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="episodes=0 must be a positive int"):
        cli(["demos", "collect", "--env", TASK, "--episodes", "0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="no such file or folder"):
        cli(["demos", "render", "--demos", str(tmp_path / "missing.hdf5")])
    with pytest.raises(SystemExit, match=r"a folder without \.hdf5 demo files"):
        cli(["demos", "info", "--demos", str(tmp_path)])


@pytest.mark.slow
def test_cli_collect_render_info_and_worker_count_independence(tmp_path, capsys):
    out = tmp_path / "demos"
    cli(["demos", "collect", "--env", TASK, "--episodes", "2", "--out", str(out), "--image-size", "24"])
    path = out / "Metaworld-drawer-open-v0.hdf5"
    single = collect_demos(TASK, episodes=2, out=tmp_path / "one.hdf5", image_size=24, workers=1)
    for a, b in zip(load_demos(path), load_demos(single), strict=True):  # two spawned workers vs this process
        assert a.seed == b.seed
        np.testing.assert_array_equal(a.sim_states, b.sim_states)
        np.testing.assert_array_equal(a.actions, b.actions)
    cli(["demos", "render", "--demos", str(out), "--camera", "corner", "--size", "16"])
    with DemoFile(path) as demos:
        assert demos.views == [("corner", 16)]
        assert demos.episode(0).pixels[("corner", 16)].shape == (501, 16, 16, 3)
    capsys.readouterr()
    cli(["demos", "info", "--demos", str(out)])
    assert "Metaworld-drawer-open-v0" in capsys.readouterr().out
