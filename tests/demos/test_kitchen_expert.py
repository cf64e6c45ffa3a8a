"""``spark_gym.demos.experts.kitchen``: the scripted Kitchen experts on the real registered envs (no mocks)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.demos.experts import make_expert
from spark_gym.demos.experts.kitchen import DEMO_NOISE, KitchenExpert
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
    check_solves(make(task), task, seeds=(0, 1, 2))


def test_tracks_r3m_velocity_range():
    # The tracker reads the env's action scale: noiseless, light-on succeeds under R3M's 2 pi rad/s range in the
    # steps it needs under the default 2 rad/s (measured: 42-46 of 10 seeds either way).
    from spark_gym.envs.kitchen import R3M_VELOCITY_RANGE

    env = gym.make("SparkGym/Kitchen-light-on-v0", image_size=SIZE, velocity_range=R3M_VELOCITY_RANGE)
    try:
        env.unwrapped.render_pixels = False
        assert env.unwrapped.kitchen.robot_env.act_rng[0] == pytest.approx(2 * np.pi)
        successes, actions = rollout(env, KitchenExpert(env.unwrapped), seed=0, steps=60)
        assert successes.index(True) < 55 and np.abs(actions[:, :7]).max() < 1  # not saturated at 2 pi
    finally:
        env.close()


def test_make_expert_picks_kitchen(make):
    env = make("sdoor-open")
    expert = make_expert(env.unwrapped, noise=0.05, seed=3)
    assert isinstance(expert, KitchenExpert) and expert.noise == 0.05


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
