"""Meta-World experts: the scripted policies that ship with metaworld 3.1.1 (``metaworld.policies``).

Each v3 task ``<task>-v3`` maps to its policy class through ``metaworld.policies.ENV_POLICY_MAP``; in
metaworld 3.1.1 every one of the 50 v3 tasks has one. A policy reads the 39-d state (hand xyz, gripper,
two object poses, the same 18 dims of the previous step, goal xyz) and returns a 4-d action (hand
displacement xyz, gripper effort). :class:`~spark_gym.envs.metaworld.MetaworldPixelEnv` keeps the goal in
that state (``info["state"]``) for exactly this, while its pixels and ``proprio`` stay as the protocol has
them.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ...envs.base import PixelTaskEnv
from ...errors import require
from .base import Expert


def policy_tasks() -> tuple[str, ...]:
    """The Meta-World v3 tasks (names without ``-v3``) that have a scripted policy in the installed metaworld."""
    require("metaworld", "metaworld")
    from metaworld.policies import ENV_POLICY_MAP

    return tuple(sorted(name.removesuffix("-v3") for name in ENV_POLICY_MAP))


def policy_for(task: str) -> Any:
    """A new scripted policy for ``task`` (a v3 task name without ``-v3``, e.g. ``"assembly"``).

    Raises:
        ValueError: metaworld has no scripted policy for that task.
    """
    require("metaworld", "metaworld")
    from metaworld.policies import ENV_POLICY_MAP

    cls = ENV_POLICY_MAP.get(f"{task}-v3")
    if cls is None:
        import metaworld

        raise ValueError(
            f"task={task!r} has no scripted policy in metaworld {getattr(metaworld, '__version__', '')} "
            f"(metaworld.policies.ENV_POLICY_MAP has no {task + '-v3'!r}), so spark-gym has no Meta-World expert "
            f"for it. Tasks with one: {', '.join(policy_tasks())}"
        )
    return cls()


class MetaworldExpert(Expert):
    """Meta-World's own scripted policy for the env's task, fed the env's 39-d state.

    Args:
        env: an unwrapped :class:`~spark_gym.envs.metaworld.MetaworldPixelEnv`.
        noise, seed: see :class:`~spark_gym.demos.experts.base.Expert`.

    Raises:
        TypeError: ``env`` is not a Meta-World env.
        ValueError: the task has no scripted policy.

    Example:
        >>> env = gym.make("SparkGym/Metaworld-drawer-open-v0", image_size=64)
        >>> expert = MetaworldExpert(env.unwrapped)
        >>> obs, info = env.reset(seed=0)
        >>> expert.reset()
        >>> obs, reward, terminated, truncated, info = env.step(expert.act())
    """

    def __init__(self, env: PixelTaskEnv, *, noise: float = 0.0, seed: int | None = None) -> None:
        super().__init__(env, noise=noise, seed=seed)
        from ...envs.metaworld import MetaworldPixelEnv

        if not isinstance(env, MetaworldPixelEnv):
            raise TypeError(
                f"MetaworldExpert: env is a {type(env).__name__}; it drives a MetaworldPixelEnv "
                "(gym.make('SparkGym/Metaworld-<task>-v0').unwrapped); use make_expert(env) for other suites"
            )
        self.task = env.task
        self.policy = policy_for(env.task)

    def expert_action(self) -> np.ndarray:
        """The policy's action for the env's current 39-d state, float32 (4,)."""
        state = self.env._state  # the full state with the goal, as info["state"] carries it
        with warnings.catch_warnings():
            # metaworld.policies.move warns whenever a gain saturates the action, which is routine.
            warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
            action = self.policy.get_action(np.asarray(state, dtype=np.float64))
        return np.asarray(action, dtype=np.float32)
