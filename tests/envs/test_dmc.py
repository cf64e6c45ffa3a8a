"""DeepMind Control pixel tasks (``spark_gym.envs.dmc``) on the real simulator: no mocks."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import textwrap
from collections.abc import Callable, Iterator

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.envs import dmc
from spark_gym.envs.dmc import HORIZON, PAPER_TASKS, TASKS, DMCPixelEnv

pytestmark = pytest.mark.sim

SIZE = 64  # pixels do not matter for most tests; small frames keep the module fast on CPU
STATE_DIMS = {"walker": 24, "reacher": 6, "cheetah": 17, "finger": 9}
DEFAULT_CAMERAS = {"walker": "side", "reacher": "fixed", "cheetah": "side", "finger": "cam0"}
CHEAP_TASK = ("pendulum", "swingup")  # one physics substep per control step: the fastest full episode


@pytest.fixture
def make() -> Iterator[Callable[..., DMCPixelEnv]]:
    """Builds envs (``make(domain, task, **kwargs)``, image_size 64 unless given) and closes them all."""
    envs: list[DMCPixelEnv] = []

    def _make(domain: str, task: str, **kwargs) -> DMCPixelEnv:
        kwargs.setdefault("image_size", SIZE)
        env = DMCPixelEnv(domain, task, **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


def rollout(env: DMCPixelEnv, seed: int, steps: int = 10) -> list[np.ndarray]:
    """Pixels, states and rewards of a seeded reset and ``steps`` fixed pseudo-random actions."""
    obs, info = env.reset(seed=seed)
    record = [obs["pixels"], info["state"]]
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (steps, *env.action_space.shape)).astype(np.float32)
    for action in actions:
        obs, reward, _, _, info = env.step(action)
        record += [obs["pixels"], info["state"], np.float64(reward)]
    return record


def digest(record: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for array in record:
        h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()


def test_tasks_are_dm_control_benchmarking() -> None:
    from dm_control import suite

    assert suite.BENCHMARKING == TASKS
    assert set(PAPER_TASKS) <= set(TASKS)
    assert len(set(TASKS)) == len(TASKS)


def test_every_domain_has_a_named_camera_zero_and_the_horizon() -> None:
    import mujoco
    from dm_control import suite

    for domain in dmc.DOMAINS:
        tasks = [t for d, t in TASKS if d == domain]
        env = suite.load(domain, tasks[0])
        try:
            model = env.physics.model.ptr
            assert model.ncam >= 1
            assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, 0), domain
            # The registered TimeLimit uses HORIZON; dm_control's own limit must agree for every task.
            assert env._step_limit == HORIZON, (domain, tasks[0])
        finally:
            env.physics.free()


@pytest.mark.parametrize(("domain", "task"), PAPER_TASKS, ids=[f"{d}-{t}" for d, t in PAPER_TASKS])
def test_paper_tasks_state_matches_dm_control(make, domain: str, task: str) -> None:
    from dm_control import suite
    from dm_control.rl.control import flatten_observation

    env = make(domain, task)
    obs, info = env.reset(seed=7)
    assert obs["pixels"].shape == (SIZE, SIZE, 3)
    assert obs["pixels"].dtype == np.uint8
    assert info["state"].shape == (STATE_DIMS[domain],)
    assert info["state"].dtype == np.float64
    assert env.state_dim == STATE_DIMS[domain]
    assert env.state_slices[env.state_keys[-1]].stop == STATE_DIMS[domain]
    assert env.camera_name == DEFAULT_CAMERAS[domain]
    assert env.camera_id == 0
    # reset(seed=s) reproduces suite.load(random=s), and the state layout is dm_control's flat_observation.
    raw = suite.load(domain, task, task_kwargs={"random": 7})
    try:
        np.testing.assert_array_equal(info["state"], flatten_observation(raw.reset().observation)["observations"])
        action = np.full(env.action_space.shape, 0.5, np.float32)
        _, reward, _, _, info = env.step(action)
        timestep = raw.step(action)
        assert reward == timestep.reward
        np.testing.assert_array_equal(info["state"], flatten_observation(timestep.observation)["observations"])
    finally:
        raw.physics.free()


def test_walker_height_is_flattened_to_one_entry(make) -> None:
    env = make("walker", "stand")
    _, info = env.reset(seed=0)
    assert env.state_keys == ("orientations", "height", "velocity")
    height = info["state"][env.state_slices["height"]]
    assert height.shape == (1,)
    assert height[0] == pytest.approx(env.dmc.physics.torso_height())


@pytest.mark.parametrize(("domain", "task"), [("walker", "walk"), ("reacher", "easy")], ids=["walker", "reacher"])
def test_seeded_trajectories_repeat_across_envs_and_reseeds(make, domain: str, task: str) -> None:
    first, second = make(domain, task), make(domain, task)
    a = rollout(first, seed=3)
    b = rollout(second, seed=3)
    assert digest(a) == digest(b)
    # Re-seeding a used env restarts dm_control's RandomState: the same episode again.
    rollout(second, seed=11)
    assert digest(rollout(second, seed=3)) == digest(a)
    other = rollout(first, seed=4)
    assert not np.array_equal(a[0], other[0])
    assert not np.array_equal(a[1], other[1])


def test_seeds_beyond_32_bits_are_accepted_and_distinct(make) -> None:
    env = make("reacher", "easy")
    big = rollout(env, seed=2**40 + 3, steps=2)
    assert digest(rollout(env, seed=2**40 + 3, steps=2)) == digest(big)
    assert not np.array_equal(rollout(env, seed=3, steps=0)[1], big[1])


def test_unseeded_resets_draw_new_episodes(make) -> None:
    env = make("reacher", "easy")
    _, first = env.reset(seed=0)
    _, second = env.reset()
    _, third = env.reset()
    assert not np.array_equal(first["state"], second["state"])
    assert not np.array_equal(second["state"], third["state"])


def test_seeded_trajectory_repeats_in_a_fresh_process(make) -> None:
    expected = digest(rollout(make("walker", "walk"), seed=5))
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_dmc import digest, rollout
        from spark_gym.envs.dmc import DMCPixelEnv

        env = DMCPixelEnv("walker", "walk", image_size={SIZE})
        try:
            print(digest(rollout(env, seed=5)))
        finally:
            env.close()
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == expected
    assert result.stderr == ""


def test_full_episode_truncates_at_horizon_with_score(make) -> None:
    env = make(*CHEAP_TASK, image_size=16)
    _, info = env.reset(seed=0)
    assert info["episode_return"] == 0.0
    assert "score" not in info and "success" not in info
    rng = np.random.default_rng(0)
    total, steps = 0.0, 0
    truncated = False
    while not truncated:
        action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        steps += 1
        assert not terminated
        assert 0.0 <= reward <= 1.0
        assert info["episode_return"] == pytest.approx(total)
        assert "success" not in info
        if steps < HORIZON:
            assert not truncated and "score" not in info
        assert steps <= HORIZON
    assert steps == HORIZON
    assert info["discount"] == 1.0
    assert info["score"] == pytest.approx(total / 1000.0)
    assert 0.0 <= info["score"] <= 1.0
    # dm_control would silently start a new episode; this env asks for reset() instead.
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(env.action_space.shape, np.float32))
    env.reset(seed=1)
    env.step(np.zeros(env.action_space.shape, np.float32))


def test_spaces_and_observations(make) -> None:
    env = make("cheetah", "run")
    assert env.action_space.dtype == np.float32
    assert env.action_space.shape == (6,)
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    assert set(env.observation_space.spaces) == {"pixels"}
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    np.testing.assert_array_equal(env.render(), obs["pixels"])
    obs, *_ = env.step(env.action_space.sample())
    assert obs in env.observation_space
    assert env.metadata["render_fps"] == 100  # cheetah's control step is 10 ms
    assert DMCPixelEnv.metadata["render_fps"] == 30  # the class-level default is untouched


def test_camera_choice_renders_that_camera(make) -> None:
    side, back = make("walker", "stand"), make("walker", "stand", camera="back")
    assert side.valid_cameras == ("side", "back") and side.camera_names == ("side",)
    assert back.camera_name == "back" and back.camera_id == 1
    assert not np.array_equal(side.reset(seed=0)[0]["pixels"], back.reset(seed=0)[0]["pixels"])


def test_unnamed_cameras_get_invented_names_that_do_not_collide() -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_string(
        """
        <mujoco><worldbody>
          <camera pos="0 0 1"/><camera name="camera0" pos="0 0 2"/><camera name="top" pos="0 0 3"/>
          <geom type="sphere" size="0.1"/>
        </worldbody></mujoco>
        """
    )
    assert dmc.model_camera_names(model) == ["camera0_1", "camera0", "top"]


def test_check_env_passes(make) -> None:
    from gymnasium.utils.env_checker import check_env

    check_env(make("reacher", "easy"), skip_render_check=True)


def test_close_frees_the_renderer_and_the_physics(make) -> None:
    env = make("finger", "spin")
    env.reset(seed=0)
    assert env._camera is not None and env._camera._renderer is not None
    env.close()
    assert env._camera._renderer is None
    env.close()  # idempotent
    with pytest.raises(gym.error.ClosedEnvironmentError, match="closed"):
        env.reset(seed=0)


def test_an_env_left_open_prints_nothing_at_exit() -> None:
    script = textwrap.dedent(
        f"""
        import spark_gym
        from spark_gym.envs.dmc import DMCPixelEnv

        env = DMCPixelEnv("reacher", "easy", image_size={SIZE})
        env.reset(seed=0)
        env.step(env.action_space.sample())
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""


