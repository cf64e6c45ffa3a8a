"""Several cameras per observation (``cameras=[...]``) on a real env of each suite: one ``pixels/<camera>`` entry
per camera, each bit-identical to a single-camera env's frames; the checkers, copies, vector envs and switched-off
rendering work; the single-camera layout is untouched; bad ``cameras`` are named."""

from __future__ import annotations

import copy
import pickle
import warnings

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.envs import make_vector_env

pytestmark = pytest.mark.sim

SIZE = 32
STEPS = 3
# (env id, cameras out of sorted order, so the given order is seen to be kept). Kitchen's GL contexts take seconds.
CASES = [
    pytest.param("SparkGym/Metaworld-reach-v0", ("corner2", "top_cap2"), id="metaworld"),  # corner2 is flipped
    pytest.param("SparkGym/Kitchen-micro-open-v0", ("right_cap2", "left_cap2"), id="kitchen", marks=pytest.mark.slow),
    pytest.param("SparkGym/DMC-walker-walk-v0", ("side", "back"), id="dmc"),
]
MW = "SparkGym/Metaworld-reach-v0"
SLOW = pytest.mark.slow


def rollout(env, seed: int = 3) -> list[dict[str, np.ndarray]]:
    """Observations of ``reset(seed)`` then ``STEPS`` fixed actions."""
    obs, _ = env.reset(seed=seed)
    out = [obs]
    space = env.action_space
    for t in range(STEPS):
        action = (space.low + (space.high - space.low) * (0.2 + 0.2 * t)).astype(np.float32)
        out.append(env.step(action)[0])
    return out


@pytest.mark.parametrize(("env_id", "cameras"), CASES)
def test_each_camera_entry_equals_a_single_camera_env_bit_for_bit(env_id, cameras, opened):
    env = gym.make(env_id, image_size=SIZE, cameras=list(cameras))
    opened.append(env)
    unwrapped = env.unwrapped
    keys = [f"pixels/{camera}" for camera in cameras]
    has_proprio = "/DMC-" not in env_id  # DMC observes pixels only
    assert list(env.observation_space.spaces) == keys + (["proprio"] if has_proprio else [])
    assert unwrapped.camera_names == cameras and unwrapped.camera_name == cameras[0]
    assert unwrapped.pixel_keys == dict(zip(cameras, keys, strict=True))
    multi = rollout(env)
    for obs in multi:
        assert obs in env.observation_space and list(obs) == list(env.observation_space.spaces)
        for key in keys:
            assert obs[key].dtype == np.uint8 and obs[key].shape == (SIZE, SIZE, 3)
    np.testing.assert_array_equal(env.render(), multi[-1][keys[0]])  # render() shows the first camera
    for camera, key in zip(cameras, keys, strict=True):
        single = gym.make(env_id, image_size=SIZE, camera=camera)
        opened.append(single)
        assert next(iter(single.observation_space.spaces)) == "pixels"  # the single-camera layout is as it was
        for t, (one, both) in enumerate(zip(rollout(single), multi, strict=True)):
            np.testing.assert_array_equal(both[key], one["pixels"], err_msg=f"{camera} step {t}")
            if has_proprio:
                np.testing.assert_array_equal(both["proprio"], one["proprio"])
    assert not np.array_equal(multi[-1][keys[0]], multi[-1][keys[1]])  # two views, not one twice


def test_one_camera_keeps_the_pixels_key_and_a_list_of_one_keys_it_by_camera(opened):
    default, named, listed = (gym.make(MW, image_size=16, **kw) for kw in ({}, {"camera": "top_cap2"},
                                                                           {"cameras": ["top_cap2"]}))  # fmt: skip
    opened.extend([default, named, listed])
    assert list(default.observation_space.spaces) == list(named.observation_space.spaces) == ["pixels", "proprio"]
    assert default.unwrapped.camera_names == ("top_cap2",) and default.unwrapped.pixel_keys == {"top_cap2": "pixels"}
    assert list(listed.observation_space.spaces) == ["pixels/top_cap2", "proprio"]
    np.testing.assert_array_equal(listed.reset(seed=0)[0]["pixels/top_cap2"], default.reset(seed=0)[0]["pixels"])


@pytest.mark.parametrize(("env_id", "cameras"), CASES)
def test_checkers_pass_on_a_multi_camera_env(env_id, cameras, opened):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, image_size=SIZE, cameras=list(cameras))
    opened.append(env)
    check_env(env.unwrapped, skip_render_check=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env.unwrapped, warn=True)
    # SB3 says only that its CNN policies want images of at least 36 px (SIZE is below), nothing about the layout.
    said = {str(w.message) for w in caught}
    assert all("minimal resolution" in message or "36x36" in message for message in said), said


