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
    from spark_gym.envs import Vectorization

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
    vectorization: Vectorization = "sync",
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
        vectorization: ``"sync"`` (default: every env in this process) or ``"async"`` (one spawned process per
            env, at most ``workers`` stepping at once, each on its share of the cores' threads). The episodes are the
            same either way; only the time differs. Sync is the default because async was not faster where it was
            measured (benchmarks/eval_speed.py, benchmarks/results/eval_speed.md: a 2-core CPU rendering in
            software (llvmpipe), shared with other jobs; 10 envs x 200 steps, 64 px, ``vit-mini-sim`` features, 1
            torch thread in the parent, 2 async envs stepping at once with 1 thread each). Sync against async, ms
            per vector step and wall s: Meta-World assembly 202 vs 220 ms, 49 vs 68 s; Kitchen micro-open 648 vs
            704 ms, 153 vs 177 s; DMC walker-walk 99 vs 77 ms, 25 vs 24 s; an oracle-state agent 7 vs 9 ms, 3 vs
            9 s. Earlier runs under heavier load spread both ways (Kitchen 1251 vs 666 ms once, DMC 94 vs 140 ms),
            never giving async a steady lead, while its process start per env always costs (build and reset 21 vs
            8 s on Meta-World, 2-3 s more to close). With two cores the parent's encoder and llvmpipe's own threads
            already keep the machine busy, and workers add round trips. Machines with more cores should gain (not
            measured): pass ``"async"`` there and rerun the benchmark.
        workers: async only: envs stepping at once (default: one per core).

    Raises:
        ValueError: an unknown ``vectorization``.
    """
    from spark_gym.envs.vector import check_vectorization

    check_vectorization(vectorization, "evaluate_agent: vectorization")
    num_envs = max(1, min(num_envs, episodes))
    envs = agent.make_envs(num_envs, vectorization=vectorization, workers=workers)
    records: list[dict[str, Any]] = []
    try:
        horizon = horizon or envs.unwrapped.get_attr("spec")[0].max_episode_steps  # the sub-envs' TimeLimit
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
