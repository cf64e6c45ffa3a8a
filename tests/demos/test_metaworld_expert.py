"""Meta-World's scripted experts (``spark_gym.demos.experts.metaworld``) on the real simulator."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.demos.collect import expert_episode
from spark_gym.demos.experts import make_expert
from spark_gym.demos.experts.metaworld import MetaworldExpert, policy_for, policy_tasks
from spark_gym.envs.metaworld import PAPER_TASKS, TASKS

pytestmark = pytest.mark.sim
SEEDS = (0, 1, 2)


@pytest.fixture
def make():
    envs: list = []

    def _make(task: str, **kwargs):
        env = gym.make(f"SparkGym/Metaworld-{task}-v0", image_size=16, **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


def test_every_v3_task_has_a_policy():
    assert sorted(policy_tasks()) == sorted(TASKS)


def test_a_task_without_a_policy_gets_a_clear_error():
    with pytest.raises(ValueError, match=r"task='reach-v9' has no scripted policy in metaworld.*Tasks with one: "):
        policy_for("reach-v9")


def test_make_expert_picks_it_and_its_actions_fit_the_space(make):
    env = make("drawer-open")
    expert = make_expert(env.unwrapped, noise=0.1, seed=0)
    assert isinstance(expert, MetaworldExpert) and expert.task == "drawer-open"
    env.reset(seed=0)
    expert.reset()
    for _ in range(3):
        action = expert.act()
        assert action.dtype == np.float32 and action.shape == (4,) and env.action_space.contains(action)
        env.step(action)
    with pytest.raises(TypeError, match="MetaworldExpert: env is a TimeLimit"):
        MetaworldExpert(env)


def test_it_refuses_other_suites():
    env = gym.make("SparkGym/DMC-cartpole-balance-v0", image_size=16)
    try:
        with pytest.raises(TypeError, match="it drives a MetaworldPixelEnv"):
            MetaworldExpert(env.unwrapped)
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", PAPER_TASKS)
def test_the_paper_tasks_succeed_on_seeded_episodes(make, task):
    env = make(task)
    expert = make_expert(env.unwrapped)
    for seed in SEEDS:
        episode = expert_episode(env, expert, seed)
        assert episode.length == 500 and episode.truncated
        assert episode.success, f"{task} seed {seed}: no success at the final step"
