"""Online evaluation of a BC policy: seeded rollouts in a vector env, one batched encoder forward per step.

The loop calls a :class:`~spark_gym.bc.agent.BCAgent` only. Feature agents see the observations of
:class:`~spark_gym.wrappers.SparkVectorObservationWrapper` (the same pipeline the training inputs were built with);
oracle-state agents see ``info["state"]``, the simulator's low-dimensional state, with rendering switched off.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .agent import BCAgent
from .protocols import BCProtocol

if TYPE_CHECKING:
    from spark_gym.envs import EvalVectorization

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


def evaluate_agent(
    agent: BCAgent,
    *,
    episodes: int,
    num_envs: int = 5,
    horizon: int | None = None,
    vectorization: EvalVectorization = "sync",
    workers: int | None = None,
) -> EvalResult:
    """Roll ``agent`` out for ``episodes`` seeded episodes (seeds ``EVAL_SEED_BASE + i``), ``num_envs`` at a time.

    The loop only calls the agent: ``reset()`` at each batch's start, then ``select_action(obs, info)`` per step,
    in the envs ``agent.make_envs`` builds (one batched encoder forward per step, in this process).

    Args:
        agent: the policy and its settings.
        episodes: rollouts to run.
        num_envs: envs stepped together.
        horizon: steps per episode (default: the env's ``max_episode_steps``).
        vectorization: ``"sync"`` (default: every env in this process), ``"async"`` (one spawned process per env,
            at most ``workers`` stepping at once, each on its share of the cores' threads) or ``"auto"`` (async for
            a pixel agent when two envs can step at once and the evaluation has at least 200 vector steps, else
            sync; :func:`spark_gym.envs.vector.resolve_vectorization`). ``auto`` is the default of studies, the
            paper tables and ``spark-gym bc``; here sync is, because a spawned worker re-runs the top level of the
            calling script, so async needs ``if __name__ == "__main__":`` around the call (as gymnasium's and SB3's
            subprocess vector envs do, which are not their defaults either). The episodes are the same either way; only
            the time differs. Measured on a quiet 2-core CPU (benchmarks/eval_speed.py, 10 envs x 200 steps, 64 px,
            ``vit-mini-sim`` features, 1 torch thread here, 2 async envs stepping at once with 1 thread each), sync
            against async per vector step: Meta-World assembly 165 vs 113 ms (wall 1.26x faster async), Kitchen
            micro-open 582 vs 326 ms (1.66x), DMC walker-walk 76 vs 60 ms (1.03x); an oracle-state agent renders
            nothing and async's round trips made it 0.34x as fast. Under other jobs' load async lost its lead.
        workers: async only: envs stepping at once (default: one per core).

    Raises:
        ValueError: an unknown ``vectorization``.
    """
    from spark_gym.processes import check_not_bootstrapping

    check_not_bootstrapping("evaluate_agent")
    from spark_gym.envs.vector import EVAL_VECTORIZATIONS, check_vectorization, resolve_vectorization

    check_vectorization(vectorization, "evaluate_agent: vectorization", EVAL_VECTORIZATIONS)
    num_envs = max(1, min(num_envs, episodes))
    if horizon is None:
        import gymnasium as gym

        import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids)

        horizon = agent.config.env_kwargs.get("max_episode_steps") or gym.spec(agent.config.env_id).max_episode_steps
    steps = math.ceil(episodes / num_envs) * (horizon or 0)
    mode = resolve_vectorization(vectorization, pixels=agent.config.inputs != "oracle-state", vector_steps=steps,
                                 workers=workers)  # fmt: skip
    envs = agent.make_envs(num_envs, vectorization=mode, workers=workers)
    records: list[dict[str, Any]] = []
    try:
        for start in range(0, episodes, num_envs):
            seeds = [EVAL_SEED_BASE + start + j for j in range(num_envs)]
            obs, info = envs.reset(seed=seeds)
            agent.reset()
            count = min(num_envs, episodes - start)
            records += _rollout(agent, envs, obs, info, horizon)[:count]
            for j, record in enumerate(records[-count:]):
                record["seed"] = seeds[j]
    finally:
        envs.close()
    return _summarise(records)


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
    """Deprecated: build a :class:`BCAgent` and call :func:`evaluate_agent` (this does exactly that)."""
    warnings.warn("evaluate(policy, ...) is deprecated; use evaluate_agent(BCAgent...)", DeprecationWarning, 2)
    assert policy.action_dim == action_dim * protocol.chunk
    agent = BCAgent.create(policy, env_id=env_id, env_kwargs=env_kwargs, encoder=encoder, chunk=protocol.chunk,
                           pipeline={**protocol.pipeline_options(), "dtype": dtype},
                           action_space=action_space_of(env_id, env_kwargs))  # fmt: skip
    episodes = protocol.eval_episodes if episodes is None else episodes
    return evaluate_agent(agent, episodes=episodes, num_envs=num_envs, horizon=protocol.horizon)


def action_space_of(env_id: str, env_kwargs: dict[str, Any]) -> Any:
    """The task's action space (one env made and closed)."""
    import gymnasium as gym

    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids)

    env = gym.make(env_id, **env_kwargs)
    try:
        return env.action_space
    finally:
        env.close()


def _rollout(agent: BCAgent, envs: Any, obs: Any, info: dict[str, Any], horizon: int) -> list[dict[str, Any]]:
    num = envs.num_envs
    has_success = "success" in info
    any_success = np.zeros(num, bool)
    last_success = np.zeros(num, bool)
    returns = np.zeros(num)
    score = np.full(num, np.nan)
    alive = np.ones(num, bool)
    for _ in range(horizon):
        obs, reward, terminated, truncated, info = envs.step(agent.select_action(obs, info))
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
