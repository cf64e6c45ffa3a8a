"""Real MuJoCo envs (gymnasium's own, rendered headless) with pixel observations for the wrapper tests."""

from __future__ import annotations

import gc
from collections.abc import Iterator

import gymnasium as gym
import pytest

SIZE = 32
ENCODER = "vit-micro-random"
# gymnasium's free camera aims at the bodies' median position when its viewer is first created, which
# depends on the state at that moment (AddRenderObservation renders after an unseeded reset). A fixed
# look-at point makes twin envs render identical frames for identical states.
CAMERA = {"distance": 2.04, "lookat": [0.0, 0.0, 0.3]}


class CurrentGLContext(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Makes the env's own GL context current before each render.

    gymnasium's MuJoCo OffScreenViewer makes its context current only when it is created, then renders into
    whatever context is current; once another context has been made current or freed (another env, a garbage-
    collected renderer), its frames depend on that. spark-gym's own envs render through mujoco.Renderer, which
    makes its context current on every frame; this test fixture does the same for gymnasium's envs.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def render(self):
        if self.env.render_mode == "rgb_array":
            self.env.unwrapped.mujoco_renderer._get_viewer(render_mode="rgb_array").make_context_current()
        return self.env.render()


def collect_freed_renderers() -> None:
    """Collect earlier tests' unreachable gymnasium renderers now: one freed by the collector in the middle of
    ``check_env``'s twin episodes made their frames differ (seen only after other tests in the same process)."""
    gc.collect()


def pendulum(render: str | None = "rgb_array") -> gym.Env:
    """InvertedPendulum-v5 with render_mode rgb_array at 32 px; terminates within ~10-40 random steps."""
    env = gym.make("InvertedPendulum-v5", render_mode=render, width=SIZE, height=SIZE, default_camera_config=CAMERA)
    return CurrentGLContext(env)


def pendulum_dict() -> gym.Env:
    """Dict observations: {"state": float64 (4,), "pixels": uint8 (32, 32, 3)} via gymnasium's AddRenderObservation."""
    return gym.wrappers.AddRenderObservation(pendulum(), render_only=False)


def pendulum_image() -> gym.Env:
    """The rendered frame itself as the observation: Box uint8 (32, 32, 3)."""
    return gym.wrappers.AddRenderObservation(pendulum(), render_only=True)


class Tap(gym.wrappers.TransformObservation):
    """Keeps the last raw observation that passed through, so a test sees what the wrapper saw."""

    def __init__(self, env: gym.Env) -> None:
        self.last = None
        super().__init__(env, self._keep, env.observation_space)

    def _keep(self, obs):
        self.last = obs
        return obs


class VectorTap(gym.wrappers.vector.TransformObservation):
    """``Tap`` for vector envs: the last batched raw observation."""

    def __init__(self, envs: gym.vector.VectorEnv) -> None:
        self.last = None
        super().__init__(envs, self._keep, envs.observation_space)

    def _keep(self, obs):
        self.last = obs
        return obs


def pendulum_vec(num_envs: int, render_only: bool = False, **vector_kwargs) -> gym.vector.VectorEnv:
    return gym.make_vec(
        "InvertedPendulum-v5",
        num_envs=num_envs,
        vectorization_mode="sync",
        render_mode="rgb_array",
        width=SIZE,
        height=SIZE,
        default_camera_config=CAMERA,
        vector_kwargs=vector_kwargs,
        wrappers=[CurrentGLContext, lambda e: gym.wrappers.AddRenderObservation(e, render_only=render_only)],
    )


@pytest.fixture
def closing() -> Iterator[list]:
    """Collects envs and closes them after the test (EGL contexts must be freed before exit)."""
    envs: list = []
    yield envs
    for env in envs:
        env.close()
