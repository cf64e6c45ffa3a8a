"""spark-gym: pretrained vision encoders as compact features for robot control.

Importing this package is cheap: it loads neither torch nor a simulator. The heavy parts live in
subpackages that import their dependencies when used:

- ``spark_gym.encoders``: one contract for every vision backbone (``load_encoder``).
- ``spark_gym.wrappers``: ``SparkObservationWrapper`` / ``SparkVectorObservationWrapper``.
- ``spark_gym.envs``: the registered ``SparkGym/*`` pixel tasks (registered by this import; the
  simulators load when an env is made).
"""

from __future__ import annotations

import os

__version__ = "0.1.0"

# MuJoCo picks its GL backend when it is first imported; headless machines need EGL (or OSMesa).
# Respect an explicit choice by the user.
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from . import envs  # noqa: F401  (registers the SparkGym/* ids; after MUJOCO_GL is set)

__all__ = ["__version__"]
