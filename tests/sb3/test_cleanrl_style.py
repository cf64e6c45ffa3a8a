"""cleanrl's loops on SparkGym features: ``ppo_continuous_action.py``'s env stack (gymnasium 1.x spelling) above the
wrapper with its clipped-surrogate update, and ``sac_continuous_action.py``'s replay loop on SB3's ReplayBuffer (the
buffer cleanrl itself imports). A few hundred steps each: the point is that the stacks compose, not learning."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from spark_gym.wrappers import SparkObservationWrapper

pytestmark = [pytest.mark.sim, pytest.mark.slow]

TASK = "SparkGym/Metaworld-reach-v0"
FEATURES = 64 + 4  # vit-micro-random's CLS + Meta-World's proprioception


def make_env(seed: int, gamma: float = 0.99):
    """cleanrl's ``make_env`` for continuous PPO, with the Spark wrapper first."""

    def thunk() -> gym.Env:
        env = SparkObservationWrapper(gym.make(TASK, image_size=32, max_episode_steps=40), encoder="vit-micro-random")
        env = gym.wrappers.FlattenObservation(env)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        env = gym.wrappers.TransformReward(env, lambda reward: float(np.clip(reward, -10, 10)))
        env.action_space.seed(seed)
        return env

    return thunk


class Agent(nn.Module):
    """cleanrl's continuous-action actor-critic (two 64-unit tanh layers, a state-independent log std)."""

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.critic = nn.Sequential(nn.Linear(obs_dim, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, 1))
        self.actor_mean = nn.Sequential(
            nn.Linear(obs_dim, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, act_dim)
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        mean = self.actor_mean(x)
        dist = torch.distributions.Normal(mean, self.actor_logstd.expand_as(mean).exp())
        action = dist.sample() if action is None else action
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x)


def test_cleanrl_ppo_stack_and_update_on_spark_features():
    torch.manual_seed(0)
    envs = gym.vector.SyncVectorEnv([make_env(i) for i in range(2)], autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    assert envs.single_observation_space.shape == (FEATURES,)
    agent = Agent(FEATURES, int(np.prod(envs.single_action_space.shape)))
    optimizer = torch.optim.Adam(agent.parameters(), lr=3e-4, eps=1e-5)
    steps, obs_rows, act_rows, logp_rows, rew_rows, episodes = 100, [], [], [], [], 0
    obs, _ = envs.reset(seed=1)
    for _ in range(steps):
        with torch.no_grad():
            action, logprob, _, _ = agent.get_action_and_value(torch.as_tensor(obs))
        obs_rows.append(torch.as_tensor(obs))
        act_rows.append(action)
        logp_rows.append(logprob)
        obs, reward, _, _, infos = envs.step(action.numpy())
        rew_rows.append(torch.as_tensor(reward, dtype=torch.float32))
        episodes += int(infos.get("_episode", np.zeros(2, bool)).sum())
    envs.close()
    assert episodes == 4  # 100 steps of 40-step episodes (plus autoreset steps) in 2 envs: RecordEpisodeStatistics
    b_obs, b_act, b_logp = torch.cat(obs_rows), torch.cat(act_rows), torch.cat(logp_rows)
    returns = torch.stack(rew_rows).flip(0).cumsum(0).flip(0).reshape(-1)  # undiscounted reward-to-go
    assert torch.isfinite(b_obs).all() and b_obs.abs().max() <= 10  # NormalizeObservation, then the clip
    _, newlogp, entropy, value = agent.get_action_and_value(b_obs, b_act)
    ratio = (newlogp - b_logp).exp()
    advantages = returns - value.squeeze(1).detach()
    pg_loss = torch.max(-advantages * ratio, -advantages * ratio.clamp(0.8, 1.2)).mean()
    ent_coef = 0.0  # cleanrl's default for continuous PPO
    loss = pg_loss + 0.5 * ((value.squeeze(1) - returns) ** 2).mean() - ent_coef * entropy.mean()
    optimizer.zero_grad()
    loss.backward()
    assert torch.allclose(ratio, torch.ones_like(ratio), atol=1e-5)  # same policy that collected the batch
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in agent.parameters())
    optimizer.step()


def test_cleanrl_sac_replay_loop_on_spark_features():
    from stable_baselines3.common.buffers import ReplayBuffer

    def thunk() -> gym.Env:
        env = SparkObservationWrapper(gym.make(TASK, image_size=32, max_episode_steps=30), encoder="vit-micro-random")
        return gym.wrappers.RecordEpisodeStatistics(env)

    envs = gym.vector.SyncVectorEnv([thunk], autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    envs.single_observation_space.dtype = np.float32  # as cleanrl's SAC does
    rb = ReplayBuffer(
        64, envs.single_observation_space, envs.single_action_space, "cpu", handle_timeout_termination=False
    )
    obs, _ = envs.reset(seed=0)
    for _ in range(70):
        actions = np.array([envs.single_action_space.sample() for _ in range(envs.num_envs)])
        next_obs, rewards, terminations, _, infos = envs.step(actions)
        real_next_obs = next_obs.copy()  # cleanrl's loop, as written (its final_observation swap is gymnasium 0.29's)
        rb.add(obs, real_next_obs, actions, rewards, terminations, infos)
        obs = next_obs
    envs.close()
    batch = rb.sample(32)
    assert batch.observations.shape == (32, FEATURES) and batch.actions.shape == (32, 4)
    assert rb.full and torch.isfinite(batch.next_observations).all()
    # The observations in the buffer are features of real frames: they vary over a rollout.
    assert batch.observations[:, :64].std(0).mean() > 0
