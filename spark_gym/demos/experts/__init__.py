"""Expert demonstrators for the registered tasks: ``make_expert(env)`` picks the suite's expert."""

from __future__ import annotations

from ...envs.base import PixelTaskEnv
from .base import Expert

__all__ = ["Expert", "make_expert"]


def make_expert(env: PixelTaskEnv, *, noise: float = 0.0, seed: int | None = None) -> Expert:
    """The expert for ``env`` (unwrapped), by suite: Meta-World scripted policies, Kitchen scripted
    controllers, DMC learned policies.

    Raises:
        ValueError: the suite or task has no expert.
    """
    suite = getattr(env, "suite", None)
    if suite == "Meta-World":
        from .metaworld import MetaworldExpert as cls
    elif suite == "Kitchen":
        from .kitchen import KitchenExpert as cls
    elif suite == "DeepMind Control":
        from .dmc import DMCExpert as cls
    else:
        raise ValueError(
            f"no expert for {type(env).__name__} (suite {suite!r}): experts cover Meta-World, Kitchen and DMC"
        )
    return cls(env, noise=noise, seed=seed)
