"""Online evaluation of a BC policy: seeded rollouts in a vector env, one batched encoder forward per step.

Pixel policies see the observations of :class:`~spark_gym.wrappers.SparkVectorObservationWrapper` (the same
history and proprio the training inputs were built with); oracle policies see ``info["state"]``, the simulator's
low-dimensional state, with rendering switched off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .protocols import BCProtocol

EVAL_SEED_BASE = 10_000


@dataclass
class EvalResult:
    """One evaluation.

    Attributes:
        success_last: share of episodes successful at their final step (None without success flags).
        success_any: share successful at some step (None without success flags).
        score: mean normalised score (DMC: return / 1000), else None.
        episodes: rollouts run.
        per_episode: one dict per rollout: seed, success_last, success_any, score, return.
    """

    success_last: float | None
    success_any: float | None
    score: float | None
    episodes: int
    per_episode: list[dict[str, Any]] = field(default_factory=list)

    def metric(self, criterion: str) -> float:
        """The protocol's number: success at the last step, at any step, or the score."""
        value = {"last": self.success_last, "any": self.success_any, "score": self.score}[criterion]
        if value is None:
            raise ValueError(f"criterion {criterion!r} does not apply to this env (no success flags or no score)")
        return value


def make_eval_envs(env_id: str, env_kwargs: dict[str, Any], num_envs: int, *, oracle: bool) -> Any:
    import gymnasium as gym

    import spark_gym  # noqa: F401  (registers the ids)

    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync", **env_kwargs)
    if oracle:
        for env in envs.envs:
            env.unwrapped.render_pixels = False  # the oracle never looks at pixels: skip the renderer
    return envs


def evaluate(
    policy: torch.nn.Module,
    *,
    env_id: str,
    env_kwargs: dict[str, Any],
    protocol: BCProtocol,
    encoder: Any = None,
    episodes: int | None = None,
    num_envs: int = 5,
    action_dim: int,
    dtype: str = "float32",
) -> EvalResult:
    """Roll ``policy`` out for ``episodes`` (default ``protocol.eval_episodes``) seeded episodes.

    Args:
        policy: maps (B, F) inputs to (B, chunk * A) actions; put in eval mode here.
        env_id, env_kwargs: the registered env and its ``gym.make`` keyword arguments.
        protocol: history, proprio, chunking, horizon and criterion.
        encoder: a loaded ``SparkEncoder`` for pixel policies; ``None`` for an oracle-state policy.
        num_envs: envs stepped together (one batched encoder forward per step).
        action_dim: A.
        dtype: encoder compute dtype.
    """
    from spark_gym.wrappers import SparkVectorObservationWrapper

    episodes = protocol.eval_episodes if episodes is None else episodes
    oracle = encoder is None
    num_envs = max(1, min(num_envs, episodes))
    envs = make_eval_envs(env_id, env_kwargs, num_envs, oracle=oracle)
    horizon = protocol.horizon or envs.envs[0].spec.max_episode_steps
    if not oracle:
        envs = SparkVectorObservationWrapper(envs, encoder=encoder, **{**protocol.pipeline_options(), "dtype": dtype})
    space = envs.single_action_space
    policy.eval()
    records: list[dict[str, Any]] = []
    try:
        for start in range(0, episodes, num_envs):
            seeds = [EVAL_SEED_BASE + start + j for j in range(num_envs)]
            obs, info = envs.reset(seed=seeds)
            count = min(num_envs, episodes - start)
            records += _rollout(policy, envs, obs, info, horizon, protocol.chunk, action_dim, space, oracle)[:count]
            for j, record in enumerate(records[-count:]):
                record["seed"] = seeds[j]
    finally:
        envs.close()
    return _summarise(records)


def _rollout(policy, envs, obs, info, horizon, chunk, action_dim, space, oracle) -> list[dict[str, Any]]:
    num = envs.num_envs
    has_success = "success" in info
    any_success = np.zeros(num, bool)
    last_success = np.zeros(num, bool)
    returns = np.zeros(num)
    score = np.full(num, np.nan)
    alive = np.ones(num, bool)
    queue: np.ndarray | None = None
    for t in range(horizon):
        if queue is None or t % chunk == 0:
            inputs = info["state"] if oracle else obs
            with torch.no_grad():
                out = policy(torch.as_tensor(np.asarray(inputs), dtype=torch.float32))
            queue = out.numpy().reshape(num, chunk, action_dim)
        action = np.clip(queue[:, t % chunk], space.low, space.high).astype(np.float32)
        obs, reward, terminated, truncated, info = envs.step(action)
        returns += np.where(alive, reward, 0.0)
        if has_success:
            success = np.asarray(info["success"], bool)
            any_success |= success & alive
            last_success = np.where(alive, success, last_success)
        if "score" in info:
            score = np.where(alive, np.asarray(info["score"], float), score)
        alive &= ~(np.asarray(terminated) | np.asarray(truncated))
        if not alive.any():
            break
    return [
        {
            "success_last": bool(last_success[j]) if has_success else None,
            "success_any": bool(any_success[j]) if has_success else None,
            "score": None if math.isnan(score[j]) else float(score[j]),
            "return": float(returns[j]),
        }
        for j in range(num)
    ]


def _summarise(records: list[dict[str, Any]]) -> EvalResult:
    def mean(key: str) -> float | None:
        values = [r[key] for r in records if r[key] is not None]
        return float(np.mean(values)) if values and len(values) == len(records) else None

    return EvalResult(mean("success_last"), mean("success_any"), mean("score"), len(records), records)
