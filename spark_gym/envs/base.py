"""``PixelTaskEnv``: what every registered suite shares (spaces, cameras, rendering, validation).

A suite subclass builds its simulator and says how to reset, step, read proprioception and score
success; this base turns that into ``Dict(pixels=uint8 (S, S, 3)[, proprio=float32 (k,)])``
observations rendered by :class:`~spark_gym.envs.rendering.Camera`, or, with ``cameras=[...]``, one
``pixels/<camera>`` entry per camera (``pixel_key``).
"""

from __future__ import annotations

import abc
import difflib
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .rendering import RENDER_QUALITIES, Camera

# Model parameters that tasks change per episode (and that frames or dynamics depend on); see get_model_state.
MODEL_STATE_FIELDS = (
    "body_pos", "body_quat", "geom_pos", "geom_quat", "geom_size", "geom_rgba", "site_pos", "site_quat",
    "site_size", "site_rgba", "cam_pos", "cam_quat", "light_pos", "light_dir", "mat_rgba", "dof_damping", "eq_data",
)  # fmt: skip


MAX_IMAGE_SIZE = 4096  # px: a 4096 px frame is 48 MiB, and every step renders one (and MuJoCo's offscreen buffer)


def check_size(owner: str, argument: str, value: Any) -> None:
    """A frame side must be an int in [1, MAX_IMAGE_SIZE]: ``ValueError`` naming ``argument`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{owner}: {argument}={value!r} must be a positive int (pixels, e.g. 224)")
    if value > MAX_IMAGE_SIZE:
        raise ValueError(
            f"{owner}: {argument}={value} is above {MAX_IMAGE_SIZE} px: each frame would take "
            f"{value * value * 3 / 2**20:.0f} MiB and every step renders one; encoders run at 224-518 px"
        )


def unknown_name(kind: str, name: str, valid: list[str] | tuple[str, ...], argument: str) -> ValueError:
    close = difflib.get_close_matches(name, valid, n=3, cutoff=0.5)
    hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return ValueError(f"{argument}={name!r} is not a {kind}.{hint} Valid: {', '.join(valid)}")


PIXELS_KEY = "pixels"


def pixel_key(camera: str) -> str:
    """The observation key of ``camera``'s frames in an env made with ``cameras=[...]``: ``"pixels/<camera>"``."""
    return f"{PIXELS_KEY}/{camera}"


def check_cameras(owner: str, camera: Any, cameras: Any) -> tuple[str, ...] | None:
    """``cameras`` as a tuple of distinct names (``None`` when not given); ``TypeError``/``ValueError`` naming it.

    Whether each name is one of the env's cameras is checked once the simulator exists (``PixelTaskEnv._setup``).

    Raises:
        ValueError: both ``camera`` and ``cameras`` given, an empty ``cameras`` or a camera named twice.
        TypeError: ``cameras`` is a str (or not a sequence), or one of its entries is not a str.
    """
    if cameras is None:
        return None
    if camera is not None:
        raise ValueError(
            f"{owner}: camera={camera!r} and cameras={cameras!r} were both given; pass one of them: camera='<name>' "
            "for one camera (observation key 'pixels'), or cameras=['<name>', ...] for several ('pixels/<camera>')"
        )
    if isinstance(cameras, (str, bytes)):
        raise TypeError(
            f"{owner}: cameras={cameras!r} must be a list of camera names, e.g. cameras=[{cameras!r}] "
            f"(or camera={cameras!r} for the single 'pixels' entry)"
        )
    if not isinstance(cameras, Sequence):
        raise TypeError(f"{owner}: cameras={cameras!r} must be a list of camera names, e.g. cameras=['a', 'b']")
    names = tuple(cameras)
    if not names:
        raise ValueError(
            f"{owner}: cameras={cameras!r} is empty; name at least one camera, or leave cameras=None for the "
            "default camera's single 'pixels' entry"
        )
    for i, name in enumerate(names):
        if not isinstance(name, str):
            raise TypeError(f"{owner}: cameras[{i}]={name!r} must be a camera name (str)")
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise ValueError(
            f"{owner}: cameras={list(names)!r} names {', '.join(map(repr, twice))} twice or more; name each camera once"
        )
    return names


