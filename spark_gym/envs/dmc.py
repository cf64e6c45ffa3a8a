"""DeepMind Control (dm-control 1.0.28) pixel tasks: ``SparkGym/DMC-<domain>-<task>-v0``.

Every task of ``dm_control.suite.BENCHMARKING`` (domain and task names as dm_control spells them,
e.g. ``SparkGym/DMC-ball_in_cup-catch-v0``), the paper's five among them.

- Simulator: ``dm_control.suite.load`` stepped directly, not through shimmy's
  ``DmControlCompatibilityV0``. Of what shimmy adds (spec-to-space conversion, ``discount`` to
  terminated/truncated, reseeding ``task.random``, rendering through dm_control's own GL context)
  this env needs only the two small mappings, which are done here; pixels come from our own
  :class:`~spark_gym.envs.rendering.Camera` on ``physics.model.ptr`` / ``physics.data.ptr``.
- Cameras: every camera of the domain's model, by name; the default is camera id 0 (CortexBench's
  choice: ``side`` for walker and cheetah, ``fixed`` for reacher, ``cam0`` for finger).
- Observations: pixels only. ``info["state"]`` holds dm_control's observation dict flattened to
  float64 (k,) in the task's own key order (``env.state_keys``; the order of dm_control's
  ``flat_observation``), e.g. walker: orientations (14), height (1), velocity (9).
- Episodes: 1000 control steps, no action repeat (dm_control's own time limit; CortexBench's
  episode length), then ``truncated=True``. Suite tasks never terminate early.
- Score: ``info["score"]`` = episode return / 1000 (CortexBench's normalisation; rewards are in
  [0, 1] per step, so scores are in [0, 1]), only at the last step of an episode. Every step carries
  the running return in ``info["episode_return"]``. There is no ``info["success"]``: DMC defines none.
- Seeding: ``reset(seed=s)`` with ``0 <= s < 2**32`` reseeds ``task.random`` exactly as
  ``suite.load(..., task_kwargs={"random": s})`` does, so episodes match dm_control's own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..errors import require
from .base import PixelTaskEnv, unknown_name

# Kept here, not read from dm_control, so registering the ids imports no simulator;
# tests/envs checks it against dm_control.suite.BENCHMARKING.
TASKS: tuple[tuple[str, str], ...] = (
    ("acrobot", "swingup"), ("acrobot", "swingup_sparse"), ("ball_in_cup", "catch"), ("cartpole", "balance"),
    ("cartpole", "balance_sparse"), ("cartpole", "swingup"), ("cartpole", "swingup_sparse"), ("cheetah", "run"),
    ("finger", "spin"), ("finger", "turn_easy"), ("finger", "turn_hard"), ("fish", "upright"), ("fish", "swim"),
    ("hopper", "stand"), ("hopper", "hop"), ("humanoid", "stand"), ("humanoid", "walk"), ("humanoid", "run"),
    ("manipulator", "bring_ball"), ("pendulum", "swingup"), ("point_mass", "easy"), ("reacher", "easy"),
    ("reacher", "hard"), ("swimmer", "swimmer6"), ("swimmer", "swimmer15"), ("walker", "stand"), ("walker", "walk"),
    ("walker", "run"),
)  # fmt: skip
PAPER_TASKS: tuple[tuple[str, str], ...] = (
    ("walker", "stand"),
    ("walker", "walk"),
    ("reacher", "easy"),
    ("cheetah", "run"),
    ("finger", "spin"),
)
DOMAINS: tuple[str, ...] = tuple(dict.fromkeys(domain for domain, _ in TASKS))
HORIZON = 1000
# CortexBench's normalisation: the most a 1000-step episode of [0, 1] rewards can earn.
SCORE_SCALE = 1000.0
_MT19937_SEED_LIMIT = 2**32


def dm_seed(seed: int) -> int | list[int]:
    """A gymnasium seed as ``RandomState.seed`` takes it.

    Seeds below 2**32 pass through unchanged (what ``task_kwargs={"random": seed}`` does); larger
    ones, which ``RandomState`` rejects as ints, become their 32-bit words (MT19937's array seeding).
    """
    if seed < _MT19937_SEED_LIMIT:
        return seed
    words = []
    while seed:
        seed, word = divmod(seed, _MT19937_SEED_LIMIT)
        words.append(word)
    return words


def model_camera_names(model: Any) -> list[str]:
    """The names of a model's cameras by id, inventing ``camera<i>`` for any camera without one.

    Args:
        model: a ``mujoco.MjModel``.

    Returns:
        ``model.ncam`` distinct names; entry ``i`` is camera id ``i``.
    """
    import mujoco

    raw = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) or "" for i in range(model.ncam)]
    names: list[str] = []
    for i, name in enumerate(raw):
        if not name:
            # An invented name must not shadow a real one (a model may name another camera "camera1").
            name, suffix = f"camera{i}", 0
            while name in raw or name in names:
                suffix += 1
                name = f"camera{i}_{suffix}"
        names.append(name)
    return names


class DMCPixelEnv(PixelTaskEnv):
    """A DeepMind Control suite task observed from a camera.

    Observations are ``{"pixels": uint8 (S, S, 3)}``; actions are float32 (m,) in dm_control's
    action bounds (all [-1, 1]); rewards are dm_control's, in [0, 1] per step. ``info`` holds
    ``state`` (float64 (k,), see ``state_keys``), ``episode_return`` (float, the sum of rewards so
    far) and ``discount`` (dm_control's, 1.0 throughout); the last step adds ``score`` (float,
    episode return / 1000).

    Args:
        domain: a dm_control suite domain, e.g. ``"walker"`` (see ``TASKS``).
        task: a task of that domain, e.g. ``"stand"``.
        image_size, render_quality, render_mode: see :class:`PixelTaskEnv`.
        camera: a camera name of the domain's model (``valid_cameras``); ``None`` picks camera id 0.
        cameras: several of them, observed together (see :class:`PixelTaskEnv`); not with ``camera``.

    Attributes:
        valid_cameras: tuple[str, ...], the valid ``camera`` values; entry ``i`` is camera id ``i``.
        camera_names: tuple[str, ...], the observed cameras (see :class:`PixelTaskEnv`).
        camera_id: int, the id of the camera ``render()`` shows (the first observed one).
        state_keys: tuple[str, ...], dm_control's observation keys in the order ``info["state"]`` uses.
        state_slices: dict[str, slice], where each key lies in ``info["state"]``.
        control_timestep: float, seconds per control step.

    Example:
        >>> env = gym.make("SparkGym/DMC-walker-stand-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs["pixels"].shape, info["state"].shape
        ((224, 224, 3), (24,))
    """

    suite = "DeepMind Control"

    def __init__(
        self,
        domain: str,
        task: str,
        *,
        image_size: int = 224,
        camera: str | None = None,
        cameras: Sequence[str] | None = None,
        render_quality: str = "fast",
        render_mode: str | None = "rgb_array",
    ) -> None:
        super().__init__(image_size=image_size, camera=camera, cameras=cameras, render_quality=render_quality,
                         render_mode=render_mode)  # fmt: skip
        self._check_task(domain, task)
        require("dm_control", "dmc")
        from dm_control import suite

        self.domain = domain
        self.task = task
        self.dmc = suite.load(domain, task)
        self._timestep: Any = None
        self._episode_return = 0.0
        self._seeded = False
        self._closed = False
        try:
            physics = self.dmc.physics
            names = model_camera_names(physics.model.ptr)
            if not names:
                raise ValueError(f"domain={domain!r}: its model has no camera to render from")
            if camera is not None and not isinstance(camera, str):
                # Checked after loading so the message can name the cameras (an id is a common slip).
                is_id = isinstance(camera, (int, np.integer)) and not isinstance(camera, bool)
                hint = f"; camera id {camera} is camera={names[camera]!r}" if is_id and 0 <= camera < len(names) else ""
                raise TypeError(
                    f"camera={camera!r} must be a camera name (str) or None{hint}. Valid: {', '.join(names)}"
                )
            if camera is not None and camera not in names:
                raise unknown_name(f"{domain} camera", camera, names, "camera")
            self.control_timestep = float(self.dmc.control_timestep())
            # Instance-level: the frame rate differs by domain (walker 40 Hz, cheetah 100 Hz).
            self.metadata = {**self.metadata, "render_fps": round(1.0 / self.control_timestep)}
            spec = self.dmc.observation_spec()
            self.state_keys = tuple(spec)
            sizes = [int(np.prod(spec[key].shape)) for key in self.state_keys]
            offsets = [0, *np.cumsum(sizes).tolist()]
            self.state_slices = {key: slice(offsets[i], offsets[i + 1]) for i, key in enumerate(self.state_keys)}
            self.state_dim = int(offsets[-1])
            action_spec = self.dmc.action_spec()
            low = np.broadcast_to(action_spec.minimum, action_spec.shape).astype(np.float32)
            high = np.broadcast_to(action_spec.maximum, action_spec.shape).astype(np.float32)
            self._setup(
                cameras=names,
                default_camera=names[0],
                action_space=spaces.Box(low, high, dtype=np.float32),
                proprio_dim=0,
                # Render by id, not by name, so a camera without a name (given an invented one) renders too.
                views=dict(zip(names, range(len(names)), strict=True)),
            )
        except Exception:
            self.dmc.physics.free()
            raise
        self.camera_id = names.index(self.camera_name)

    @staticmethod
    def _check_task(domain: Any, task: Any) -> None:
        for argument, value in (("domain", domain), ("task", task)):
            if not isinstance(value, str):
                raise TypeError(f"{argument}={value!r} must be a str, e.g. domain='walker', task='stand'")
        if domain not in DOMAINS:
            if "-" in domain:
                head, _, tail = domain.partition("-")
                if (head, tail.replace("-", "_")) in TASKS:
                    raise ValueError(
                        f"domain={domain!r}: pass the domain and the task apart, "
                        f"domain={head!r}, task={tail.replace('-', '_')!r}"
                    )
            raise unknown_name("domain of dm_control.suite.BENCHMARKING", domain, DOMAINS, "domain")
        tasks = [t for d, t in TASKS if d == domain]
        if task not in tasks:
            raise unknown_name(f"{domain} task of dm_control.suite.BENCHMARKING", task, tasks, "task")

    def observed_state(self) -> np.ndarray:
        """The latest ``info["state"]`` (float64 (k,)): dm_control's observation as the last reset or step made it.

        Recomputing it from the physics later is not the same for touch sensors (finger): rendering runs
        ``mj_forward``, which recomputes contact forces, and with them ``sensordata``, at the current state.
        """
        if self._timestep is None:
            raise RuntimeError("observed_state: call reset() first")
        return self._flat_state(self._timestep.observation)

    def _flat_state(self, observation: Any) -> np.ndarray:
        # Keys by the spec's order, not the dict's, so the layout is the one state_keys documents.
        return np.concatenate([np.asarray(observation[key], np.float64).ravel() for key in self.state_keys])

    def _sim_model_data(self) -> tuple[Any, Any]:
        physics = self.dmc.physics
        return physics.model.ptr, physics.data.ptr

    def _check_open(self) -> None:
        if self._closed:
            # The native model and data are freed; touching them would crash the interpreter.
            raise gym.error.ClosedEnvironmentError(f"{type(self).__name__}: the env is closed; make a new one")

    def _sim_reset(self, seed: int | None, options: dict[str, Any] | None) -> dict[str, Any]:
        self._check_open()
        # dm_control draws every initial state from task.random, a RandomState made once at load;
        # reseeding it in place restarts that stream, so a later reset(seed=s) equals a fresh load.
        if seed is not None:
            self.dmc.task.random.seed(dm_seed(int(seed)))
            self._seeded = True
        elif not self._seeded:
            self.dmc.task.random.seed(int(self.np_random.integers(_MT19937_SEED_LIMIT)))
            self._seeded = True
        self._timestep = self.dmc.reset()
        self._episode_return = 0.0
        return {"state": self._flat_state(self._timestep.observation), "episode_return": 0.0}

    def _sim_step(self, action: np.ndarray) -> tuple[float, bool, bool, dict[str, Any]]:
        self._check_open()
        if self._timestep is None or self._timestep.last():
            # dm_control would silently start a new episode here; a gymnasium env must not.
            raise gym.error.ResetNeeded(
                f"{type(self).__name__}: the episode has ended (or never started); call reset() before step()"
            )
        self._timestep = timestep = self.dmc.step(action)
        reward = float(timestep.reward)
        self._episode_return += reward
        info: dict[str, Any] = {
            "state": self._flat_state(timestep.observation),
            "episode_return": self._episode_return,
            "discount": float(timestep.discount),
        }
        terminated = truncated = False
        if timestep.last():
            # dm_env's convention: a last step with discount 0 is a terminal state, otherwise a time limit.
            terminated = timestep.discount == 0.0
            truncated = not terminated
            info["score"] = self._episode_return / SCORE_SCALE
        return reward, terminated, truncated, info

    def close(self) -> None:
        super().close()
        if not self._closed:
            # Frees MuJoCo's native model and data; the renderer using them is already closed.
            self.dmc.physics.free()
            self._closed = True
