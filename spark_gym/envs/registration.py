"""The flat list of registered ids. Nothing here imports a simulator: each suite module keeps its
task names, cameras and horizons as plain constants and imports its simulator only when an env is made."""

from __future__ import annotations

from dataclasses import dataclass

from gymnasium.envs.registration import register, registry

from . import dmc, kitchen
from . import metaworld as mw

NAMESPACE = "SparkGym"


@dataclass(frozen=True)
class EnvInfo:
    """What a registered id gives, for listings (``spark-gym envs``) and the README."""

    env_id: str
    suite: str
    observation: str
    proprio_dim: int
    camera: str
    horizon: int
    paper: bool


ENV_IDS: list[str] = []
ENV_TABLE: list[EnvInfo] = []


def _add(info: EnvInfo, entry_point: str, kwargs: dict) -> None:
    ENV_IDS.append(info.env_id)
    ENV_TABLE.append(info)
    if info.env_id not in registry:
        register(id=info.env_id, entry_point=entry_point, max_episode_steps=info.horizon, kwargs=kwargs)


def register_envs() -> None:
    """Register every ``SparkGym/*`` id (idempotent)."""
    if ENV_IDS:
        return
    for task in mw.TASKS:
        info = EnvInfo(
            f"{NAMESPACE}/Metaworld-{task}-v0",
            "Meta-World",
            "pixels, proprio",
            mw.PROPRIO_DIM,
            mw.DEFAULT_CAMERA,
            mw.HORIZON,
            task in mw.PAPER_TASKS,
        )
        _add(info, "spark_gym.envs.metaworld:MetaworldPixelEnv", {"task": task})
    for task in kitchen.TASKS:
        info = EnvInfo(
            f"{NAMESPACE}/Kitchen-{task}-v0",
            "Kitchen",
            "pixels, proprio",
            kitchen.PROPRIO_DIM,
            kitchen.DEFAULT_CAMERA,
            kitchen.HORIZONS[task],
            True,
        )
        _add(info, "spark_gym.envs.kitchen:KitchenPixelEnv", {"task": task})
    for domain, task in dmc.TASKS:
        name = f"{domain}-{task}".replace("_", "-")
        info = EnvInfo(
            f"{NAMESPACE}/DMC-{name}-v0",
            "DMC",
            "pixels (state in info)",
            0,
            "camera 0",
            dmc.HORIZON,
            (domain, task) in dmc.PAPER_TASKS,
        )
        _add(info, "spark_gym.envs.dmc:DMCPixelEnv", {"domain": domain, "task": task})


register_envs()
