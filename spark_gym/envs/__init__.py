"""Registered pixel tasks: ``gym.make("SparkGym/<Suite>-<task>-v0")``.

Importing this module registers every id (string entry points; no simulator is imported until an env is made);
``import spark_gym`` arranges that import for when gymnasium loads. See ``spark_gym.envs.registration`` for the
list, and ``make_vector_env`` for sync or async vector envs of them. It also sets ``MUJOCO_GL``'s default to EGL
before any simulator loads (an explicit choice is kept).
"""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when it is first imported; headless machines need EGL (or OSMesa).
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from .registration import ENV_IDS, register_envs
from .vector import EVAL_VECTORIZATIONS, VECTORIZATIONS, EvalVectorization, Vectorization, make_vector_env

__all__ = [
    "ENV_IDS",
    "EVAL_VECTORIZATIONS",
    "VECTORIZATIONS",
    "EvalVectorization",
    "Vectorization",
    "make_vector_env",
    "register_envs",
]
