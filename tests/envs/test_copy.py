"""Copying envs and wrapped envs: deepcopy, pickle and cloudpickle give twins whose ``reset(seed)`` equals the
original's (pixels and features), share (or reload by spec) the encoder, refuse to continue a copied episode,
and refuse to pickle an encoder that exists only in memory."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
import torch

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids)
from spark_gym.encoders import load_encoder
from spark_gym.wrappers import SparkObservationWrapper

pytestmark = pytest.mark.sim
ENVS = ["SparkGym/Metaworld-reach-v0", "SparkGym/Kitchen-micro-open-v0", "SparkGym/DMC-reacher-easy-v0"]
COPIES = {
    "deepcopy": copy.deepcopy,
    "pickle": lambda env: pickle.loads(pickle.dumps(env)),
    "cloudpickle": lambda env: cloudpickle.loads(cloudpickle.dumps(env)),
}


@pytest.mark.parametrize("env_id", ENVS)
def test_copies_reset_like_the_original_pixels_and_features_included(env_id):
    env = SparkObservationWrapper(gym.make(env_id, image_size=32), encoder="vit-micro-random")
    try:
        env.reset(seed=1)
        env.step(env.action_space.sample())  # mid-episode
        for how, make_copy in COPIES.items():
            twin = make_copy(env)
            try:
                with pytest.raises(gym.error.ResetNeeded, match="a copied env starts un-reset"):
                    twin.step(env.action_space.sample())
                features, _ = env.reset(seed=3)
                twin_features, _ = twin.reset(seed=3)
                np.testing.assert_array_equal(twin_features, features, err_msg=how)
                np.testing.assert_array_equal(twin.unwrapped.render(), env.unwrapped.render(), err_msg=how)
                assert twin.encoder is env.encoder  # shared in this process (pickles reload the spec once)
                action = np.full(env.action_space.shape, 0.3, np.float32)
                np.testing.assert_array_equal(twin.step(action)[0], env.step(action)[0], err_msg=how)
            finally:
                twin.close()
    finally:
        env.close()


UNPICKLE = """
import pickle, sys
import numpy as np
env = pickle.loads(open(sys.argv[1], "rb").read())
np.save(sys.argv[2], env.reset(seed=4)[0])
env.close()
"""


def test_a_pickled_wrapped_env_reloads_its_encoder_by_spec_in_another_process(tmp_path):
    saved = load_encoder("vit-micro-random").save_pretrained(tmp_path / "encoder")
    env = SparkObservationWrapper(gym.make(ENVS[0], image_size=32), encoder=str(saved))
    try:
        (tmp_path / "env.pkl").write_bytes(pickle.dumps(env))
        assert len((tmp_path / "env.pkl").read_bytes()) < 20_000  # a spec and a fingerprint, not the weights
        done = subprocess.run([sys.executable, "-c", UNPICKLE, str(tmp_path / "env.pkl"), str(tmp_path / "obs.npy")],
                              capture_output=True, text=True, timeout=300)  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        np.testing.assert_array_equal(np.load(tmp_path / "obs.npy"), env.reset(seed=4)[0])
    finally:
        env.close()


def test_a_centre_cropped_encoder_pickles_with_its_crop():
    cropped = load_encoder("vit-micro-random").with_centre_crop(0.5)
    env = SparkObservationWrapper(gym.make(ENVS[0], image_size=64), encoder=cropped)
    try:
        twin = pickle.loads(pickle.dumps(env))
        np.testing.assert_array_equal(twin.reset(seed=2)[0], env.reset(seed=2)[0])
        twin.close()
    finally:
        env.close()


def test_an_encoder_that_exists_only_in_memory_is_not_pickled_silently(tmp_path):
    changed = load_encoder("vit-micro-random")
    with torch.no_grad():
        next(changed.parameters()).add_(1.0)  # still named "vit-micro-random", no longer that preset
    env = SparkObservationWrapper(gym.make(ENVS[0], image_size=32), encoder=changed)
    gone = load_encoder(load_encoder("vit-micro-random").save_pretrained(tmp_path / "gone"))
    import shutil

    shutil.rmtree(tmp_path / "gone")
    orphan = SparkObservationWrapper(gym.make(ENVS[0], image_size=32), encoder=gone)
    try:
        with pytest.raises(ValueError, match="whose weights differ from what 'vit-micro-random' loads"):
            pickle.loads(pickle.dumps(env))
        with pytest.raises(TypeError, match=r"exists only in memory: save it"):
            pickle.dumps(orphan)
        assert copy.deepcopy(env).encoder is changed  # in-process copies share it, modified weights and all
    finally:
        env.close()
        orphan.close()
