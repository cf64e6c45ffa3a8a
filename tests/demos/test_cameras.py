"""Demos of several cameras: recorded, collected, re-rendered, read back as camera -> frames, and exported to
Minari, each camera's frames equal to a live multi-camera env's, bit for bit (real simulators)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.cli import main as cli
from spark_gym.demos.collect import collect_demos, record_episode
from spark_gym.demos.render import make_render_env, render_demos, render_episode, render_episode_cameras
from spark_gym.demos.storage import DemoFile, DemoMeta, load_demos, read_meta
from spark_gym.demos.writer import write_demos

pytestmark = pytest.mark.sim

ENV = "SparkGym/Metaworld-drawer-open-v0"
CAMERAS = ["corner", "top_cap2"]  # corner is flipped; out of sorted order
STEPS = 4


def live_episode(seed: int, size: int, **kwargs):
    """A short random episode of a live env, frames kept (``kwargs``: ``camera=`` or ``cameras=``)."""
    env = gym.make(ENV, image_size=size, **kwargs)
    try:
        rng = np.random.default_rng(seed)
        space = env.action_space
        actions = rng.uniform(space.low, space.high, (STEPS, *space.shape)).astype(np.float32)
        return record_episode(env, seed, lambda t: actions[t] if t < STEPS else None, pixels=True)
    finally:
        env.close()


def multi_meta(size: int) -> DemoMeta:
    kwargs = {"image_size": size, "cameras": CAMERAS, "render_quality": "fast"}
    return DemoMeta(env_id=ENV, env_kwargs=kwargs, suite="Meta-World", expert="random")


def test_a_multi_camera_episode_keeps_a_view_per_camera_and_re_renders_to_it(tmp_path):
    live = live_episode(2, 24, cameras=CAMERAS)
    assert sorted(live.pixels) == [("corner", 24), ("top_cap2", 24)]
    for camera in CAMERAS:  # each view is what a single-camera env shows
        alone = live_episode(2, 24, camera=camera)
        np.testing.assert_array_equal(live.pixels[(camera, 24)], alone.pixels[(camera, 24)])
    frames = live.camera_frames(CAMERAS, 24)
    assert list(frames) == CAMERAS and frames["corner"].shape == (STEPS + 1, 24, 24, 3)
    env = make_render_env(ENV, multi_meta(24).env_kwargs)
    try:
        again = render_episode_cameras(env, live, CAMERAS)
        assert list(again) == CAMERAS
        for camera in CAMERAS:
            np.testing.assert_array_equal(again[camera], live.pixels[(camera, 24)])
            np.testing.assert_array_equal(render_episode(env, live, camera, 24), live.pixels[(camera, 24)])
    finally:
        env.close()
    with pytest.raises(ValueError, match=r"no 16 px frames of camera\(s\) \['corner', 'top_cap2'\].*--size 16"):
        live.camera_frames(CAMERAS, 16)


def test_render_demos_renders_every_camera_of_the_file_and_a_set_asked_for(tmp_path, capsys):
    live, small = live_episode(3, 24, cameras=CAMERAS), live_episode(3, 16, cameras=CAMERAS)
    stripped = live.__class__(**{**live.__dict__, "pixels": {}})
    path = write_demos(tmp_path / "d.hdf5", multi_meta(24), [stripped, stripped])
    assert read_meta(path).cameras == tuple(CAMERAS)
    render_demos(path, workers=1, progress=True)  # the file's cameras, at its size
    assert "render corner top_cap2 24px" in capsys.readouterr().err
    render_demos(path, cameras=["top_cap2", "corner"], size=16, workers=1)
    with DemoFile(path) as demos:
        assert demos.views == [("corner", 16), ("corner", 24), ("top_cap2", 16), ("top_cap2", 24)]
        for i in range(len(demos)):
            frames = demos.camera_frames(i)  # the file's cameras at its size, in its order
            assert list(frames) == CAMERAS
            for camera in CAMERAS:
                np.testing.assert_array_equal(frames[camera], live.pixels[(camera, 24)])
            frames = demos.camera_frames(i, ["top_cap2", "corner"], 16)
            assert list(frames) == ["top_cap2", "corner"]
            for camera in CAMERAS:
                np.testing.assert_array_equal(frames[camera], small.pixels[(camera, 16)])
        with pytest.raises(ValueError, match=r"has no pixels for camera='corner2' size=16.*--camera corner2"):
            demos.camera_frames(0, ["corner2"], 16)


def test_render_demos_refuses_bad_cameras(tmp_path):
    stored = live_episode(0, 16, camera="top_cap2")
    meta = DemoMeta(env_id=ENV, env_kwargs={"image_size": 16, "camera": "top_cap2"}, suite="", expert="x")
    path = write_demos(tmp_path / "d.hdf5", meta, [stored])
    with pytest.raises(ValueError, match=r"render_demos: camera='corner' and cameras=\['top_cap2'\] were both given"):
        render_demos(path, camera="corner", cameras=["top_cap2"], workers=1)
    with pytest.raises(TypeError, match=r"cameras='corner' must be a list of camera names, e\.g\. cameras=\['corner"):
        render_demos(path, cameras="corner", workers=1)
    with pytest.raises(ValueError, match=r"cameras\[1\]='cornr' is not a Meta-World camera.*Did you mean 'corner'"):
        render_demos(path, cameras=["top_cap2", "cornr"], workers=1)
    with pytest.raises(ValueError, match=r"names 'corner' twice or more"):
        render_demos(path, cameras=["corner", "corner"], workers=1)
    with pytest.raises(ValueError, match=r"cameras=\[\] is empty"):
        render_demos(path, cameras=[], workers=1)
    with DemoFile(path) as demos:
        assert demos.views == [("top_cap2", 16)]  # nothing was written
        assert list(demos.camera_frames(0)) == ["top_cap2"]  # a single-camera file reads the same way


@pytest.mark.slow
def test_collect_with_cameras_records_them_and_stores_a_view_each(tmp_path, capsys):
    path = collect_demos(ENV, episodes=1, out=tmp_path, seed=7, image_size=16, cameras=CAMERAS, pixels=True,
                         workers=1)  # fmt: skip
    meta = read_meta(path)
    assert meta.env_kwargs == {"image_size": 16, "cameras": CAMERAS, "render_quality": "fast"}
    assert meta.cameras == tuple(CAMERAS)
    with DemoFile(path) as demos:
        assert demos.views == [("corner", 16), ("top_cap2", 16)]
        live = demos.camera_frames(0)
    render_demos(path, out=tmp_path / "again.hdf5", workers=1)  # the stored frames re-rendered from the states
    (again,) = load_demos(tmp_path / "again.hdf5")
    for camera in CAMERAS:
        assert live[camera].shape == (501, 16, 16, 3)
        np.testing.assert_array_equal(again.pixels[(camera, 16)], live[camera])
    cli(["demos", "render", "--demos", str(path), "--cameras", "top_cap2", "corner2", "--size", "8"])
    with DemoFile(path) as demos:
        assert ("corner2", 8) in demos.views and ("top_cap2", 8) in demos.views
    with pytest.raises(ValueError, match=r"collect_demos: camera='corner' and cameras=\['top_cap2'\] were both given"):
        collect_demos(ENV, episodes=1, out=tmp_path / "x", camera="corner", cameras=["top_cap2"], workers=1)
    with pytest.raises(TypeError, match=r"collect_demos: cameras='corner' must be a list"):
        collect_demos(ENV, episodes=1, out=tmp_path / "x", cameras="corner", workers=1)
    with pytest.raises(ValueError, match=r"cameras\[0\]='cornr' is not a Meta-World camera.*Did you mean 'corner'"):
        collect_demos(ENV, episodes=1, out=tmp_path / "x", cameras=["cornr"], workers=1)


def test_minari_export_of_two_cameras_round_trips(assert_same_episode, tmp_path):
    minari = pytest.importorskip("minari")
    from spark_gym.demos.minari_io import export_minari, import_minari

    live = live_episode(5, 24, cameras=CAMERAS)
    path = write_demos(tmp_path / "d.hdf5", multi_meta(24), [live])
    folder = export_minari(path, "spark-gym/drawer/two-v0", root=tmp_path / "m")  # the file's cameras by default
    dataset = minari.MinariDataset(folder / "data")
    assert dataset.env_spec.kwargs["cameras"] == CAMERAS and "camera" not in dataset.env_spec.kwargs
    # Minari's HDF5 storage cannot read a "/" in a key back: pixels/<camera> is nested as pixels -> <camera>.
    assert set(dataset.observation_space.spaces) == {"pixels", "proprio"}
    assert set(dataset.observation_space["pixels"].spaces) == set(CAMERAS)
    env = dataset.recover_environment()
    try:  # the recovered env observes what was stored
        assert list(env.observation_space.spaces) == ["pixels/corner", "pixels/top_cap2", "proprio"]
        for camera in CAMERAS:
            assert env.observation_space[f"pixels/{camera}"] == dataset.observation_space["pixels"][camera]
        assert env.observation_space["proprio"] == dataset.observation_space["proprio"]
    finally:
        env.close()
    first = dataset[0]
    for camera in CAMERAS:
        np.testing.assert_array_equal(first.observations["pixels"][camera], live.pixels[(camera, 24)])
    back = import_minari(folder, tmp_path / "back.hdf5")
    assert read_meta(back) == read_meta(path)
    assert_same_episode(load_demos(path)[0], load_demos(back)[0])
    # A single-camera file exports a set of cameras asked for, rendering the ones it does not store.
    single = live_episode(5, 24, camera="top_cap2")
    meta = DemoMeta(env_id=ENV, env_kwargs={"image_size": 24, "camera": "top_cap2"}, suite="", expert="x")
    one = write_demos(tmp_path / "one.hdf5", meta, [single])
    folder = export_minari(one, "spark-gym/drawer/asked-v0", cameras=CAMERAS, root=tmp_path / "m")
    first = minari.MinariDataset(folder / "data")[0]
    for camera in CAMERAS:
        np.testing.assert_array_equal(first.observations["pixels"][camera], live.pixels[(camera, 24)])
    with pytest.raises(ValueError, match=r"view=\('corner', 24\) was given with cameras="):
        export_minari(one, "spark-gym/drawer/bad-v0", view=("corner", 24), cameras=CAMERAS, root=tmp_path / "m")
