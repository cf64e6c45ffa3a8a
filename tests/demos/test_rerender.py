"""Stored simulator states re-render to the live frames bit for bit, from any camera at any size, and stored
actions replay to the stored trajectory, on Meta-World, Kitchen and DMC (real simulators)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.demos.collect import record_episode, replay_episode
from spark_gym.demos.render import render_demos, render_episode
from spark_gym.demos.storage import DemoMeta, load_demos
from spark_gym.demos.writer import write_demos

pytestmark = pytest.mark.sim

STEPS = 6
# (env id, its default camera, another camera of it). Kitchen's GL contexts take seconds each on CPU.
CASES = [
    pytest.param("SparkGym/Metaworld-assembly-v0", "top_cap2", "corner2", id="metaworld"),  # corner2 is flipped
    pytest.param("SparkGym/Kitchen-micro-open-v0", "left_cap2", "right_cap2", id="kitchen", marks=pytest.mark.slow),
    pytest.param("SparkGym/DMC-walker-walk-v0", "side", "back", id="dmc"),
]
ENV_IDS = [pytest.param(*case.values[:1], id=case.id, marks=case.marks) for case in CASES]


def random_episode(env_id: str, seed: int, *, pixels: bool = True, actions: np.ndarray | None = None, keep=None, **kw):
    env = gym.make(env_id, **kw)
    try:
        if actions is None:
            rng = np.random.default_rng(seed)
            space = env.action_space
            actions = rng.uniform(space.low, space.high, (STEPS, *space.shape)).astype(np.float32)
        episode = record_episode(env, seed, lambda t: actions[t] if t < len(actions) else None, pixels=pixels)
    except BaseException:
        env.close()
        raise
    if keep is None:
        env.close()
        return episode
    keep.append(env)
    return episode


@pytest.mark.parametrize(("env_id", "camera", "other"), CASES)
def test_rerendered_frames_equal_the_live_ones(env_id, camera, other, opened):
    live = random_episode(env_id, seed=3, image_size=40)
    assert live.length == STEPS and live.sim_states.shape[0] == STEPS + 1
    # Another camera at another size, live; its env (now at the episode's end) then re-renders both.
    other_live = random_episode(env_id, seed=3, actions=live.actions, camera=other, image_size=24, keep=opened)
    np.testing.assert_array_equal(other_live.sim_states, live.sim_states)  # the camera changes no dynamics
    env = opened[0].unwrapped
    assert env.camera_name == other
    np.testing.assert_array_equal(render_episode(env, live, other, 24), other_live.pixels[(other, 24)])
    again = render_episode(env, live, camera, 40)
    np.testing.assert_array_equal(again, live.pixels[(camera, 40)])
    assert len({frame.tobytes() for frame in again}) > 1  # the frames move
    with pytest.raises(ValueError, match=f"camera='{camera}x' is not a .* camera.*Did you mean '{camera}'"):
        env.make_camera(f"{camera}x", 24)
    with pytest.raises(ValueError, match="size=0 must be a positive int"):
        env.make_camera(camera, 0)


def test_render_demos_stores_the_live_frames_of_another_view(tmp_path, capsys):
    env_id = "SparkGym/Metaworld-drawer-open-v0"
    live = random_episode(env_id, seed=2, image_size=32)
    other_live = random_episode(env_id, seed=2, actions=live.actions, camera="corner", image_size=20)
    meta = DemoMeta(env_id=env_id, env_kwargs={"image_size": 32, "camera": "top_cap2"}, suite="", expert="random")
    path = write_demos(tmp_path / "d.hdf5", meta, [live, live])
    render_demos(path, camera="corner", size=20, workers=1, progress=True)
    shown = capsys.readouterr()
    assert shown.out == "" and "render corner 20px" in shown.err and "2/2" in shown.err  # the progress bar
    for stored in load_demos(path):
        np.testing.assert_array_equal(stored.pixels[("corner", 20)], other_live.pixels[("corner", 20)])
        np.testing.assert_array_equal(stored.pixels[("top_cap2", 32)], live.pixels[("top_cap2", 32)])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_replaying_stored_actions_reproduces_the_trajectory(env_id):
    stored = random_episode(env_id, seed=5, pixels=False, image_size=16)
    env = gym.make(env_id, image_size=16)
    try:
        replay = replay_episode(env, stored)
        # Restoring a stored state reproduces its frame and the state itself.
        unwrapped = env.unwrapped
        unwrapped.set_sim_state(stored.sim_states[2])
        np.testing.assert_array_equal(unwrapped.get_sim_state(), stored.sim_states[2])
        with pytest.raises(ValueError, match="state has shape"):
            unwrapped.set_sim_state(stored.sim_states[2][:-1])
    finally:
        env.close()
    for name in ("actions", "rewards", "states", "proprio", "successes", "sim_states", "model_state"):
        np.testing.assert_array_equal(getattr(replay, name), getattr(stored, name), err_msg=name)


def test_rendering_switched_off_changes_nothing_but_the_frames():
    env_id = "SparkGym/Metaworld-bin-picking-v0"
    shown = random_episode(env_id, seed=1, pixels=True, image_size=16)
    hidden = random_episode(env_id, seed=1, pixels=False, image_size=16)
    np.testing.assert_array_equal(shown.sim_states, hidden.sim_states)
    np.testing.assert_array_equal(shown.states, hidden.states)
    assert not hidden.pixels and shown.pixels[("top_cap2", 16)].std() > 1


def test_render_refuses_files_without_states_and_unknown_cameras(tmp_path):
    stored = random_episode("SparkGym/Metaworld-reach-v0", seed=0, pixels=False, image_size=16)
    meta = DemoMeta(env_id="SparkGym/Metaworld-reach-v0", env_kwargs={"image_size": 16}, suite="", expert="x")
    path = write_demos(tmp_path / "d.hdf5", meta, [stored])
    with pytest.raises(ValueError, match=r"camera='top_cap' is not a Meta-World camera.*Did you mean 'top_cap2'"):
        render_demos(path, camera="top_cap", size=16, workers=1)
    stored.sim_states = None
    bare = write_demos(tmp_path / "bare.hdf5", meta, [stored])
    with pytest.raises(ValueError, match=r"stores no simulator states.*cannot be re-rendered"):
        render_demos(bare, size=16, workers=1)
    with pytest.raises(ValueError, match="no stored simulator states"):
        render_episode(None, stored)
