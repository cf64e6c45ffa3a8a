"""The shared Camera: lazy contexts, free-camera placements, pickling, and a clean interpreter exit."""

from __future__ import annotations

import pickle
import subprocess
import sys

import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.envs.rendering import Camera

pytestmark = pytest.mark.sim
XML = """
<mujoco>
  <worldbody>
    <light pos="0 0 3"/>
    <geom type="plane" size="2 2 0.1" rgba=".8 .8 .8 1"/>
    <body name="box" pos="0 0 0.3"><freejoint/><geom type="box" size=".1 .1 .1" rgba="1 0 0 1"/></body>
    <camera name="above" pos="0 0 2" xyaxes="1 0 0 0 1 0"/>
  </worldbody>
</mujoco>
"""


@pytest.fixture
def model_data():
    import mujoco

    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def test_named_and_free_cameras(model_data):
    model, data = model_data
    named = Camera(model, "above", 32)
    free = Camera(model, {"distance": 3.0, "azimuth": 90.0, "elevation": -30.0, "lookat": [0.0, 0.0, 0.3]}, 32)
    try:
        a, b = named.render(data), free.render(data)
        assert a.shape == b.shape == (32, 32, 3) and a.dtype == np.uint8
        assert not np.array_equal(a, b)
        np.testing.assert_array_equal(named.render(data), a)  # deterministic
        red = a[..., 0].astype(int) - a[..., 1] > 80
        assert red[14:18, 14:18].all() and not red[:4, :4].any()  # the box is in the middle of the view from above
    finally:
        named.close()
        free.close()


def test_flip_and_pickle(model_data):
    model, data = model_data
    plain, flipped = Camera(model, "above", 16), Camera(model, "above", 16, flip=True)
    try:
        np.testing.assert_array_equal(flipped.render(data), plain.render(data)[::-1, ::-1])
        clone = pickle.loads(pickle.dumps(flipped))
        assert clone._renderer is None  # GL contexts do not travel; the copy makes its own
    finally:
        plain.close()
        flipped.close()


@pytest.mark.parametrize(
    "env_ids",
    [
        ["SparkGym/Metaworld-reach-v0"],
        ["SparkGym/DMC-cartpole-balance-v0"],
        # dm_control registers its own EGL teardown when first imported, after the Meta-World camera exists
        ["SparkGym/Metaworld-reach-v0", "SparkGym/DMC-cartpole-balance-v0"],
    ],
)
def test_envs_left_open_exit_without_tracebacks(env_ids):
    code = "import gymnasium as gym, spark_gym\nenvs = []\n" + "".join(
        f"envs.append(gym.make({env_id!r}, image_size=16))\nenvs[-1].reset(seed=0)\n" for env_id in env_ids
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180)
    assert out.returncode == 0
    assert "Exception ignored" not in out.stderr and "Traceback" not in out.stderr, out.stderr[-1500:]


def test_copied_and_pickled_wrapped_envs_left_open_exit_without_tracebacks():
    ids = ("SparkGym/Metaworld-reach-v0", "SparkGym/Kitchen-micro-open-v0", "SparkGym/DMC-cartpole-balance-v0")
    code = (
        "import copy, pickle\nimport gymnasium as gym, spark_gym\n"
        "from spark_gym.wrappers import SparkObservationWrapper\nenvs = []\n"
        f"for env_id in {ids!r}:\n"
        "    env = SparkObservationWrapper(gym.make(env_id, image_size=16), encoder='vit-micro-random')\n"
        "    env.reset(seed=0)\n"
        "    envs += [env, copy.deepcopy(env), pickle.loads(pickle.dumps(env))]\n"
        "    [twin.reset(seed=0) for twin in envs[-2:]]\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-1500:]
    assert "Exception ignored" not in out.stderr and "Traceback" not in out.stderr, out.stderr[-1500:]
