"""Every bad argument to the wrappers raises at construction, naming the wrapper, the value and the fix."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from spark_gym.encoders import load_encoder
from spark_gym.wrappers import SparkObservationWrapper, SparkVectorObservationWrapper

from .conftest import ENCODER, pendulum, pendulum_dict, pendulum_image, pendulum_vec

pytestmark = pytest.mark.sim


def retyped(env: gym.Env, space: spaces.Space) -> gym.Env:
    """The same env with its observations converted to ``space`` (a real, if odd, pixel env)."""

    def convert(obs):
        return np.broadcast_to(obs[..., :1], space.shape).astype(space.dtype)

    return gym.wrappers.TransformObservation(env, convert, space)


@pytest.fixture
def made(request):
    envs: list = []

    def make(factory):
        env = factory()
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


def test_invalid_input(made):
    wrap = SparkObservationWrapper
    with pytest.raises(
        ValueError,
        match=r"SparkObservationWrapper: .* holds no image and env.render_mode is None.*"
        r"render_mode='rgb_array'",
    ):
        wrap(made(lambda: pendulum(render=None)), encoder=ENCODER)
    with pytest.raises(TypeError, match=r"must be a Box image or a Dict holding one, got Discrete"):
        wrap(made(lambda: gym.make("FrozenLake-v1")), encoder=ENCODER)
    with pytest.raises(ValueError, match=r"\(32, 32, 4\) \(4 channels\); expected 3 RGB channels.*alpha"):
        wrap(retyped(made(pendulum_image), spaces.Box(0, 255, (32, 32, 4), np.uint8)), encoder=ENCODER)
    with pytest.raises(ValueError, match=r"float image bounded in \[0, 255\]; float pixels must lie in \[0, 1\]"):
        wrap(retyped(made(pendulum_image), spaces.Box(0.0, 255.0, (32, 32, 3), np.float32)), encoder=ENCODER)
    with pytest.raises(ValueError, match=r"dtype int32; images must be uint8 or float"):
        wrap(retyped(made(pendulum_image), spaces.Box(0, 255, (32, 32, 3), np.int32)), encoder=ENCODER)
    with pytest.raises(
        ValueError,
        match=r"pixel_key='rgb_left' is not in the observation Dict \(keys: \['pixels', "
        r"'state'\]\)",
    ):
        wrap(made(pendulum_dict), encoder=ENCODER, pixel_key="rgb_left")
    with pytest.raises(ValueError, match=r"proprio_key='joints' is not in the observation Dict.*proprio_key=None"):
        wrap(made(pendulum_dict), encoder=ENCODER, proprio_key="joints")
    with pytest.raises(ValueError, match=r"proprio_key='state' needs a Dict observation space.*drop proprio_key"):
        wrap(made(pendulum_image), encoder=ENCODER, proprio_key="state")
    with pytest.raises(ValueError, match=r"observation\['pixels'\] is .*; proprioception must be a 1-D Box"):
        wrap(made(pendulum_dict), encoder=ENCODER, pixel_key="pixels", proprio_key="pixels")
    with pytest.raises(ValueError, match=r"frame_stack=0 must be >= 1"):
        wrap(made(pendulum_image), encoder=ENCODER, frame_stack=0)
    with pytest.raises(TypeError, match=r"frame_stack must be an int >= 1, got 2.5"):
        wrap(made(pendulum_image), encoder=ENCODER, frame_stack=2.5)
    with pytest.raises(ValueError, match=r"fusion='mean' is unknown; use 'concat' or 'flare'"):
        wrap(made(pendulum_image), encoder=ENCODER, fusion="mean")
    with pytest.raises(ValueError, match=r"output='tuple' is unknown; use 'flat'.* or 'dict'"):
        wrap(made(pendulum_image), encoder=ENCODER, output="tuple")
    with pytest.raises(ValueError, match=r"device='gpu0' is not a torch device string"):
        wrap(made(pendulum_image), encoder=ENCODER, device="gpu0")
    with pytest.raises(ValueError, match=r"dtype='int8' is not supported; use 'float32' or 'bfloat16'"):
        wrap(made(pendulum_image), encoder=ENCODER, dtype="int8")
    with pytest.raises(ValueError, match=r"'vit-tiny-randon' is not a preset.*Did you mean 'vit-tiny-random'"):
        wrap(made(pendulum_image), encoder="vit-tiny-randon")
    with pytest.raises(
        TypeError,
        match=r"encoder must be a preset name, 'hf:<id>', a saved encoder directory or a "
        r"SparkEncoder, got Linear",
    ):
        import torch

        wrap(made(pendulum_image), encoder=torch.nn.Linear(2, 2))
    with pytest.raises(TypeError, match=r"env must be a gymnasium.Env, got str"):
        wrap("InvertedPendulum-v5", encoder=ENCODER)


def test_invalid_input_vector(made):
    with pytest.raises(TypeError, match=r"wraps a single env; for a vector env use SparkVectorObservationWrapper"):
        SparkObservationWrapper(made(lambda: pendulum_vec(2)), encoder=ENCODER)
    with pytest.raises(
        TypeError,
        match=r"wraps a gymnasium.vector.VectorEnv, got .*; for a single env use "
        r"SparkObservationWrapper",
    ):
        SparkVectorObservationWrapper(made(pendulum_image), encoder=ENCODER)
    state_only = lambda: gym.make_vec("InvertedPendulum-v5", num_envs=2, render_mode="rgb_array")  # noqa: E731
    with pytest.raises(ValueError, match=r"holds no image. Give each env pixel observations.*AddRenderObservation"):
        SparkVectorObservationWrapper(made(state_only), encoder=ENCODER)


def test_two_images_need_a_pixel_key(made):
    def two_cameras():
        env = pendulum_image()
        image = env.observation_space
        space = spaces.Dict({"left": image, "right": image})
        return gym.wrappers.TransformObservation(env, lambda o: {"left": o, "right": o}, space)

    with pytest.raises(
        ValueError,
        match=r"cannot tell which key .* holds the image \(keys: \['left', 'right'\]\); "
        r"pass pixel_key",
    ):
        SparkObservationWrapper(made(two_cameras), encoder=ENCODER)
    wrapped = SparkObservationWrapper(made(two_cameras), encoder=ENCODER, pixel_key="right")
    assert wrapped.observation_space.shape == (64,)


def test_loaded_encoder_on_another_device(made):
    encoder = load_encoder(ENCODER)
    # "meta" parses as a torch device but is not the encoder's; the same check guards cpu vs cuda.
    with pytest.raises(ValueError, match=r"device='meta'.*only 'cpu', 'cuda' and 'mps'"):
        SparkObservationWrapper(made(pendulum_image), encoder=encoder, device="meta")


def test_render_returning_no_frame(made):
    class BlankRender(gym.Wrapper):
        def render(self):
            return None

    env = SparkObservationWrapper(BlankRender(made(pendulum)), encoder=ENCODER)
    with pytest.raises(ValueError, match=r"env.render\(\) returned NoneType; expected a uint8 \(H, W, 3\) frame"):
        env.reset(seed=0)
