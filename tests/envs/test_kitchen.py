"""``spark_gym.envs.kitchen``: R3M's five Franka Kitchen tasks on real gymnasium-robotics envs (no mocks)."""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from spark_gym.envs import kitchen
from spark_gym.envs.kitchen import (
    CAMERAS,
    DEFAULT_CAMERA,
    HORIZONS,
    R3M_OBJECT_JOINTS,
    SOLVED_FRACTION,
    TASKS,
    KitchenPixelEnv,
)

pytestmark = pytest.mark.sim
SIZE = 64  # pixels rarely matter here; rendering cost does
REPO = Path(__file__).resolve().parents[2]

# The qpos index each task scores (FrankaKitchen-v1's layout) and the joint it must be.
EXPECTED_JOINTS = {
    "knob1-on": (9, "knob_Joint_1"),
    "light-on": (17, "light_switch"),
    "sdoor-open": (19, "slide_cabinet"),
    "ldoor-open": (20, "left_hinge_cabinet"),
    "micro-open": (22, "microwave"),
}
# Steps a scripted expert needed (measured with this env's 0.08 s velocity steps).
# Mean steps to success (the 6th solved step) of the shipped KitchenExpert without noise, R3M's resets (desk move
# included), seeds 0-19, over the solved episodes (micro-open 17 of 20, ldoor-open 18): measured 2026-12-22.
EXPERT_STEPS = {"light-on": 41, "sdoor-open": 38, "knob1-on": 65, "micro-open": 115, "ldoor-open": 115}

# Run both in this process and in a fresh interpreter: a seed must fix pixels and trajectory in either.
DIGEST_SCRIPT = """
import hashlib

import numpy as np

from spark_gym.envs.kitchen import KitchenPixelEnv


def digest() -> str:
    env = KitchenPixelEnv("sdoor-open", image_size=32)
    try:
        obs, info = env.reset(seed=11)
        actions = np.random.default_rng(0).uniform(-1, 1, (6, 9)).astype(np.float32)
        sha = hashlib.sha256(obs["pixels"].tobytes() + info["state"].tobytes())
        for action in actions:
            obs, reward, _, _, info = env.step(action)
            sha.update(obs["pixels"].tobytes() + info["state"].tobytes() + np.float64(reward).tobytes())
        return sha.hexdigest()
    finally:
        env.close()
"""


