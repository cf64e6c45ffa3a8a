"""The flat list of registered ids. Nothing here imports a simulator: each suite module keeps its
task names and horizons as plain constants and imports its simulator only when an env is made."""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from .metaworld import HORIZON as MW_HORIZON
from .metaworld import TASKS as MW_TASKS

NAMESPACE = "SparkGym"
ENV_IDS: list[str] = []


def _add(env_id: str, entry_point: str, max_episode_steps: int, kwargs: dict) -> None:
    ENV_IDS.append(env_id)
    if env_id not in registry:
        register(id=env_id, entry_point=entry_point, max_episode_steps=max_episode_steps, kwargs=kwargs)


def register_envs() -> None:
    """Register every ``SparkGym/*`` id (idempotent)."""
    if ENV_IDS:
        return
    for task in MW_TASKS:
        _add(
            f"{NAMESPACE}/Metaworld-{task}-v0", "spark_gym.envs.metaworld:MetaworldPixelEnv", MW_HORIZON, {"task": task}
        )


register_envs()