@pytest.mark.parametrize(("env_id", "cameras"), CASES)
def test_copies_rebuild_the_cameras(env_id, cameras, opened):
    env = gym.make(env_id, image_size=SIZE, cameras=list(cameras))
    opened.append(env)
    env.reset(seed=1)
    expected = rollout(env, seed=4)
    makers = {"deepcopy": copy.deepcopy, "pickle": lambda e: pickle.loads(pickle.dumps(e)),
              "cloudpickle": lambda e: cloudpickle.loads(cloudpickle.dumps(e))}  # fmt: skip
    for how, make_copy in makers.items():
        twin = make_copy(env)
        opened.append(twin)
        assert twin.unwrapped.camera_names == cameras, how
        for one, other in zip(rollout(twin, seed=4), expected, strict=True):
            assert one.keys() == other.keys(), how
            for key in one:
                np.testing.assert_array_equal(one[key], other[key], err_msg=how)


def test_switched_off_rendering_gives_zero_frames_for_every_camera(opened):
    env = gym.make(MW, image_size=SIZE, cameras=["corner", "top_cap2"])
    opened.append(env)
    env.unwrapped.render_pixels = False
    obs, _ = env.reset(seed=0)
    for key in ("pixels/corner", "pixels/top_cap2"):
        assert obs[key].shape == (SIZE, SIZE, 3) and obs[key].dtype == np.uint8 and not obs[key].any()
    assert not env.render().any()


def test_sync_vector_env_batches_every_camera(opened):
    envs = make_vector_env(MW, 2, vectorization="sync", image_size=SIZE, cameras=["top_cap2", "corner"])
    opened.append(envs)
    assert list(envs.single_observation_space.spaces) == ["pixels/top_cap2", "pixels/corner", "proprio"]
    obs, _ = envs.reset(seed=[5, 6])
    single = gym.make(MW, image_size=SIZE, cameras=["top_cap2", "corner"])
    opened.append(single)
    for i, seed in enumerate((5, 6)):
        alone, _ = single.reset(seed=seed)
        for key in alone:
            np.testing.assert_array_equal(obs[key][i], alone[key])
    hidden = make_vector_env(MW, 1, render_pixels=False, image_size=SIZE, cameras=["top_cap2", "corner"])
    opened.append(hidden)
    obs, _ = hidden.reset(seed=0)
    assert not obs["pixels/top_cap2"].any() and not obs["pixels/corner"].any()


@pytest.mark.slow
def test_async_vector_env_gives_the_sync_frames_of_every_camera(opened):
    kwargs = {"image_size": SIZE, "cameras": ["top_cap2", "corner"]}
    sync = make_vector_env(MW, 2, vectorization="sync", **kwargs)
    opened.append(sync)
    expected, _ = sync.reset(seed=[1, 2])
    envs = make_vector_env(MW, 2, vectorization="async", workers=2, **kwargs)
    opened.append(envs)
    obs, _ = envs.reset(seed=[1, 2])
    assert list(obs) == list(expected) == ["pixels/top_cap2", "pixels/corner", "proprio"]
    for key in obs:
        np.testing.assert_array_equal(obs[key], expected[key])


def test_the_spec_records_the_cameras(opened):
    env = gym.make(MW, image_size=SIZE, cameras=("corner", "top_cap2"))
    opened.append(env)
    assert '"cameras": ["corner", "top_cap2"]' in env.spec.to_json()


def test_invalid_cameras_are_named():
    with pytest.raises(ValueError, match=r"camera='top_cap2' and cameras=\['corner'\] were both given; pass one"):
        gym.make(MW, camera="top_cap2", cameras=["corner"])
    with pytest.raises(ValueError, match=r"cameras\[1\]='corner5' is not a Meta-World camera.*Did you mean 'corner"):
        gym.make(MW, image_size=8, cameras=["top_cap2", "corner5"])
    with pytest.raises(ValueError, match=r"names 'corner' twice or more; name each camera once"):
        gym.make(MW, cameras=["corner", "top_cap2", "corner"])
    with pytest.raises(ValueError, match=r"cameras=\[\] is empty; name at least one camera, or leave cameras=None"):
        gym.make(MW, cameras=[])
    with pytest.raises(TypeError, match=r"cameras='corner' must be a list of camera names, e\.g\. cameras=\['corner"):
        gym.make(MW, cameras="corner")
    with pytest.raises(TypeError, match=r"cameras\[0\]=0 must be a camera name \(str\)"):
        gym.make(MW, cameras=[0])
    with pytest.raises(TypeError, match=r"cameras=\{'corner'\} must be a list of camera names"):
        gym.make(MW, cameras={"corner"})


@pytest.mark.parametrize(
    ("env_id", "bad", "hint"),
    [
        pytest.param("SparkGym/Kitchen-micro-open-v0", "rigth_cap2", "right_cap2", id="kitchen", marks=SLOW),
        pytest.param("SparkGym/DMC-walker-walk-v0", "bakc", "back", id="dmc"),
    ],
)
def test_unknown_cameras_of_the_other_suites_get_a_hint(env_id, bad, hint):
    with pytest.raises(ValueError, match=rf"cameras\[1\]='{bad}' is not a .* camera.*Did you mean '{hint}'"):
        gym.make(env_id, image_size=8, cameras=[hint, bad])