@pytest.fixture
def make() -> Iterator[Callable[..., KitchenPixelEnv]]:
    """Builds envs (64 px unless told) and closes every one, so EGL contexts are freed before exit."""
    made: list[KitchenPixelEnv] = []

    def _make(task: str = "micro-open", **kwargs) -> KitchenPixelEnv:
        kwargs.setdefault("image_size", SIZE)
        env = KitchenPixelEnv(task, **kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


def rollout(env: KitchenPixelEnv, seed: int, steps: int = 10) -> list[tuple[dict, dict, float]]:
    obs, info = env.reset(seed=seed)
    out = [(obs, info, 0.0)]
    for action in np.random.default_rng(seed).uniform(-1, 1, (steps, 9)).astype(np.float32):
        obs, reward, terminated, truncated, info = env.step(action)
        assert not terminated and not truncated
        out.append((obs, info, reward))
    return out


# -- constants (read by registration without importing a simulator) ------------------------------
def test_constants():
    assert TASKS == ("knob1-on", "light-on", "sdoor-open", "ldoor-open", "micro-open")
    assert CAMERAS == ("left_cap2", "right_cap2", "left_cap", "right_cap", "default")
    assert DEFAULT_CAMERA == "left_cap2" and kitchen.PROTOCOL_CAMERAS == ("left_cap2", "right_cap2")
    assert set(HORIZONS) == set(TASKS)
    for task in TASKS:
        assert isinstance(HORIZONS[task], int) and HORIZONS[task] >= 2 * EXPERT_STEPS[task], task


def test_module_imports_no_simulator():
    code = (
        "import sys; import spark_gym.envs.kitchen as k; "
        "assert k.TASKS and 'mujoco' not in sys.modules and 'gymnasium_robotics' not in sys.modules, "
        "sorted(m for m in sys.modules if m.startswith(('mujoco', 'gymnasium_robotics')))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 0, proc.stderr


# -- success predicates (R3M's "solved" and its more-than-5-steps rule) -----------------------------
# R3M's tolerance for each task joint: 0.15 x its range (rad, or m for the slide door), by hand from the ranges.
R3M_TOLERANCES = {
    "knob1-on": 0.2355,
    "light-on": 0.105,
    "sdoor-open": 0.066,
    "ldoor-open": 0.2355,
    "micro-open": 0.3141,
}


def _set(env: KitchenPixelEnv, index: int, value: float) -> None:
    model, data = env._sim_model_data()
    data.qpos[index] = value
    mujoco.mj_forward(model, data)


@pytest.mark.parametrize("task", TASKS)
def test_success_predicate(make, task):
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import OBS_ELEMENT_INDICES

    env = make(task, joint_noise=0, desk_noise=0)
    model, data = env._sim_model_data()
    index, joint = EXPECTED_JOINTS[task]
    assert env.qpos_index == index and env.joint_name == joint
    joint_at_index = [j for j in range(model.njnt) if model.jnt_qposadr[j] == index]
    assert [model.joint(j).name for j in joint_at_index] == [joint]
    # Where gymnasium-robotics scores the same joint, it uses the same index.
    same = {"light-on": "light switch", "sdoor-open": "slide cabinet", "micro-open": "microwave"}
    if task in same:
        assert OBS_ELEMENT_INDICES[same[task]][0] == index
    if task == "ldoor-open":
        assert OBS_ELEMENT_INDICES["hinge cabinet"][0] == index  # its first entry is the left door, scored at 0

    _, info = env.reset(seed=0)
    assert info["success"] is False and info["solved"] is False and info["solved_steps"] == 0
    _, reward, _, _, info = env.step(np.zeros(9, np.float32))
    assert info["success"] is False and reward == -info["goal_distance"] < -R3M_TOLERANCES[task]

    _set(env, index, env.target)
    assert env.is_solved() and not env.is_success() and env.goal_distance() == 0.0
    # The tolerance is R3M's band around the target: 0.15 of the joint's range.
    toward_rest = np.sign(0.0 - env.target)
    for offset, expected in ((R3M_TOLERANCES[task] - 0.002, True), (R3M_TOLERANCES[task] + 0.002, False)):
        _set(env, index, env.target + toward_rest * offset)
        assert env.is_solved() is expected, (task, offset)
    _set(env, index, env.target)
    # An object the task does not touch must stay where it started: move another one by 20% of its range.
    other = next(name for name in R3M_OBJECT_JOINTS.values() if name != joint)
    other_index = model.joint(other).qposadr[0]
    start = float(data.qpos[other_index])
    low, high = model.joint(other).range
    _set(env, other_index, start + 0.2 * (high - low) * (1 if start < (low + high) / 2 else -1))
    assert not env.is_solved() and env.object_errors()[next(k for k, v in R3M_OBJECT_JOINTS.items() if v == other)] > 1
    _set(env, other_index, start)
    kettle = model.joint("kettle").qposadr[0]
    _set(env, kettle + 2, data.qpos[kettle + 2] + 0.5)  # lifted 0.5 m > 0.45 m (0.15 x robohive's 3 m range)
    assert not env.is_solved() and env.object_errors()["kettle_position"] > 1
    _set(env, kettle + 2, data.qpos[kettle + 2] - 0.5)
    assert env.is_solved()


def test_success_needs_more_than_five_solved_steps(make):
    # light-on: the switch stays where it is put while the arm holds still, so each step is solved or not by hand.
    env = make("light-on", joint_noise=0, desk_noise=0)
    env.reset(seed=0)
    flags = []
    for step in range(7):
        _set(env, env.qpos_index, env.target if step != 2 else 0.0)  # step 3 is not solved
        info = env.step(np.zeros(9, np.float32))[-1]
        flags.append((info["solved"], info["solved_steps"], info["success"]))
    assert [f[0] for f in flags] == [True, True, False, True, True, True, True]
    assert [f[1] for f in flags] == [1, 2, 2, 3, 4, 5, 6]
    assert [f[2] for f in flags] == [False] * 6 + [True]  # solved on 5 steps: no success; on 6: success
    assert env.reset(seed=0)[1]["solved_steps"] == 0


def test_tolerances_are_fifteen_percent_of_the_ranges(make):
    env = make("micro-open")
    model, _ = env._sim_model_data()
    for name in R3M_OBJECT_JOINTS.values():
        low, high = model.joint(name).range
        assert high > low, name
    assert SOLVED_FRACTION == 0.15
    np.testing.assert_allclose(env._object_tolerance[[0, 4, 5, 6, 8]], [0.2355, 0.105, 0.066, 0.2355, 0.3141])


# -- seeding --------------------------------------------------------------------------------------
def test_seeded_determinism(make):
    first, second = rollout(make("ldoor-open"), 3), rollout(make("ldoor-open"), 3)
    for (obs, info, reward), (obs2, info2, reward2) in zip(first, second, strict=True):
        np.testing.assert_array_equal(obs["pixels"], obs2["pixels"])
        np.testing.assert_array_equal(obs["proprio"], obs2["proprio"])
        np.testing.assert_array_equal(info["state"], info2["state"])
        assert reward == reward2
    # The robot moved: the trajectory is not trivially equal.
    assert not np.array_equal(first[0][1]["state"], first[-1][1]["state"])


def test_seeds_differ_and_unseeded_resets_continue(make):
    # The default camera (R3M's left_cap2) sees the arm and the kitchen, so a perturbed start shows in the pixels.
    env, twin = make("light-on"), make("light-on")
    obs3, info3 = env.reset(seed=3)
    obs4, info4 = env.reset(seed=4)
    assert not np.array_equal(info3["state"], info4["state"])
    assert not np.array_equal(obs3["pixels"], obs4["pixels"])
    again, info_again = env.reset(seed=3)
    np.testing.assert_array_equal(again["pixels"], obs3["pixels"])
    # An unseeded reset draws new noise, the same sequence in two envs seeded alike.
    next_info = env.reset()[1]
    twin.reset(seed=3)
    np.testing.assert_array_equal(twin.reset()[1]["state"], next_info["state"])
    assert not np.array_equal(next_info["state"], info_again["state"])


@pytest.mark.parametrize("camera", ["left_cap2", "right_cap2", "left_cap", "right_cap"])
def test_cap_cameras_see_the_arm(make, camera):
    import mujoco

    env = make("light-on", camera=camera)
    env.reset(seed=0)
    model, data = env.kitchen.robot_env.model, env.kitchen.robot_env.data
    renderer = mujoco.Renderer(model, 64, 64)
    try:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=camera)
        segmentation = renderer.render()
    finally:
        renderer.close()
    geom, kind = segmentation[..., 0], segmentation[..., 1]
    is_geom = (kind == mujoco.mjtObj.mjOBJ_GEOM) & (geom >= 0)
    body = np.where(is_geom, model.geom_bodyid[np.clip(geom, 0, None)], -1)
    robot = [i for i in range(model.nbody) if model.body(i).name.startswith("panda0_")]
    assert np.isin(body, robot).mean() > 0.04  # gymnasium-robotics' own pose of these cameras shows 0


def test_r3m_cameras_in_the_compiled_model(make):
    # robohive v0.0.5 franka_kitchen.xml, lines 57-58: tracking cameras on 'knob 1' and 'microwave'.
    env = make("micro-open")  # the default desk move: the cameras stay at their world poses
    env.reset(seed=1)
    model, data = env._sim_model_data()
    expected = {"left_cap2": ("knob 1", (-1.4, -1.0, 1.8)), "right_cap2": ("microwave", (1.3, -0.7, 3.4))}
    for name, (target, position) in expected.items():
        camera = model.camera(name)
        assert camera.mode[0] == mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
        assert model.body(camera.targetbodyid[0]).name == target and camera.bodyid[0] == 0
        np.testing.assert_allclose(data.cam(name).xpos, position)
        # The camera looks along its -z axis: straight at its target body, wherever the reset moved the kitchen.
        towards = data.body(target).xpos - data.cam(name).xpos
        np.testing.assert_allclose(
            -data.cam(name).xmat.reshape(3, 3)[:, 2], towards / np.linalg.norm(towards), atol=1e-9
        )
    assert np.any(env.desk_offset != 0)


# -- action scale ----------------------------------------------------------------------------------
@pytest.mark.parametrize("velocity_range", [kitchen.FRANKA_KITCHEN_VELOCITY_RANGE, kitchen.R3M_VELOCITY_RANGE])
def test_action_commands_the_velocity_range(make, velocity_range):
    # FrankaRobot.step: the servos' position targets are the observed joints + velocity_range x action x dt.
    env = make("light-on", joint_noise=0, velocity_range=velocity_range)
    env.render_pixels = False
    robot = env.kitchen.robot_env
    env.reset(seed=0)
    action = np.array([1.0, 0.3, -0.5, 0.2, -1.0, 0.4, 0.6, -0.02, 0.02], np.float32)
    observed = robot._last_robot_qpos[:9].copy()
    env.step(action)
    bounds = robot.robot_pos_bound[:9]
    expected = np.clip(observed + velocity_range * action.astype(np.float64) * 0.08, bounds[:, 0], bounds[:, 1])
    assert robot.dt == pytest.approx(0.08)
    np.testing.assert_allclose(robot.data.ctrl[:9], expected, rtol=0, atol=1e-12)
    assert np.all((expected[:7] > bounds[:7, 0]) & (expected[:7] < bounds[:7, 1]))  # no arm target was clipped


def test_default_velocity_range_is_r3ms():
    # robohive v0.0.5 franka_kitchen.config: vel_range 4 pi / 2 on all 9 actuators; the registered ids use it.
    env = gym.make("SparkGym/Kitchen-micro-open-v0", image_size=16)
    try:
        assert env.unwrapped.velocity_range == pytest.approx(2 * np.pi)
        np.testing.assert_allclose(env.unwrapped.kitchen.robot_env.act_rng, np.full(9, 2 * np.pi))
    finally:
        env.close()


def _joint1_speed(env: KitchenPixelEnv, action: float) -> float:
    """Joint 1's speed, rad/s, measured from qpos over control steps 3-8 of a constant action on it alone."""
    data = env.kitchen.robot_env.data
    env.reset(seed=0)
    command = np.zeros(9, np.float32)
    command[0] = action
    speeds = []
    for _ in range(8):
        before = float(data.qpos[0])
        env.step(command)
        speeds.append((float(data.qpos[0]) - before) / 0.08)
    return float(np.mean(speeds[2:]))


def test_arm_speed_under_r3m_velocity_range(make):
    # Joint 1 turns about the vertical: no gravity load. Its servo (kp 870, forcerange 87 N m) and joint damping
    # (100 N m s/rad) are robohive's franka_sim values too. Below the force limit a joint commanded at v moves at
    # v dt / (dt/2 + damping/kp) (the target is re-aimed from the joint each step, and the servo lags it), so
    # R3M's 2 pi range moves it pi times as fast as FrankaKitchen-v1's 2 for the same action (measured: 3.14).
    # At full action both are capped by the force limit at 87 / 100 = 0.87 rad/s, far from 2 pi rad/s: no
    # servo of this model follows 2 pi rad/s. Tolerances: the +-0.001 rad observation noise the controller aims
    # from is +-0.0125 rad/s per step, under 1% of these speeds averaged over 6 steps; 3% leaves the rest.
    ranges = (kitchen.FRANKA_KITCHEN_VELOCITY_RANGE, kitchen.R3M_VELOCITY_RANGE)
    envs = [make("light-on", joint_noise=0, velocity_range=r) for r in ranges]
    for env in envs:
        env.render_pixels = False
    slow, fast = (_joint1_speed(env, 0.2) for env in envs)
    assert fast / slow == pytest.approx(np.pi, rel=0.03)
    assert fast == pytest.approx(0.2 * kitchen.R3M_VELOCITY_RANGE * 0.08 / (0.04 + 100 / 870), rel=0.03)
    for env in envs:
        assert _joint1_speed(env, 1.0) == pytest.approx(87 / 100, rel=0.03)


def test_recompiled_model_keeps_the_dynamics(make):
    # Adding cameras must not change physics: our env without reset noise, at FrankaKitchen-v1's own velocity
    # range, against FrankaKitchen-v1 itself.
    from gymnasium.utils import seeding
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

    env = make("ldoor-open", joint_noise=0, desk_noise=0, velocity_range=kitchen.FRANKA_KITCHEN_VELOCITY_RANGE)
    reference = KitchenEnv(tasks_to_complete=[], terminate_on_tasks_completed=False)
    try:
        reference.robot_env.init_qpos = env.home_qpos
        state = env.reset(seed=5)[1]["state"]
        reference.reset(seed=int(seeding.np_random(5)[0].integers(2**31 - 1)))
        data = reference.robot_env.data
        np.testing.assert_array_equal(state, np.concatenate([data.qpos, data.qvel]))
        for action in np.random.default_rng(0).uniform(-1, 1, (15, 9)).astype(np.float32):
            state = env.step(action)[-1]["state"]
            reference.step(action.astype(np.float64))
            np.testing.assert_array_equal(state, np.concatenate([data.qpos, data.qvel]))
    finally:
        reference.close()


def test_reset_noise_bounds(make):
    from gymnasium_robotics.envs.franka_kitchen.kitchen_env import KitchenEnv

    reference = KitchenEnv(tasks_to_complete=[])
    start = reference.robot_env.init_qpos.copy()
    reference.close()
    noisy, still = make("knob1-on"), make("knob1-on", joint_noise=0, desk_noise=0)
    model, data = noisy._sim_model_data()
    half_width = 0.025 * np.diff(model.jnt_range[:9], axis=1)[:, 0]  # R3M: 0.05 x (U - 0.5) x range
    offsets, moved = [], []
    for seed in range(8):
        state = noisy.reset(seed=seed)[1]["state"]
        moved.append(np.abs(state[:9] - start[:9]) / half_width)
        np.testing.assert_array_equal(state[9:23], start[9:23])  # objects start where they always do
        offsets.append(noisy.desk_offset)
        assert data.ncon <= kitchen.DESK_MAX_CONTACTS
        np.testing.assert_array_equal(still.reset(seed=seed)[1]["state"][:30], start)
        assert not np.any(still.desk_offset)
    moved, offsets = np.array(moved), np.array(offsets)
    assert moved.max() <= 1 + 1e-9 and moved.max() > 0.5  # inside the bounds, and using them
    assert np.abs(offsets).max() <= kitchen.R3M_DESK_NOISE and np.abs(offsets).max() > 0.05
    assert noisy.desk_noise == kitchen.DESK_NOISE == kitchen.R3M_DESK_NOISE == 0.1  # R3M's move is the default
    noisy.reset(seed=3)
    np.testing.assert_array_equal(noisy.desk_offset, offsets[3])  # seeded
    home = noisy.unwrapped.home_qpos
    np.testing.assert_array_equal(home, start)  # resets perturb each episode's start, never the home pose
    home[:] = 0.0
    np.testing.assert_array_equal(noisy.unwrapped.home_qpos, start)


def test_fresh_process_determinism_and_clean_exit():
    namespace: dict = {}
    exec(DIGEST_SCRIPT, namespace)
    here = namespace["digest"]()
    # The child also leaves an env unclosed: exit must still print no EGL tracebacks.
    code = DIGEST_SCRIPT + (
        "\nprint(digest())\nleak = KitchenPixelEnv('light-on', image_size=16, camera='default')\nleak.reset(seed=0)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[-1] == here
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr


# -- spaces, cameras, checker, close -------------------------------------------------------------
def test_observation_and_info(make):
    env = make("sdoor-open")
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["pixels"].shape == (SIZE, SIZE, 3) and obs["pixels"].dtype == np.uint8
    assert obs["proprio"].shape == (9,) and obs["proprio"].dtype == np.float32
    model, data = env._sim_model_data()
    assert info["state"].shape == (model.nq + model.nv,) == (59,) and info["state"].dtype == np.float64
    np.testing.assert_array_equal(obs["proprio"], info["state"][:9].astype(np.float32))
    obs, reward, _, _, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and isinstance(reward, float)
    np.testing.assert_array_equal(info["state"], np.concatenate([data.qpos, data.qvel]))
    assert env.action_space.shape == (9,) and env.action_space.dtype == np.float32
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)


def test_cameras_render_distinct_views(make):
    frames = {}
    for camera in CAMERAS:
        env = make("micro-open", camera=camera)
        assert env.camera_name == camera
        frames[camera] = env.reset(seed=0)[0]["pixels"]
        assert frames[camera].std() > 5, f"{camera} renders a flat image"
    assert make("micro-open").camera_name == DEFAULT_CAMERA
    for i, a in enumerate(CAMERAS):
        for b in CAMERAS[i + 1 :]:
            assert not np.array_equal(frames[a], frames[b]), (a, b)


def test_check_env(make):
    check_env(make("knob1-on"))


def test_close_frees_renderer(make):
    env = make("light-on", camera="default")
    env.reset(seed=0)
    assert env._camera is not None and env._camera._renderer is not None
    env.close()
    assert env._camera._renderer is None
    env.close()  # idempotent


# -- bad input ------------------------------------------------------------------------------------
def test_unknown_task():
    with pytest.raises(ValueError, match=r"task='micro-opne' is not a Kitchen task\. Did you mean 'micro-open'"):
        KitchenPixelEnv("micro-opne")
    with pytest.raises(ValueError, match="Valid: knob1-on, light-on, sdoor-open, ldoor-open, micro-open"):
        KitchenPixelEnv("kettle-move")
    with pytest.raises(ValueError, match=re.escape("pass the spark-gym task name, task='micro-open'")):
        KitchenPixelEnv("kitchen_micro_open-v3")  # R3M's env id
    with pytest.raises(TypeError, match="task=3 must be a str"):
        KitchenPixelEnv(3)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("subtask", "message"),
    [
        ("microwave", "'microwave' -> 'micro-open'"),
        ("light switch", "'light switch' -> 'light-on'"),
        ("slide cabinet", "'slide cabinet' -> 'sdoor-open'"),
        ("hinge cabinet", "'hinge cabinet' checks the RIGHT hinge door.*ours 'ldoor-open' is the LEFT door"),
        ("bottom burner", "'bottom burner' is knob 2.*ours 'knob1-on' is knob 1 .*no gymnasium-robotics subtask"),
        ("top burner", "'top burner' is knob 4"),
        ("kettle", "'kettle' has no spark-gym task"),
    ],
)
def test_gymnasium_robotics_subtask_names(subtask, message):
    with pytest.raises(ValueError, match=f"gymnasium-robotics FrankaKitchen subtask.*{message}"):
        KitchenPixelEnv(subtask)


