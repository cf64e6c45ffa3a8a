"""One offscreen MuJoCo camera for every suite: lazy, closable, with a fast CPU render mode.

Software rendering (llvmpipe) spends most of its time on shadows and reflections; ``fast`` turns
both off (measured here: Meta-World 224 px ~90 -> ~19 ms, Kitchen ~500 -> ~50 ms, DMC ~18 -> ~7 ms).
"""

from __future__ import annotations

import atexit
import os
import weakref
from typing import Any

import numpy as np

RENDER_QUALITIES = ("fast", "full")
GL_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 (EGL) or libosmesa6 (OSMesa)"


def gl_error(exc: BaseException) -> RuntimeError:
    backend = os.environ.get("MUJOCO_GL", "egl")
    return RuntimeError(
        f"MuJoCo could not create an offscreen GL context with MUJOCO_GL={backend!r} ({exc}). Headless machines "
        f"need MUJOCO_GL=egl or MUJOCO_GL=osmesa, set before mujoco is imported, and the Debian packages "
        f"{GL_PACKAGES}: apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libosmesa6"
    )


# Cameras whose GL context is open. MuJoCo's EGL module, and dm_control's when a DMC env is imported later,
# terminate the EGL display in atexit hooks; a context still open then prints "Exception ignored ... EGLError" at
# exit. atexit runs hooks last-in first-out, so ours is moved to the end of the list whenever a context is made:
# it then runs before every hook registered by then (a first version registered it once, and dm_control's hook,
# registered after it, tore EGL down first).
_OPEN: weakref.WeakSet[Camera] = weakref.WeakSet()


def _close_open_cameras() -> None:
    for camera in list(_OPEN):
        camera.close()


class Camera:
    """Renders uint8 (H, W, 3) frames of a MuJoCo model from one camera.

    The GL context is made on the first ``render`` call (so an async vector env makes it inside its
    worker) and freed by ``close`` (or at interpreter exit, before MuJoCo tears EGL down).

    Args:
        model: the ``mujoco.MjModel``.
        camera: a camera name or id of the model, or a free-camera placement: a dict of ``mjvCamera``
            fields (``distance`` m, ``azimuth`` and ``elevation`` degrees, ``lookat`` xyz m).
        size: frame side, pixels (frames are square).
        quality: ``"fast"`` (no shadows, no reflections) or ``"full"`` (the model's own settings).
        flip: rotate frames by 180 degrees (Meta-World's corner cameras render upside down).
    """

    def __init__(
        self, model: Any, camera: str | int | dict[str, Any], size: int, quality: str = "fast", flip: bool = False
    ) -> None:
        self.model = model
        self.camera = camera
        self.size = size
        self.quality = quality
        self.flip = flip
        self._renderer: Any = None

    def _make(self) -> Any:
        import mujoco

        vis = self.model.vis.global_
        vis.offwidth = max(vis.offwidth, self.size)
        vis.offheight = max(vis.offheight, self.size)
        try:
            renderer = mujoco.Renderer(self.model, height=self.size, width=self.size)
        except Exception as exc:  # mujoco raises plain Exceptions from its GL layer
            raise gl_error(exc) from exc
        if self.quality == "fast":
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        return renderer

    def _view(self) -> Any:
        if not isinstance(self.camera, dict):
            return self.camera
        import mujoco

        # Rebuilt per frame (microseconds) rather than kept, so the camera still pickles.
        view = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(self.model, view)
        for key, value in self.camera.items():
            if isinstance(value, (list, tuple, np.ndarray)):
                getattr(view, key)[:] = value
            else:
                setattr(view, key, value)
        return view

    def render(self, data: Any) -> np.ndarray:
        """The current frame of ``data``: uint8 (size, size, 3), a fresh array."""
        if self._renderer is None:
            self._renderer = self._make()
            _OPEN.add(self)
            atexit.unregister(_close_open_cameras)
            atexit.register(_close_open_cameras)
        self._renderer.update_scene(data, camera=self._view())
        frame = self._renderer.render()
        return np.ascontiguousarray(frame[::-1, ::-1]) if self.flip else frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        _OPEN.discard(self)

    def __getstate__(self) -> dict[str, Any]:
        # GL contexts do not pickle; a copy makes its own on first render.
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state