def test_step_before_reset_and_bad_actions(make) -> None:
    env = make("reacher", "easy")
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\), expected \(2,\)"):
        env.step(np.zeros(3, np.float32))


@pytest.mark.parametrize(
    ("domain", "task", "kwargs", "error", "match"),
    [
        ("walkr", "stand", {}, ValueError, r"domain='walkr' is not a .*Did you mean 'walker'"),
        ("walker", "stnd", {}, ValueError, r"task='stnd' is not a .*Did you mean 'stand'.*Valid: stand, walk, run"),
        ("walker-stand", "stand", {}, ValueError, r"domain='walker', task='stand'"),
        ("cartpole", "swingup-sparse", {}, ValueError, r"Did you mean 'swingup_sparse'"),
        ("dog", "walk", {}, ValueError, r"domain='dog' is not a domain of dm_control.suite.BENCHMARKING"),
        ("walker", "stand", {"camera": "front"}, ValueError, r"camera='front' is not a .*Valid: side, back"),
        ("walker", "stand", {"camera": 1}, TypeError, r"camera id 1 is camera='back'"),
        (3, "stand", {}, TypeError, r"domain=3 must be a str"),
        ("walker", "stand", {"image_size": 0}, ValueError, r"image_size=0"),
        ("walker", "stand", {"render_quality": "best"}, ValueError, r"render_quality='best'"),
    ],
    ids=[
        "domain",
        "task",
        "joined",
        "hyphen",
        "non-benchmark",
        "camera",
        "camera-id",
        "domain-type",
        "size",
        "quality",
    ],
)
def test_bad_input(domain, task, kwargs: dict, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        DMCPixelEnv(domain, task, **{"image_size": SIZE, **kwargs}).close()
