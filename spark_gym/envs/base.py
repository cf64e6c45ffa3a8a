"""``PixelTaskEnv``: what every registered suite shares (spaces, cameras, rendering, validation).

A suite subclass builds its simulator and says how to reset, step, read proprioception and score
success; this base turns that into ``Dict(pixels=uint8 (S, S, 3)[, proprio=float32 (k,)])``
observations rendered by :class:`~spark_gym.envs.rendering.Camera`.
"""

from __future__ import annotations

import abc
import difflib
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .rendering import RENDER_QUALITIES, Camera


def unknown_name(kind: str, name: str, valid: list[str] | tuple[str, ...], argument: str) -> ValueError:
    close = difflib.get_close_matches(name, valid, n=3, cutoff=0.5)
    hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return ValueError(f"{argument}={name!r} is not a {kind}.{hint} Valid: {', '.join(valid)}")


class PixelTaskEnv(gym.Env, abc.ABC):
    """Base of the registered pixel tasks.

    Subclasses set ``suite``, implement the ``_sim_*`` hooks and call ``_setup`` once the simulator
    exists. Observations: ``{"pixels": uint8 (S, S, 3), "proprio": float32 (k,)}`` (no ``proprio``
    when ``proprio_dim`` is 0). ``render()`` returns the latest frame.

    Args:
        image_size: frame side, pixels (> 0).
        camera: camera name; ``None`` picks the suite's protocol camera.
        render_quality: ``"fast"`` (no shadows or reflections; default) or ``"full"``.
        render_mode: only ``"rgb_array"``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 30}
    suite: ClassVar[str] = ""

    def __init__(
        self,
        *,
        image_size: int = 224,
        camera: str | None = None,
        render_quality: str = "fast",
        render_mode: str | None = "rgb_array",
    ) -> None:
        name = type(self).__name__
        if isinstance(image_size, bool) or not isinstance(image_size, (int, np.integer)) or image_size <= 0:
            raise ValueError(f"{name}: image_size={image_size!r} must be a positive int (pixels, e.g. 224)")
        if render_quality not in RENDER_QUALITIES:
            raise ValueError(
                f"{name}: render_quality={render_quality!r} is unknown; use 'fast' (no shadows or reflections) "
                "or 'full' (the simulator's own look)"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"{name}: render_mode={render_mode!r} is not supported; use 'rgb_array' or None")
        self.image_size = int(image_size)
        self.render_quality = render_quality
        self.render_mode = render_mode
        self._requested_camera = camera
        self._frame: np.ndarray | None = None
        self._camera: Camera | None = None

    # -- hooks for the suites ------------------------------------------------------------------
    @abc.abstractmethod
    def _sim_reset(self, seed: int | None, options: dict[str, Any] | None) -> dict[str, Any]:
        """Reset the simulator (seeded when ``seed`` is given); return the info dict."""

    @abc.abstractmethod
    def _sim_step(self, action: np.ndarray) -> tuple[float, bool, bool, dict[str, Any]]:
        """Advance one control step: (reward, terminated, truncated, info)."""

    def _sim_proprio(self) -> np.ndarray:
        """The proprioceptive vector, float32 (k,)."""
        return np.zeros(0, np.float32)

    @abc.abstractmethod
    def _sim_model_data(self) -> tuple[Any, Any]:
        """(mujoco.MjModel, mujoco.MjData) to render."""

    # -- set-up --------------------------------------------------------------------------------
    def _setup(
        self,
        *,
        cameras: list[str],
        default_camera: str,
        action_space: spaces.Box,
        proprio_dim: int,
        flipped: tuple[str, ...] = (),
        views: dict[str, int | dict[str, Any]] | None = None,
    ) -> None:
        """Resolve the camera, build the spaces. Call once the simulator exists.

        Args:
            cameras: valid camera names.
            default_camera: the protocol's camera.
            action_space: the env's action space.
            proprio_dim: length of ``proprio`` (0: no proprio key).
            flipped: cameras whose frames are rotated by 180 degrees.
            views: how a camera name renders when not by that name: a model camera id (for cameras
                without a name), or a free-camera placement (see ``Camera``).
        """
        camera = default_camera if self._requested_camera is None else self._requested_camera
        if camera not in cameras:
            raise unknown_name(f"{self.suite} camera", str(camera), cameras, "camera")
        self.camera_name = camera
        model, _ = self._sim_model_data()
        view = (views or {}).get(camera, camera)
        self._camera = Camera(model, view, self.image_size, self.render_quality, flip=camera in flipped)
        pixels = spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        parts: dict[str, spaces.Space] = {"pixels": pixels}
        if proprio_dim:
            parts["proprio"] = spaces.Box(-np.inf, np.inf, (proprio_dim,), np.float32)
        self.observation_space = spaces.Dict(parts)
        self.action_space = action_space

    # -- gymnasium API -------------------------------------------------------------------------
    def _observation(self) -> dict[str, np.ndarray]:
        assert self._camera is not None
        _, data = self._sim_model_data()
        self._frame = self._camera.render(data)
        obs = {"pixels": self._frame}
        if "proprio" in self.observation_space.spaces:
            obs["proprio"] = np.asarray(self._sim_proprio(), dtype=np.float32)
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        info = self._sim_reset(seed, options)
        return self._observation(), info

    def step(self, action: Any):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"{type(self).__name__}: action has shape {action.shape}, expected {self.action_space.shape}"
            )
        reward, terminated, truncated, info = self._sim_step(action)
        return self._observation(), float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._frame is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        return self._frame

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
        super().close()
