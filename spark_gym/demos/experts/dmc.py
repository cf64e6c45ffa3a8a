"""Learned DeepMind Control experts: SAC actors trained on states, run with numpy.

The weights of each task live in ``weights/dmc-<domain>-<task>.npz`` (the actor MLP only) beside a
``.json`` describing how they were trained; ``benchmarks/dmc_experts.py`` makes both. This module
imports neither torch nor stable-baselines3: the actor is a few matrix products.

- :class:`NumpyActor`: SB3's deterministic SAC actor, ``tanh(mu(relu(... relu(W0 s + b0))))``, rescaled
  from [-1, 1] to the action bounds.
- :class:`DMCStateEnv`: the env the experts are trained in, dm_control without rendering; its
  observation is the flat state, the vector ``SparkGym/DMC-*`` envs put in ``info["state"]``.
- :class:`DMCExpert`: the :class:`~spark_gym.demos.experts.base.Expert` of ``SparkGym/DMC-*`` envs.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ...envs.base import PixelTaskEnv
from ...envs.dmc import dm_seed
from ...errors import require
from .base import Expert

WEIGHTS_DIR = Path(__file__).parent / "weights"
TRAIN_COMMAND = "python benchmarks/dmc_experts.py --tasks {domain}-{task}"


def weights_name(domain: str, task: str) -> str:
    """The file stem of a task's weights, e.g. ``dmc-walker-stand``."""
    return f"dmc-{domain}-{task}"


def flat_state(observation: Mapping[str, Any], keys: Sequence[str]) -> np.ndarray:
    """dm_control's observation dict as float64 (k,), the arrays raveled and concatenated in ``keys`` order."""
    return np.concatenate([np.asarray(observation[key], np.float64).ravel() for key in keys])