class PixelTaskEnv(gym.Env, abc.ABC):
    """Base of the registered pixel tasks.

    Subclasses set ``suite``, implement the ``_sim_*`` hooks and call ``_setup`` once the simulator
    exists. Observations: ``{"pixels": uint8 (S, S, 3), "proprio": float32 (k,)}`` (no ``proprio``
    when ``proprio_dim`` is 0). With ``cameras=[c1, c2, ...]`` there is no ``pixels`` key but one
    ``"pixels/<camera>"`` (``pixel_key``) uint8 (S, S, 3) entry per camera, in the order given (a list of one
    camera too), then ``proprio``. ``render()`` returns the latest frame of the first camera.

    Every frame is a function of the simulator state alone (positions are recomputed before rendering), so
    a stored ``get_sim_state()`` / ``get_model_state()`` pair re-renders to the live frame, bit for bit, from
    any camera (``make_camera``) and at any size. Setting ``render_pixels = False`` skips rendering
    (observations then carry an all-zero frame for every camera): demo collection stores states and renders later.

    Args:
        image_size: frame side, pixels (> 0).
        camera: camera name; ``None`` picks the suite's protocol camera.
        cameras: several camera names (a list or tuple of distinct ``valid_cameras``), observed together; not with
            ``camera``. ``None`` (default): the single ``camera``.
        render_quality: ``"fast"`` (no shadows or reflections; default) or ``"full"``.
        render_mode: only ``"rgb_array"``.

    Attributes:
        camera_name: the camera ``render()`` shows (the first of ``camera_names``).
        camera_names: tuple[str, ...], the observed cameras in observation order.
        valid_cameras: tuple[str, ...], every camera of the suite.

    Example:
        >>> env = gym.make("SparkGym/Kitchen-micro-open-v0", image_size=64, cameras=["left_cap2", "right_cap2"])
        >>> obs, info = env.reset(seed=0)
        >>> obs["pixels/left_cap2"].shape, obs["pixels/right_cap2"].shape, obs["proprio"].shape
        ((64, 64, 3), (64, 64, 3), (9,))
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 30}
    suite: ClassVar[str] = ""

    def __new__(cls, *args: Any, **kwargs: Any) -> PixelTaskEnv:
        env = super().__new__(cls)
        # What rebuilds this env: copies (deepcopy, pickle, cloudpickle) are fresh twins built from it.
        env._init_args = (args, dict(kwargs))
        return env

    def __reduce__(self) -> tuple[Any, ...]:
        """Copies are fresh twins: the simulators' own objects (MuJoCo models and GL contexts, Meta-World's
        generated classes, moved cameras) do not survive copying, so a copy is built anew from the constructor's
        arguments. It starts un-reset: ``copy.reset(seed=s)`` equals ``env.reset(seed=s)``, pixels included, and
        a step before that raises (a mid-episode copy cannot continue the episode)."""
        args, kwargs = self._init_args
        return (_twin, (type(self), args, kwargs))

    def __init__(
        self,
        *,
        image_size: int = 224,
        camera: str | None = None,
        cameras: Sequence[str] | None = None,
        render_quality: str = "fast",
        render_mode: str | None = "rgb_array",
    ) -> None:
        name = type(self).__name__
        check_size(name, "image_size", image_size)
        self._requested_cameras = check_cameras(name, camera, cameras)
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
        self._camera: Camera | None = None  # the first of _cameras: render() shows it
        self._cameras: tuple[Camera, ...] = ()
        # False: observations carry an all-zero frame and nothing is rendered (state-only demo collection,
        # whose pixels are re-rendered later from the stored simulator states).
        self.render_pixels = True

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
        """Resolve the camera(s), build the spaces. Call once the simulator exists.

        Args:
            cameras: valid camera names.
            default_camera: the protocol's camera.
            action_space: the env's action space.
            proprio_dim: length of ``proprio`` (0: no proprio key).
            flipped: cameras whose frames are rotated by 180 degrees.
            views: how a camera name renders when not by that name: a model camera id (for cameras
                without a name), or a free-camera placement (see ``Camera``).
        """
        self.valid_cameras: tuple[str, ...] = tuple(cameras)
        self._flipped_cameras = tuple(flipped)
        self._camera_views = dict(views or {})
        requested = self._requested_cameras
        if requested is None:
            names = (default_camera if self._requested_camera is None else self._requested_camera,)
        else:
            for i, name in enumerate(requested):
                if name not in self.valid_cameras:
                    raise unknown_name(f"{self.suite} camera", name, list(self.valid_cameras), f"cameras[{i}]")
            names = requested
        self._cameras = tuple(self.make_camera(name, self.image_size) for name in names)
        self._camera = self._cameras[0]
        self.camera_name = names[0]
        self.camera_names: tuple[str, ...] = names
        # One camera (camera=, or the default) keeps the single "pixels" key; cameras=[...] keys each camera's frames.
        self._pixel_keys = (PIXELS_KEY,) if requested is None else tuple(pixel_key(name) for name in names)
        frame = (self.image_size, self.image_size, 3)
        parts: dict[str, spaces.Space] = {key: spaces.Box(0, 255, frame, np.uint8) for key in self._pixel_keys}
        if proprio_dim:
            parts["proprio"] = spaces.Box(-np.inf, np.inf, (proprio_dim,), np.float32)
        # In the order given (a plain Dict sorts its keys); the single-camera space stays as it always was.
        self.observation_space = spaces.Dict(parts) if requested is None else spaces.Dict(parts, sort_keys=False)
        self.action_space = action_space

    @property
    def pixel_keys(self) -> dict[str, str]:
        """Observed camera -> the observation key of its frames, in observation order: ``{camera: "pixels"}`` for
        one camera (``camera=`` or the default), ``{c: "pixels/<c>"}`` for each of ``cameras=[...]``."""
        return dict(zip(self.camera_names, self._pixel_keys, strict=True))

    def make_camera(self, camera: str | None = None, size: int | None = None) -> Camera:
        """A new renderer of this env's simulator from any of its cameras, at any size.

        It renders exactly as the env's own observations do (the suite's views, flips and this env's
        ``render_quality``), so ``make_camera(env.camera_name, env.image_size)`` reproduces the live frames
        bit for bit. Close it when done (``camera.close()``).

        Args:
            camera: one of ``valid_cameras``; ``None`` is this env's camera.
            size: frame side, pixels (> 0); ``None`` is this env's ``image_size``.

        Returns:
            A :class:`~spark_gym.envs.rendering.Camera`; ``camera.render(data)`` gives uint8 (size, size, 3).

        Raises:
            ValueError: the camera is not one of this env's, or the size is not a positive int.
        """
        camera = self.camera_name if camera is None else camera
        size = self.image_size if size is None else size
        if not isinstance(camera, str) or camera not in self.valid_cameras:
            raise unknown_name(f"{self.suite} camera", str(camera), list(self.valid_cameras), "camera")
        check_size(type(self).__name__, "size", size)
        model, _ = self._sim_model_data()
        view = self._camera_views.get(camera, camera)
        return Camera(model, view, int(size), self.render_quality, flip=camera in self._flipped_cameras)

    # -- simulator state (demos: store, restore, re-render) -------------------------------------
    def _refresh_derived(self) -> None:
        # Suites step with mj_step, which leaves positions-derived quantities (body poses, cameras) one substep
        # behind qpos, and some change the model after their last mj_forward (Meta-World moves goals at reset).
        # Recomputing them makes a frame a function of the state alone, so stored states re-render to the very
        # same pixels. mj_forward also overwrites qacc_warmstart; restoring it keeps the dynamics bit-identical.
        import mujoco

        model, data = self._sim_model_data()
        warmstart = data.qacc_warmstart.copy()
        mujoco.mj_forward(model, data)
        data.qacc_warmstart[:] = warmstart

    def get_sim_state(self) -> np.ndarray:
        """The simulator's full integration state now: float64 (``sim_state_size``,).

        MuJoCo's ``mjSTATE_INTEGRATION`` (time, qpos, qvel, act, warm start, controls, applied forces,
        equality flags, mocap poses, userdata): everything ``mj_step`` reads. With ``get_model_state`` it
        restores the frame and the physics of this instant; it does not hold the suite's Python-side task
        state (goals kept by the env object, step counters), which ``reset(seed=...)`` reproduces.
        """
        import mujoco

        model, data = self._sim_model_data()
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(model, spec), np.float64)
        mujoco.mj_getState(model, data, state, spec)
        return state

    @property
    def sim_state_size(self) -> int:
        """Length of ``get_sim_state()``."""
        import mujoco

        return int(mujoco.mj_stateSize(self._sim_model_data()[0], mujoco.mjtState.mjSTATE_INTEGRATION))

    def set_sim_state(self, state: np.ndarray) -> None:
        """Restore a ``get_sim_state()`` and recompute what depends on it (poses, cameras, contacts).

        Args:
            state: float64 (``sim_state_size``,), from ``get_sim_state`` of the same env id.

        Raises:
            ValueError: ``state`` has the wrong shape (a state of another task or MuJoCo version).
        """
        import mujoco

        model, data = self._sim_model_data()
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (self.sim_state_size,):
            raise ValueError(
                f"{type(self).__name__}: state has shape {state.shape}, expected ({self.sim_state_size},): "
                "it comes from another task or another MuJoCo version"
            )
        mujoco.mj_setState(model, data, np.ascontiguousarray(state), mujoco.mjtState.mjSTATE_INTEGRATION)
        self._refresh_derived()

    def get_model_state(self) -> np.ndarray:
        """The model parameters tasks change per episode, float64 (``model_state_size``,).

        The fields of ``MODEL_STATE_FIELDS`` flattened in that order (Meta-World moves goal bodies and
        sites at reset; dm_control tasks move targets, recolour sites, change damping).
        """
        model, _ = self._sim_model_data()
        return np.concatenate([np.asarray(getattr(model, f), np.float64).ravel() for f in MODEL_STATE_FIELDS])

    @property
    def model_state_size(self) -> int:
        """Length of ``get_model_state()``."""
        model, _ = self._sim_model_data()
        return int(sum(getattr(model, f).size for f in MODEL_STATE_FIELDS))

    def set_model_state(self, model_state: np.ndarray) -> None:
        """Write back a ``get_model_state()`` (call ``set_sim_state`` after it, which recomputes poses).

        Raises:
            ValueError: ``model_state`` has the wrong shape (it comes from another task).
        """
        model, _ = self._sim_model_data()
        model_state = np.asarray(model_state, dtype=np.float64)
        if model_state.shape != (self.model_state_size,):
            raise ValueError(
                f"{type(self).__name__}: model_state has shape {model_state.shape}, expected "
                f"({self.model_state_size},): it comes from another task or another version of its model (Kitchen "
                "demos from before R3M's cameras were added); collect the demos again"
            )
        offset = 0
        for field in MODEL_STATE_FIELDS:
            target = getattr(model, field)
            target[...] = model_state[offset : offset + target.size].reshape(target.shape)
            offset += target.size

    def render_camera(self, camera: Camera) -> np.ndarray:
        """The current simulator state through ``camera`` (from ``make_camera``): uint8 (S, S, 3)."""
        return camera.render(self._sim_model_data()[1])

    # -- gymnasium API -------------------------------------------------------------------------
    def _observation(self) -> dict[str, np.ndarray]:
        assert self._cameras, "_setup was not called"
        self._refresh_derived()
        data = self._sim_model_data()[1]
        obs: dict[str, np.ndarray] = {}
        for key, camera in zip(self._pixel_keys, self._cameras, strict=True):
            if self.render_pixels:
                obs[key] = camera.render(data)
            else:
                obs[key] = np.zeros((self.image_size, self.image_size, 3), np.uint8)
        self._frame = obs[self._pixel_keys[0]]
        if "proprio" in self.observation_space.spaces:
            obs["proprio"] = np.asarray(self._sim_proprio(), dtype=np.float32)
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        info = self._sim_reset(seed, options)
        return self._observation(), info

    def step(self, action: Any):
        if self._frame is None:
            raise gym.error.ResetNeeded(
                f"{type(self).__name__}: call reset() before step() (a copied env starts un-reset: copies are rebuilt "
                "from the constructor's arguments, not from the episode's state)"
            )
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
        for camera in self._cameras:
            camera.close()
        super().close()


def _twin(cls: type[PixelTaskEnv], args: tuple[Any, ...], kwargs: dict[str, Any]) -> PixelTaskEnv:
    return cls(*args, **kwargs)
