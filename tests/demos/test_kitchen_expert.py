"""``spark_gym.demos.experts.kitchen``: the scripted Kitchen experts on the real registered envs (no mocks)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.demos.experts import make_expert
from spark_gym.demos.experts.kitchen import DEMO_NOISE, KitchenExpert, Scene, height_first
from spark_gym.envs.kitchen import HORIZONS

pytest.importorskip("gymnasium_robotics")
pytestmark = pytest.mark.sim
SIZE = 32  # pixels are not rendered in rollouts (render_pixels=False); success is scored on the state


@pytest.fixture
def make() -> Iterator[Callable[[str], gym.Env]]:
    """Registered envs (TimeLimit at the task's horizon) that skip rendering; all closed at the end."""
    made: list[gym.Env] = []

    def _make(task: str) -> gym.Env:
        env = gym.make(f"SparkGym/Kitchen-{task}-v0", image_size=SIZE)
        env.unwrapped.render_pixels = False
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


def rollout(env: gym.Env, expert: KitchenExpert, seed: int, steps: int | None = None) -> tuple[list[bool], np.ndarray]:
    """An episode (to the horizon, or ``steps`` steps): the per-step ``info["success"]`` and the actions, float32
    (T, 9)."""
    env.reset(seed=seed)
    expert.reset()
    successes, actions = [], []
    truncated = False
    while not truncated and len(actions) != steps:
        action = expert.act()
        _, _, terminated, truncated, info = env.step(action)
        assert not terminated
        successes.append(info["success"])
        actions.append(action)
    return successes, np.stack(actions)


def check_solves(env: gym.Env, task: str, seeds: tuple[int, ...]) -> None:
    for seed in seeds:
        expert = make_expert(env.unwrapped, noise=DEMO_NOISE, seed=seed)
        successes, actions = rollout(env, expert, seed)
        assert len(successes) == HORIZONS[task]
        assert actions.dtype == np.float32 and actions.shape == (HORIZONS[task], 9)
        assert np.all(np.abs(actions) <= 1.0)
        # Scored as the demos and evaluations are: success at the horizon's last step.
        first = successes.index(True) + 1 if any(successes) else None
        assert successes[-1], f"{task} seed {seed}: no success at the last step (first success: {first})"


def test_light_on_solves(make):
    check_solves(make("light-on"), "light-on", seeds=(0, 1))


@pytest.mark.slow
@pytest.mark.parametrize("task", ["knob1-on", "sdoor-open", "micro-open", "ldoor-open"])
def test_task_solves(make, task):
    # Seeds whose desk move leaves every task's grasp point inside the end-effector site's reach
    # (benchmarks/results/kitchen_reach.md: seed 0 puts both handles out of it, seed 3 the left door's).
    check_solves(make(task), task, seeds=(1, 2, 4))


@pytest.mark.parametrize("velocity_range", [2.0, 2 * np.pi])
def test_tracks_either_velocity_range(velocity_range):
    # The tracker reads the env's action scale: noiseless, light-on succeeds under FrankaKitchen-v1's 2 rad/s
    # and under R3M's 2 pi (the default) in about the same steps (measured: success at step 42-46 on seeds 0-9 either
    # way).
    env = gym.make("SparkGym/Kitchen-light-on-v0", image_size=SIZE, velocity_range=velocity_range)
    try:
        env.unwrapped.render_pixels = False
        assert env.unwrapped.kitchen.robot_env.act_rng[0] == pytest.approx(velocity_range)
        successes, actions = rollout(env, KitchenExpert(env.unwrapped), seed=0, steps=60)
        assert successes.index(True) < 55
        if velocity_range > 2:
            assert np.abs(actions[:, :7]).max() < 1  # the same joint speeds are smaller actions: none saturated
    finally:
        env.close()


def test_noise_is_the_same_joint_velocity_under_either_range():
    # The expert's noise is in FrankaKitchen-v1's action units (1 = 2 rad/s): under R3M's 2 pi range the same
    # seed adds the same rad/s of jitter, noise x 2 / (2 pi) action units.
    from spark_gym.envs.kitchen import R3M_VELOCITY_RANGE

    jitter = {}
    for velocity_range in (2.0, R3M_VELOCITY_RANGE):
        env = gym.make("SparkGym/Kitchen-light-on-v0", image_size=SIZE, velocity_range=velocity_range)
        try:
            env.unwrapped.render_pixels = False
            env.reset(seed=0)
            expert = KitchenExpert(env.unwrapped, noise=DEMO_NOISE, seed=3)
            noisy = expert.act().astype(np.float64)
            expert.reset()  # the same state and leg: the noiseless action the noise was added to
            clean = expert.expert_action().astype(np.float64)
            # rad/s (m/s for a finger); NaN where the action was clipped (saturated joints and fingers)
            inside = np.abs(clean) < 1 - 4 * DEMO_NOISE
            jitter[velocity_range] = np.where(inside, (noisy - clean) * velocity_range, np.nan)
            assert expert.noise == DEMO_NOISE and expert.noise_scale == pytest.approx(2.0 / velocity_range)
        finally:
            env.close()
    both = ~np.isnan(jitter[2.0]) & ~np.isnan(jitter[R3M_VELOCITY_RANGE])
    assert both.sum() >= 3
    np.testing.assert_allclose(jitter[R3M_VELOCITY_RANGE][both], jitter[2.0][both], rtol=1e-5, atol=1e-6)
    assert np.abs(jitter[2.0][both]).max() > 0.05  # noise was drawn


def test_noise_set_after_construction_keeps_its_units():
    # The corpus sets ``expert.noise`` on a built expert: it must still be read in FrankaKitchen-v1's units.
    env = gym.make("SparkGym/Kitchen-light-on-v0", image_size=SIZE)
    try:
        env.unwrapped.render_pixels = False
        env.reset(seed=0)
        built = KitchenExpert(env.unwrapped, noise=DEMO_NOISE, seed=3).act()
        later = KitchenExpert(env.unwrapped, seed=3)
        later.noise = DEMO_NOISE
        clean = KitchenExpert(env.unwrapped).act()
        np.testing.assert_array_equal(later.act(), built)
        assert not np.array_equal(built, clean)
    finally:
        env.close()


def test_height_first_amplifies_only_the_height_error(make):
    env = make("light-on")
    env.reset(seed=3)
    scene = Scene(env.unwrapped)
    hand = scene.hand()
    offset = np.array([0.10, -0.05, 0.02])  # m: 10 cm right, 5 cm nearer, 2 cm above the hand
    target = height_first(lambda s: s.hand() + offset, gain=3.0)(scene)
    np.testing.assert_allclose(target - hand, [0.10, -0.05, 0.08], atol=1e-12)  # 2 cm x (1 + 3) above
    below = height_first(lambda s: s.hand() - offset, gain=3.0)(scene)
    np.testing.assert_allclose(below - hand, [-0.10, 0.05, -0.08], atol=1e-12)


def test_make_expert_picks_kitchen(make):
    env = make("sdoor-open")
    expert = make_expert(env.unwrapped, noise=0.05, seed=3)
    # In FrankaKitchen-v1's action units (1 = 2 rad/s), rescaled to the env's default 2 pi range.
    assert isinstance(expert, KitchenExpert)
    assert expert.noise * expert.noise_scale == pytest.approx(0.05 * 2 / (2 * np.pi))


def test_noiseless_is_deterministic(make):
    env = make("light-on")
    _, actions = rollout(env, KitchenExpert(env.unwrapped), seed=4, steps=30)
    _, again = rollout(env, KitchenExpert(env.unwrapped), seed=4, steps=30)
    _, other_env_seed = rollout(env, KitchenExpert(env.unwrapped), seed=5, steps=30)
    np.testing.assert_array_equal(actions, again)
    assert not np.array_equal(actions, other_env_seed)  # the reset noise moves the arm's start
    # The noise is drawn from the expert's own seed: same seeds, same episode; another noise seed, another one.
    _, noisy = rollout(env, KitchenExpert(env.unwrapped, noise=0.1, seed=7), seed=4, steps=30)
    _, noisy_again = rollout(env, KitchenExpert(env.unwrapped, noise=0.1, seed=7), seed=4, steps=30)
    _, other = rollout(env, KitchenExpert(env.unwrapped, noise=0.1, seed=8), seed=4, steps=30)
    np.testing.assert_array_equal(noisy, noisy_again)
    assert not np.array_equal(noisy, other) and not np.array_equal(noisy, actions)


def test_invalid_input(make):
    env = make("light-on")
    with pytest.raises(TypeError, match=r"KitchenExpert: env is a TimeLimit; pass the unwrapped registered env"):
        KitchenExpert(env)
    with pytest.raises(ValueError, match=r"KitchenExpert: noise=-0\.1 must be a finite number >= 0"):
        KitchenExpert(env.unwrapped, noise=-0.1)
    with pytest.raises(ValueError, match=r"KitchenExpert: noise=nan must be a finite number >= 0"):
        KitchenExpert(env.unwrapped, noise=float("nan"))


def test_rejects_other_suites():
    pytest.importorskip("dm_control")
    env = gym.make("SparkGym/DMC-reacher-easy-v0", image_size=SIZE)
    try:
        with pytest.raises(TypeError, match=r"KitchenExpert: env is a DMCPixelEnv; pass an unwrapped Kitchen env"):
            KitchenExpert(env.unwrapped)
    finally:
        env.close()
