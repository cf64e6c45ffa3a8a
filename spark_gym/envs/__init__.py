"""Registered pixel tasks: ``gym.make("SparkGym/<Suite>-<task>-v0")``.

Importing ``spark_gym`` registers every id (string entry points; no simulator is imported until an
env is made). See ``spark_gym.envs.registration`` for the list.
"""

from __future__ import annotations

from .registration import ENV_IDS, register_envs

__all__ = ["ENV_IDS", "register_envs"]