def test_unknown_camera():
    valid = r"camera='top_cap2' is not a Kitchen camera.*Valid: left_cap2, right_cap2, left_cap, right_cap, default"
    with pytest.raises(ValueError, match=valid):
        KitchenPixelEnv("light-on", camera="top_cap2")
    with pytest.raises(ValueError, match=r"Did you mean 'left_cap'"):
        KitchenPixelEnv("light-on", camera="left_cam")


@pytest.mark.parametrize("argument", ["joint_noise", "desk_noise"])
@pytest.mark.parametrize("noise", [-0.1, float("nan"), float("inf"), True, "0.05"])
def test_bad_reset_noise(argument, noise):
    with pytest.raises(ValueError, match=re.escape(f"{argument}={noise!r} must be a finite number >= 0")):
        KitchenPixelEnv("light-on", **{argument: noise})


@pytest.mark.parametrize("velocity_range", [0, -2.0, float("nan"), float("inf"), True, "2"])
def test_bad_velocity_range(velocity_range):
    with pytest.raises(ValueError, match=re.escape(f"velocity_range={velocity_range!r} must be a finite number > 0")):
        KitchenPixelEnv("light-on", velocity_range=velocity_range)


def test_bad_base_arguments():
    with pytest.raises(ValueError, match="image_size=0 must be a positive int"):
        KitchenPixelEnv("light-on", image_size=0)
    with pytest.raises(ValueError, match="render_quality='ultra' is unknown"):
        KitchenPixelEnv("light-on", render_quality="ultra")
