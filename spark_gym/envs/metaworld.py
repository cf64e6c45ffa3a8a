"""Meta-World (metaworld 3.1.1) pixel tasks: ``SparkGym/Metaworld-<task>-v0`` for every v3 task.

- Goals are re-drawn from the task's own reset space at every reset, seeded by ``reset(seed=...)``
  (CortexBench's protocol; Meta-World's MT1 instead freezes one of 50 variants per task).
- Cameras: every v3 camera, upright (the corner cameras render upside down and are rotated by 180
  degrees), plus ``top_cap2``: CortexBench's camera, added to the model at load (a camera aimed at
  the ``tablelink`` body from (0, 0.9, 0.6); adding it leaves the dynamics bit-identical). It is the
  default camera for every task.
- Observations: pixels and ``proprio`` = the first 4 state dims (hand xyz, gripper opening).
  ``info["state"]`` holds the full 39-d state with the goal visible (for scripted experts);
  ``info["success"]`` is a bool.
- Episodes: 500 steps (Meta-World's ``max_path_length``), then ``truncated``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from ..errors import require
from .base import PixelTaskEnv, unknown_name

# Kept here, not read from metaworld, so registering the ids imports no simulator;
# tests/envs checks it against metaworld.env_dict.ALL_V3_ENVIRONMENTS.
TASKS = (
    "assembly", "basketball", "bin-picking", "box-close", "button-press-topdown", "button-press-topdown-wall",
    "button-press", "button-press-wall", "coffee-button", "coffee-pull", "coffee-push", "dial-turn", "disassemble",
    "door-close", "door-lock", "door-open", "door-unlock", "hand-insert", "drawer-close", "drawer-open",
    "faucet-open", "faucet-close", "hammer", "handle-press-side", "handle-press", "handle-pull-side", "handle-pull",
    "lever-pull", "pick-place-wall", "pick-out-of-hole", "pick-place", "plate-slide", "plate-slide-side",
    "plate-slide-back", "plate-slide-back-side", "peg-insert-side", "peg-unplug-side", "soccer", "stick-push",
    "stick-pull", "push", "push-wall", "push-back", "reach", "reach-wall", "shelf-place", "sweep-into", "sweep",
    "window-open", "window-close",
)  # fmt: skip
PAPER_TASKS = ("assembly", "bin-picking", "button-press-topdown", "drawer-open", "hammer")
NATIVE_CAMERAS = ("corner", "corner2", "corner3", "corner4", "topview", "behindGripper", "gripperPOV")
FLIPPED_CAMERAS = ("corner", "corner2", "corner3", "corner4")
CAMERAS = ("top_cap2", *NATIVE_CAMERAS)
DEFAULT_CAMERA = "top_cap2"
HORIZON = 500
PROPRIO_DIM = 4


def _initialize_with_top_cap2(self: Any) -> tuple[Any, Any]:
    """``MujocoEnv._initialize_simulation`` with CortexBench's ``top_cap2`` camera added to the model."""
    import mujoco

    spec = mujoco.MjSpec.from_file(self.fullpath)
    spec.worldbody.add_camera(
        name="top_cap2", mode=mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY, targetbody="tablelink", pos=[0.0, 0.9, 0.6]
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    return model, data


_SUBCLASSES: dict[type, type] = {}


def _sawyer_class(base: type) -> type:
    if base not in _SUBCLASSES:
        overrides = {"_initialize_simulation": _initialize_with_top_cap2}
        _SUBCLASSES[base] = type(f"Spark{base.__name__}", (base,), overrides)
    return _SUBCLASSES[base]


class MetaworldPixelEnv(PixelTaskEnv):
    """A Meta-World v3 task observed from a camera.

    Args:
        task: a v3 task name without the version, e.g. ``"assembly"`` (see ``TASKS``).
        image_size, camera, cameras, render_quality, render_mode: see :class:`PixelTaskEnv`; cameras are
            ``CAMERAS`` (default ``"top_cap2"``).

    Example:
        >>> env = gym.make("SparkGym/Metaworld-assembly-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs["pixels"].shape, obs["proprio"].shape
        ((224, 224, 3), (4,))
    """

    suite = "Meta-World"

    def __init__(
        self,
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
        if task not in TASKS:
            hint = task.removesuffix("-v3").removesuffix("-v2")
            if hint in TASKS:
                raise ValueError(f"task={task!r}: pass the task name without its version, task={hint!r}")
            raise unknown_name("Meta-World v3 task", task, TASKS, "task")
        if camera is not None and camera not in CAMERAS:
            raise unknown_name("Meta-World camera", camera, CAMERAS, "camera")
        require("metaworld", "metaworld")
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS

        self.task = task
        self.sawyer = _sawyer_class(ALL_V3_ENVIRONMENTS[f"{task}-v3"])(render_mode=None)
        # What MT1's set_task does, without freezing the goal: every reset draws a new one from np_random.
        self.sawyer._set_task_called = True
        self.sawyer._freeze_rand_vec = False
        self.sawyer.seeded_rand_vec = True
        if self.sawyer._partially_observable:
            # The state in info carries the goal (scripted experts need it); the pixels are unaffected.
            self.sawyer._partially_observable = False
            self.sawyer.__dict__.pop("sawyer_observation_space", None)  # cached; depends on observability
        self._state = np.zeros(39)
        self._seeded = False
        low, high = self.sawyer.action_space.low, self.sawyer.action_space.high
        self._setup(
            cameras=list(CAMERAS),
            default_camera=DEFAULT_CAMERA,
            action_space=spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32),
            proprio_dim=PROPRIO_DIM,
            flipped=FLIPPED_CAMERAS,
        )

    def _sim_model_data(self) -> tuple[Any, Any]:
        return self.sawyer.model, self.sawyer.data

    def _sim_proprio(self) -> np.ndarray:
        return self._state[:PROPRIO_DIM]

    def _sim_reset(self, seed: int | None, options: dict[str, Any] | None) -> dict[str, Any]:
        if seed is not None or not self._seeded:
            self.sawyer.seed(int(self.np_random.integers(2**31 - 1)))
            self._seeded = True
        state, _ = self.sawyer.reset()
        self._state = state
        return {"success": False, "state": state.copy()}

    def _sim_step(self, action: np.ndarray) -> tuple[float, bool, bool, dict[str, Any]]:
        state, reward, _, truncated, info = self.sawyer.step(action)
        self._state = state
        info = dict(info)
        info["success"] = bool(info.get("success", 0.0))
        info["state"] = state.copy()
        return float(reward), False, bool(truncated), info

    def close(self) -> None:
        super().close()
        self.sawyer.close()
