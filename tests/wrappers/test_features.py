"""Feature kinds (CLS, mean, CLS+mean, pooled patch tokens) and several cameras through the one pipeline."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from spark_gym.encoders import load_encoder
from spark_gym.encoders.encoder import EncoderOutput
from spark_gym.wrappers import FeatureKind, FeaturePipeline, SparkObservationWrapper, SparkVectorObservationWrapper

from .conftest import ENCODER, SIZE, collect_freed_renderers, pendulum_image

KINDS = ["cls", "mean", "cls+mean", "tokens:1x1", "tokens:2x2", "tokens:4x4"]
CAMERAS = ("pixels/left", "pixels/right")


@pytest.fixture(scope="module")
def encoder():
    return load_encoder(ENCODER)  # 32 px, 8 px patches: a 4 x 4 grid, D = 64


def frames(seed: int, count: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (count, SIZE, SIZE, 3), dtype=np.uint8)


def camera_space(proprio: int = 3) -> spaces.Dict:
    image = spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8)
    parts: dict[str, spaces.Space] = {key: image for key in CAMERAS}
    if proprio:
        parts["proprio"] = spaces.Box(-np.inf, np.inf, (proprio,), np.float32)
    return spaces.Dict(parts)


def hand_pool(patches: np.ndarray, grid: int) -> np.ndarray:
    """(B, N, D) raster-order tokens -> (B, D * grid * grid), each cell the mean of its tokens, (D, K, K) order."""
    batch, count, width = patches.shape
    side = int(np.sqrt(count))
    cell = side // grid
    out = np.zeros((batch, width, grid, grid))
    for row in range(grid):
        for col in range(grid):
            members = [r * side + c for r in range(row * cell, (row + 1) * cell)
                       for c in range(col * cell, (col + 1) * cell)]  # fmt: skip
            out[:, :, row, col] = patches[:, members, :].mean(axis=1)
    return out.reshape(batch, -1)


@pytest.mark.parametrize("kind", KINDS)
def test_kinds_against_the_encoder_output(encoder, kind):
    images = frames(0, 5)
    with torch.inference_mode():
        out = encoder(images)
    cls, patches = out.cls.numpy(), out.patches.numpy().astype(np.float64)
    expected = {
        "cls": cls,
        "mean": patches.mean(axis=1),
        "cls+mean": np.concatenate([cls, patches.mean(axis=1)], axis=1),
    }
    if kind.startswith("tokens"):
        expected[kind] = hand_pool(patches, FeatureKind.parse(kind).grid)
    pipe = FeaturePipeline(spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8), encoder, features=kind)
    got = pipe.encode(images)
    assert got.dtype == np.float32 and got.shape == (5, FeatureKind.parse(kind).dim(64)) == (5, pipe.features_dim)
    np.testing.assert_allclose(got, expected[kind], rtol=1e-5, atol=1e-5)
    assert pipe.feature_layout.view_shape == FeatureKind.parse(kind).shape(64)


def test_tokens_1x1_is_the_mean(encoder):
    images = frames(1, 3)
    one = FeaturePipeline(spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8), encoder, features="tokens:1x1")
    mean = FeaturePipeline(spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8), encoder, features="mean")
    np.testing.assert_allclose(one.encode(images), mean.encode(images), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("kind", ["cls", "tokens:2x2"])
def test_two_cameras_one_forward_equals_per_camera_forwards(encoder, kind):
    left, right = frames(2, 4), frames(3, 4)
    calls: list[int] = []
    hook = encoder.register_forward_hook(lambda _m, args, _o: calls.append(len(args[0])))
    try:
        pipe = FeaturePipeline(camera_space(), encoder, num_envs=4, features=kind)
        assert pipe.layout.pixel_keys == CAMERAS and pipe.num_cameras == 2
        fused = pipe.encode([left, right])
        assert calls == [8]  # both cameras of all 4 envs in one batch
        single = FeaturePipeline(spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8), encoder, features=kind)
        alone = [single.encode(left), single.encode(right)]
    finally:
        hook.remove()
    width = FeatureKind.parse(kind).dim(64)
    assert fused.shape == (4, 2 * width)
    np.testing.assert_allclose(fused, np.concatenate(alone, axis=1), rtol=1e-5, atol=1e-5)
    averaged = FeaturePipeline(camera_space(), encoder, num_envs=4, features=kind, camera_fusion="mean")
    assert averaged.features_dim == width
    np.testing.assert_allclose(averaged.encode([left, right]), (alone[0] + alone[1]) / 2, rtol=1e-5, atol=1e-5)


def test_cameras_of_different_sizes_are_encoded_per_size(encoder):
    space = spaces.Dict({"pixels/a": spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8),
                         "pixels/b": spaces.Box(0, 255, (2 * SIZE, 2 * SIZE, 3), np.uint8)})  # fmt: skip
    small = frames(4, 2)
    large = np.random.default_rng(5).integers(0, 256, (2, 2 * SIZE, 2 * SIZE, 3), dtype=np.uint8)
    pipe = FeaturePipeline(space, encoder, num_envs=2, camera_fusion="mean")
    with torch.inference_mode():
        expected = (encoder(small).cls + encoder(large).cls).numpy() / 2
    np.testing.assert_allclose(pipe.encode([small, large]), expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    ("kind", "camera_fusion", "fusion"),
    [("cls", "concat", "flare"), ("mean", "mean", "concat"), ("cls+mean", "concat", "concat"),
     ("tokens:2x2", "concat", "flare"), ("tokens:2x2", "mean", "flare")],
)  # fmt: skip
def test_offline_rows_equal_online_observations(encoder, kind, camera_fusion, fusion):
    steps = 6
    left, right = frames(6, steps + 1), frames(7, steps + 1)
    proprio = np.random.default_rng(8).normal(size=(steps + 1, 3)).astype(np.float32)
    options = dict(features=kind, camera_fusion=camera_fusion, frame_stack=3, fusion=fusion)
    online = FeaturePipeline(camera_space(), encoder, **options)
    rows = [online.reset({"pixels/left": left[:1], "pixels/right": right[:1], "proprio": proprio[:1]})[0]]
    for t in range(1, steps + 1):
        obs = {"pixels/left": left[t : t + 1], "pixels/right": right[t : t + 1], "proprio": proprio[t : t + 1]}
        rows.append(online.step(obs)[0][0])
    offline = FeaturePipeline(camera_space(), encoder, **options).episode_inputs([left, right], proprio)
    np.testing.assert_allclose(offline, np.stack(rows), rtol=1e-5, atol=1e-5)
    # Per-camera features (a cache's rows) fused afterwards give the same inputs.
    per_camera = online.encode_cameras([left, right])
    cached = online.episode_inputs(features=online.fuse_cameras(per_camera), proprio=proprio)
    np.testing.assert_allclose(cached, offline, rtol=1e-5, atol=1e-5)
    layout = online.feature_layout
    assert layout.features_dim + layout.proprio_dim == offline.shape[1]
    assert layout.views == 3 * (2 if camera_fusion == "concat" else 1)


def two_camera_pendulum() -> gym.Env:
    """A real rendered env observing two cameras: the frame as rendered and mirrored left-right."""
    env = pendulum_image()
    image = env.observation_space
    space = spaces.Dict({"pixels/front": image, "pixels/mirror": image})
    return gym.wrappers.TransformObservation(
        env, lambda o: {"pixels/front": o, "pixels/mirror": np.ascontiguousarray(o[:, ::-1])}, space
    )


@pytest.mark.sim
@pytest.mark.parametrize("kind", ["cls", "tokens:2x2"])
def test_wrapped_two_camera_env_passes_check_env(kind):
    collect_freed_renderers()
    env = SparkObservationWrapper(two_camera_pendulum(), encoder=ENCODER, features=kind, frame_stack=2)
    try:
        width = FeatureKind.parse(kind).dim(64)
        assert env.observation_space.shape == (2 * 2 * width,)
        check_env(env, skip_render_check=True)
        obs, _ = env.reset(seed=0)
        inner = env.env
        raw, _ = inner.reset(seed=0)
        single = FeaturePipeline(spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8), ENCODER, features=kind)
        expected = np.concatenate(
            [single.encode(raw["pixels/front"][None]), single.encode(raw["pixels/mirror"][None])], 1
        )
        np.testing.assert_allclose(obs[-2 * width :], expected[0], rtol=1e-5, atol=1e-5)
    finally:
        env.close()


@pytest.mark.sim
def test_vector_wrapper_with_two_cameras_and_tokens():
    envs = gym.vector.SyncVectorEnv([two_camera_pendulum for _ in range(3)])
    wrapped = SparkVectorObservationWrapper(envs, encoder=ENCODER, features="tokens:2x2", camera_fusion="mean")
    try:
        obs, _ = wrapped.reset(seed=0)
        assert obs.shape == (3, 64 * 4) and wrapped.observation_space.contains(obs)
        obs, *_ = wrapped.step(wrapped.action_space.sample())
        assert obs.shape == (3, 256)
    finally:
        wrapped.close()


def test_invalid_feature_and_camera_options(encoder):
    image = spaces.Box(0, 255, (SIZE, SIZE, 3), np.uint8)
    with pytest.raises(ValueError, match=r"features='patches' is unknown; use 'cls', 'mean', 'cls\+mean' or 'tokens"):
        FeaturePipeline(image, encoder, features="patches")
    with pytest.raises(TypeError, match=r"features must be a string"):
        FeaturePipeline(image, encoder, features=4)
    with pytest.raises(ValueError, match=r"'tokens:2x3': the token grid must be square"):
        FeaturePipeline(image, encoder, features="tokens:2x3")
    with pytest.raises(ValueError, match=r"K = 8 is larger than the encoder's 4 x 4 patch grid .*\[1, 2, 4\]"):
        FeaturePipeline(image, encoder, features="tokens:8x8")
    with pytest.raises(ValueError, match=r"K = 3 does not divide the encoder's 4 x 4 patch grid.*\[1, 2, 4\]"):
        FeaturePipeline(image, encoder, features="tokens:3x3")
    with pytest.raises(ValueError, match=r"camera_fusion='max' is unknown; use 'concat' .* or 'mean'"):
        FeaturePipeline(camera_space(), encoder, camera_fusion="max")
    with pytest.raises(ValueError, match=r"pixel_key lists \['pixels/left'\] more than once"):
        FeaturePipeline(camera_space(), encoder, pixel_key=["pixels/left", "pixels/left"])
    with pytest.raises(ValueError, match=r"pixel_key=\[\] names no camera"):
        FeaturePipeline(camera_space(), encoder, pixel_key=[])
    with pytest.raises(ValueError, match=r"pixel_key='pixels/top' is not in the observation Dict"):
        FeaturePipeline(camera_space(), encoder, pixel_key=["pixels/left", "pixels/top"])
    with pytest.raises(TypeError, match=r"pixel_key must be a key or a list of keys"):
        FeaturePipeline(camera_space(), encoder, pixel_key=[0, 1])
    mixed = spaces.Dict({"pixels/a": image, "pixels/b": spaces.Box(0, 255, (3, SIZE, SIZE), np.uint8)})
    with pytest.raises(ValueError, match=r"mix channels-first and channels-last images"):
        FeaturePipeline(mixed, encoder)
    pipe = FeaturePipeline(camera_space(), encoder)
    with pytest.raises(ValueError, match=r"encodes 2 camera\(s\) .* got 1 frame arrays; pass one per camera"):
        pipe.encode(frames(0, 2))
    with pytest.raises(ValueError, match=r"unequal shapes .* camera_fusion='concat' needs one shape"):
        pipe.fuse_cameras([np.zeros((2, 64), np.float32), np.zeros((2, 128), np.float32)])
    averaging = FeaturePipeline(camera_space(), encoder, camera_fusion="mean")
    with pytest.raises(ValueError, match=r"unequal shapes \[\(2, 64\), \(2, 128\)\]; camera_fusion='mean' needs one"):
        averaging.fuse_cameras([np.zeros((2, 64), np.float32), np.zeros((2, 128), np.float32)])
    # An output without patch tokens cannot give pooled or token features.
    empty = EncoderOutput(cls=torch.zeros(2, 64), patches=torch.zeros(2, 0, 64))
    for kind in ("mean", "tokens:2x2"):
        with pytest.raises(ValueError, match=r"needs a square grid of patch tokens, but the encoder returned 0"):
            FeatureKind.parse(kind).extract(empty)
