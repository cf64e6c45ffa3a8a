"""Meta-World specifics: the task list, the added camera, upright frames, random goals, experts, errors."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.envs.metaworld import CAMERAS, FLIPPED_CAMERAS, PAPER_TASKS, TASKS, MetaworldPixelEnv

pytestmark = pytest.mark.sim


def test_tasks_are_every_v3_task():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    assert sorted(TASKS) == sorted(name.removesuffix("-v3") for name in ALL_V3_ENVIRONMENTS)


def test_added_camera_leaves_dynamics_bit_identical():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    ours = MetaworldPixelEnv("hammer", image_size=16)
    plain = ALL_V3_ENVIRONMENTS["hammer-v3"]()
    try:
        assert "top_cap2" not in [plain.model.cam(i).name for i in range(plain.model.ncam)]
        plain._set_task_called, plain._freeze_rand_vec, plain.seeded_rand_vec = True, False, True
        plain._partially_observable = False
        plain.__dict__.pop("sawyer_observation_space", None)
        plain.seed(3)
        ours.sawyer.seed(3)
        a, _ = plain.reset()
        b, _ = ours.sawyer.reset()
        np.testing.assert_array_equal(a, b)
        rng = np.random.default_rng(0)
        for _ in range(200):
            action = rng.uniform(-1, 1, 4)
            a = plain.step(action)[0]
            b = ours.sawyer.step(action)[0]
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(plain.data.qpos, ours.sawyer.data.qpos)
    finally:
        ours.close()
        plain.close()


def test_flipped_cameras_are_the_ones_whose_up_points_down(opened):
    env = MetaworldPixelEnv("assembly", image_size=16)
    opened.append(env)
    env.reset(seed=0)
    model, data = env.sawyer.model, env.sawyer.data
    for name in CAMERAS:
        up = data.cam(name).xmat.reshape(3, 3)[:, 1]  # the camera's image-up axis in world coordinates
        if abs(up[2]) > 0.3:  # looking sideways or obliquely: "upright" is defined
            assert (name in FLIPPED_CAMERAS) == (up[2] < 0), (name, up)
    assert model.ncam == len(CAMERAS)


def test_corner_frames_are_rotated_native_renders(opened):
    import mujoco

    flipped = MetaworldPixelEnv("assembly", image_size=48, camera="corner2")
    opened.append(flipped)
    obs, _ = flipped.reset(seed=1)
    renderer = mujoco.Renderer(flipped.sawyer.model, 48, 48)
    try:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        renderer.update_scene(flipped.sawyer.data, camera="corner2")
        native = renderer.render()
    finally:
        renderer.close()
    np.testing.assert_array_equal(obs["pixels"], native[::-1, ::-1])


@pytest.mark.parametrize("camera", CAMERAS)
def test_every_camera_renders(opened, camera):
    env = MetaworldPixelEnv("drawer-open", image_size=32, camera=camera)
    opened.append(env)
    obs, _ = env.reset(seed=0)
    assert obs["pixels"].shape == (32, 32, 3) and obs["pixels"].std() > 1.0  # not a blank frame


def test_goals_are_redrawn_every_reset_and_seeded(opened):
    env = MetaworldPixelEnv("reach", image_size=16)
    opened.append(env)
    env.reset(seed=0)
    first = env.sawyer._last_rand_vec.copy()
    env.reset()
    second = env.sawyer._last_rand_vec.copy()
    env.reset(seed=0)
    assert not np.allclose(first, second)
    np.testing.assert_array_equal(env.sawyer._last_rand_vec, first)


def test_fast_and_full_quality_differ(opened):
    fast = MetaworldPixelEnv("assembly", image_size=64)
    full = MetaworldPixelEnv("assembly", image_size=64, render_quality="full")
    opened += [fast, full]
    a, _ = fast.reset(seed=0)
    b, _ = full.reset(seed=0)
    np.testing.assert_array_equal(a["proprio"], b["proprio"])
    assert np.abs(a["pixels"].astype(int) - b["pixels"]).mean() > 1.0  # shadows and reflections


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_scripted_expert_succeeds(task, opened):
    from metaworld.policies import ENV_POLICY_MAP

    env = gym.make(f"SparkGym/Metaworld-{task}-v0", image_size=16)
    opened.append(env)
    policy = ENV_POLICY_MAP[f"{task}-v3"]()
    _, info = env.reset(seed=0)
    for step in range(500):
        _, _, terminated, truncated, info = env.step(policy.get_action(info["state"]))
        if info["success"]:
            break
        assert not (terminated or truncated), f"{task}: episode ended at step {step} without success"
    assert info["success"] is True, task


def test_invalid_input():
    with pytest.raises(ValueError, match=r"task='asembly' is not a Meta-World v3 task. Did you mean 'assembly'"):
        MetaworldPixelEnv("asembly")
    with pytest.raises(ValueError, match=r"pass the task name without its version, task='assembly'"):
        MetaworldPixelEnv("assembly-v3")
    with pytest.raises(
        ValueError,
        match=r"camera='top_cap' is not a Meta-World camera. Did you mean 'top_cap2'.*"
        r"Valid: top_cap2, corner",
    ):
        MetaworldPixelEnv("assembly", camera="top_cap")
    with pytest.raises(ValueError, match=r"image_size=0 must be a positive int"):
        MetaworldPixelEnv("assembly", image_size=0)
    with pytest.raises(ValueError, match=r"render_quality='high' is unknown; use 'fast'.* or 'full'"):
        MetaworldPixelEnv("assembly", render_quality="high")
    with pytest.raises(ValueError, match=r"render_mode='human' is not supported"):
        MetaworldPixelEnv("assembly", render_mode="human")
    with pytest.raises(gym.error.NameNotFound):
        gym.make("SparkGym/Metaworld-asembly-v0")


def test_missing_gl_backend_names_the_fix():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = "glx"  # no X server here: no context can be made
    code = (
        "import gymnasium as gym, spark_gym\n"
        "env = gym.make('SparkGym/Metaworld-reach-v0', image_size=16)\n"
        "try:\n    env.reset(seed=0)\nexcept RuntimeError as exc:\n    print(exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert "MuJoCo could not create an offscreen GL context with MUJOCO_GL='glx'" in out.stdout, out.stderr[-2000:]
    assert "apt-get install -y libegl1" in out.stdout


def test_wraps_with_proprio_picked_up(opened):
    from spark_gym.wrappers import SparkObservationWrapper

    env = SparkObservationWrapper(gym.make("SparkGym/Metaworld-reach-v0", image_size=32), encoder="vit-micro-random")
    opened.append(env)
    obs, _ = env.reset(seed=0)
    raw = env.unwrapped._observation()  # the same state rendered again: identical frame and proprio
    assert obs.shape == (64 + 4,)
    np.testing.assert_allclose(obs[64:], raw["proprio"], rtol=0, atol=0)


def test_seeded_episode_repeats_in_a_fresh_process():
    code = (
        "import hashlib, numpy as np, gymnasium as gym, spark_gym\n"
        "env = gym.make('SparkGym/Metaworld-drawer-open-v0', image_size=32)\n"
        "obs, _ = env.reset(seed=5)\n"
        "h = hashlib.sha256(obs['pixels'].tobytes())\n"
        "for a in np.linspace(-1, 1, 8):\n"
        "    obs, *_ = env.step(np.full(4, a, np.float32))\n"
        "    h.update(obs['pixels'].tobytes()); h.update(obs['proprio'].tobytes())\n"
        "print(h.hexdigest())\n"
        "env.close()\n"
    )
    digests = {
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=180
        ).stdout.strip()
        for _ in range(2)
    }
    assert len(digests) == 1 and len(next(iter(digests))) == 64