class NumpyActor:
    """A deterministic SAC actor: ReLU MLP, a linear ``mu`` head, tanh, then the action bounds.

    Args:
        hidden: ``[(weight (out, in), bias (out,)), ...]`` of the hidden layers, input first.
        mu: ``(weight (m, hidden), bias (m,))`` of the mean head.
        low, high: action bounds, (m,).

    The math runs in float32, as SB3's torch policy does, so actions match its ``predict`` to ~1e-6.

    Example:
        >>> actor = NumpyActor.load(WEIGHTS_DIR / "dmc-walker-stand.npz")
        >>> actor(np.zeros(24)).shape
        (6,)
    """

    def __init__(
        self,
        hidden: Sequence[tuple[np.ndarray, np.ndarray]],
        mu: tuple[np.ndarray, np.ndarray],
        low: np.ndarray,
        high: np.ndarray,
    ) -> None:
        self.hidden = [(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in hidden]
        self.mu = (np.asarray(mu[0], np.float32), np.asarray(mu[1], np.float32))
        self.low = np.asarray(low, np.float32)
        self.high = np.asarray(high, np.float32)
        self.state_dim = int((self.hidden[0][0] if self.hidden else self.mu[0]).shape[1])

    @classmethod
    def load(cls, path: str | Path) -> NumpyActor:
        """Read an actor saved by :meth:`save`."""
        with np.load(path) as data:
            count = int(data["num_hidden"])
            hidden = [(data[f"hidden_{i}_weight"], data[f"hidden_{i}_bias"]) for i in range(count)]
            return cls(hidden, (data["mu_weight"], data["mu_bias"]), data["action_low"], data["action_high"])

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays :meth:`save` writes, by name."""
        out: dict[str, np.ndarray] = {"num_hidden": np.array(len(self.hidden))}
        for i, (w, b) in enumerate(self.hidden):
            out[f"hidden_{i}_weight"], out[f"hidden_{i}_bias"] = w, b
        out["mu_weight"], out["mu_bias"] = self.mu
        out["action_low"], out["action_high"] = self.low, self.high
        return out

    def save(self, path: str | Path) -> None:
        """Write the actor as a compressed ``.npz``."""
        np.savez_compressed(path, **self.arrays())

    def __call__(self, state: np.ndarray) -> np.ndarray:
        """Actions for states.

        Args:
            state: float (k,) or (B, k), the flat state.

        Returns:
            float32 (m,) or (B, m), within the action bounds.
        """
        x = np.asarray(state, np.float32)
        if x.shape[-1] != self.state_dim:
            raise ValueError(f"state has shape {x.shape}; this actor takes states of {self.state_dim} numbers")
        for w, b in self.hidden:
            x = np.maximum(x @ w.T + b, 0.0)
        squashed = np.tanh(x @ self.mu[0].T + self.mu[1])
        # SB3's unscale_action: [-1, 1] -> [low, high].
        return (self.low + 0.5 * (squashed + 1.0) * (self.high - self.low)).astype(np.float32)


class DMCStateEnv(gym.Env):
    """A dm_control suite task observed through its flat state, never rendered (for training experts).

    Observations are float64 (k,), dm_control's observation dict flattened in its spec's key order:
    the vector ``SparkGym/DMC-<domain>-<task>-v0`` puts in ``info["state"]``. Actions are float32 (m,)
    in dm_control's bounds. Episodes last 1000 control steps, then ``truncated=True``; ``info["score"]``
    at the last step is the return / 1000. ``reset(seed=s)`` reseeds ``task.random`` as the registered
    env does, so with the same seed and actions both envs visit the same states.

    Args:
        domain, task: a dm_control suite task, e.g. ``"walker"``, ``"stand"``.
        action_repeat: control steps each ``step`` holds its action for (its reward is their sum), so an
            episode is ``1000 / action_repeat`` calls; the common SAC/DrQ setting for cheetah (4), walker
            and finger (2), which trains those tasks in fewer updates.

    Example:
        >>> env = DMCStateEnv("walker", "stand")
        >>> obs, _ = env.reset(seed=0)
        >>> obs.shape
        (24,)
    """

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, domain: str, task: str, action_repeat: int = 1) -> None:
        require("dm_control", "dmc")
        from dm_control import suite

        if isinstance(action_repeat, bool) or not isinstance(action_repeat, int) or action_repeat < 1:
            raise ValueError(f"DMCStateEnv: action_repeat={action_repeat!r} must be an int >= 1")
        self.domain, self.task, self.action_repeat = domain, task, action_repeat
        self.dmc = suite.load(domain, task)
        spec = self.dmc.observation_spec()
        self.state_keys = tuple(spec)
        dim = sum(int(np.prod(spec[key].shape)) for key in self.state_keys)
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float64)
        action_spec = self.dmc.action_spec()
        low = np.broadcast_to(action_spec.minimum, action_spec.shape).astype(np.float32)
        high = np.broadcast_to(action_spec.maximum, action_spec.shape).astype(np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self._return = 0.0
        self._seeded = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self.dmc.task.random.seed(dm_seed(int(seed)))
        elif not self._seeded:
            self.dmc.task.random.seed(int(self.np_random.integers(2**32)))
        self._seeded = True
        self._return = 0.0
        return flat_state(self.dmc.reset().observation, self.state_keys), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = 0.0
        for _ in range(self.action_repeat):
            timestep = self.dmc.step(action)
            reward += float(timestep.reward)
            if timestep.last():
                break
        self._return += reward
        terminated = truncated = False
        info: dict[str, Any] = {}
        if timestep.last():
            terminated = timestep.discount == 0.0
            truncated = not terminated
            info["score"] = self._return / 1000.0
        return flat_state(timestep.observation, self.state_keys), reward, terminated, truncated, info

    def close(self) -> None:
        self.dmc.physics.free()


class DMCExpert(Expert):
    """The learned expert of a ``SparkGym/DMC-<domain>-<task>-v0`` env: a SAC actor on the flat state.

    The state is the env's latest ``info["state"]`` (``env.observed_state()``), as in training.
    An actor trained with an action repeat k (``"action_repeat"`` in its ``.json``) decides at control
    steps 0, k, 2k, ... of an episode (read from the physics clock) and holds that noiseless action in
    between, so it sees the states it was trained on (``act()`` adds fresh noise at every control step).

    Args:
        env: the unwrapped env (``gym.make("SparkGym/DMC-walker-stand-v0").unwrapped``).
        noise, seed: see :class:`~spark_gym.demos.experts.base.Expert`.
        weights_dir: folder holding ``dmc-<domain>-<task>.npz``; ``None`` uses the package's weights.

    Raises:
        FileNotFoundError: no weights for the task (the message names the training command).
        ValueError: the weights were trained on another state layout.

    Example:
        >>> env = gym.make("SparkGym/DMC-walker-stand-v0", image_size=64).unwrapped
        >>> expert = DMCExpert(env)
        >>> _ = env.reset(seed=0); expert.reset()
        >>> _ = env.step(expert.act())
    """

    def __init__(
        self,
        env: PixelTaskEnv,
        *,
        noise: float = 0.0,
        seed: int | None = None,
        weights_dir: str | Path | None = None,
    ) -> None:
        super().__init__(env, noise=noise, seed=seed)
        if getattr(env, "suite", None) != "DeepMind Control":
            raise TypeError(f"DMCExpert: env is a {type(env).__name__}; pass an unwrapped SparkGym/DMC-* env")
        domain, task = env.domain, env.task
        folder = WEIGHTS_DIR if weights_dir is None else Path(weights_dir)
        path = folder / f"{weights_name(domain, task)}.npz"
        if not path.is_file():
            raise FileNotFoundError(
                f"DMCExpert: no expert weights for DMC {domain}-{task} ({path} does not exist); train them with "
                f"`{TRAIN_COMMAND.format(domain=domain, task=task)}`"
            )
        meta_path = path.with_suffix(".json")
        self.meta: dict[str, Any] = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        keys = self.meta.get("state_keys")
        if keys is not None and tuple(keys) != tuple(env.state_keys):
            raise ValueError(f"DMCExpert: {path} was trained on state keys {keys}, the env has {env.state_keys}")
        self.actor = NumpyActor.load(path)
        if self.actor.state_dim != env.state_dim:
            raise ValueError(f"DMCExpert: {path} takes {self.actor.state_dim}-d states, the env's are {env.state_dim}")
        self.action_repeat = int(self.meta.get("action_repeat", 1))
        self._held: tuple[int, np.ndarray] | None = None  # (decision step, action)

    def reset(self) -> None:
        self._held = None

    def control_step(self) -> int:
        """Control steps elapsed in the current episode, from the physics clock."""
        dmc = self.env.dmc
        return round(float(dmc.physics.data.time) / dmc.control_timestep())

    def state(self) -> np.ndarray:
        """The env's latest flat state, float64 (k,): its latest ``info["state"]``, the vector the actor was
        trained on (recomputing it from the physics after a render gives other touch readings)."""
        return self.env.observed_state()

    def expert_action(self) -> np.ndarray:
        """The actor's deterministic action, float32 (m,) (held over ``action_repeat`` control steps)."""
        step = self.control_step()
        decision = step - step % self.action_repeat
        if self._held is None or self._held[0] != decision:
            self._held = (decision, self.actor(self.state()))
        return self._held[1]
