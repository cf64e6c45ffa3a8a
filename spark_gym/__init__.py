"""spark-gym: pretrained vision encoders as compact features for robot control.

Importing this package has no side effect beyond one import hook: it loads neither torch, gymnasium nor a
simulator, and leaves ``MUJOCO_GL`` alone. The parts live in subpackages that import their dependencies when used:

- ``spark_gym.encoders``: one contract for every vision backbone (``load_encoder``).
- ``spark_gym.wrappers``: ``FeaturePipeline`` and the wrappers over it.
- ``spark_gym.envs``: the registered ``SparkGym/*`` pixel tasks. Registration is that module's import; it happens
  by itself as soon as gymnasium is imported, whichever of ``spark_gym`` and ``gymnasium`` came first, so
  ``import spark_gym; gym.make("SparkGym/...")`` works (and ``import spark_gym.trainer`` stays free of gymnasium).
"""

from __future__ import annotations

import wrapt

from .version import __version__


def _register_envs(gymnasium: object) -> None:
    from . import envs  # noqa: F401  (registers the SparkGym/* ids, sets MUJOCO_GL's default)


# Gymnasium 1.x has no plugin entry points; a post-import hook is the lazy equivalent (runs at once when gymnasium
# is already imported).
wrapt.register_post_import_hook(_register_envs, "gymnasium")

__all__ = ["__version__"]
