"""spark_gym.sb3 on real SparkGym envs and real (random-weight) encoders: features, auto-reset, learning, errors."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecTransposeImage

from spark_gym.encoders import load_encoder
from spark_gym.sb3 import SparkFeaturesExtractor, SparkVecEnvWrapper, make_sb3_env
from spark_gym.wrappers import SparkObservationWrapper

from .conftest import DIM, DMC, ENCODER, METAWORLD, SIZE, VecTap, actions, task_venv


@pytest.fixture(scope="module")
def encoder():
    return load_encoder(ENCODER)


def cls(encoder, frame: np.ndarray) -> np.ndarray:
    """The reference: one frame through the encoder on its own, float32 (D,)."""
    with torch.no_grad():
        return encoder(frame[None]).cls[0].float().numpy()


def fuse(history: list[np.ndarray], fusion: str) -> np.ndarray:
    """concat: [f_1..f_k]; flare: successive differences then the newest, written out independently."""
    if fusion == "concat":
        return np.concatenate(history)
    return np.concatenate([b - a for a, b in itertools.pairwise(history)] + [history[-1]])


# -- the VecEnv wrapper ------------------------------------------------------------------------------
@pytest.mark.sim
@pytest.mark.parametrize(
    ("env_id", "fusion"), [(DMC, "concat"), (DMC, "flare"), pytest.param(METAWORLD, "flare", marks=pytest.mark.slow)]
)
def test_features_equal_encoder_across_steps_and_auto_resets(encoder, closing, env_id, fusion):
    stack = 3
    tap = VecTap(task_venv(env_id, lengths=[3, 4]))  # staggered episode ends: per-env history resets
    env = SparkVecEnvWrapper(tap, encoder=ENCODER, frame_stack=stack, fusion=fusion)
    closing.append(env)
    has_proprio = env_id == METAWORLD
    proprio_dim = 4 if has_proprio else 0
    assert env.observation_space.shape == (stack * DIM + proprio_dim,)
    assert env.observation_space.dtype == np.float32

    def expected(history: list[np.ndarray], raw: dict) -> np.ndarray:
        parts = [fuse(history, fusion)] + ([np.asarray(raw["proprio"], np.float32)] if has_proprio else [])
        return np.concatenate(parts)

    obs = env.reset()
    histories = [[cls(encoder, tap.last_obs["pixels"][i])] * stack for i in range(2)]
    rng = np.random.default_rng(0)
    ends = 0
    for step in range(8):
        for i in range(2):
            raw = {k: v[i] for k, v in tap.last_obs.items()}
            np.testing.assert_allclose(obs[i], expected(histories[i], raw), atol=1e-5, rtol=0, err_msg=f"step {step}")
            assert env.observation_space.contains(obs[i])
        obs, _, dones, infos = env.step(actions(env, rng))
        assert obs.shape == (2, stack * DIM + proprio_dim) and obs.dtype == np.float32
        for i in range(2):
            new = cls(encoder, tap.last_obs["pixels"][i])
            if dones[i]:
                ends += 1
                raw_end = tap.last_infos[i]["terminal_observation"]
                end = expected([*histories[i][1:], cls(encoder, raw_end["pixels"])], raw_end)
                np.testing.assert_allclose(infos[i]["terminal_observation"], end, atol=1e-5, rtol=0)
                assert env.observation_space.contains(infos[i]["terminal_observation"])
                assert "episode" in infos[i]  # the Monitor's episode record passes through
                histories[i] = [new] * stack
            else:
                histories[i] = [*histories[i][1:], new]
    assert ends == 2 + 2  # env 0 ends at steps 3 and 6, env 1 at 4 and 8


@pytest.mark.sim
def test_check_env_on_the_gymnasium_wrapper_and_vec_spaces(closing):
    single = SparkObservationWrapper(gym.make(DMC, image_size=SIZE), encoder=ENCODER, frame_stack=2, fusion="flare")
    closing.append(single)
    check_env(single, warn=True, skip_render_check=True)

    env = make_sb3_env(DMC, 2, encoder=ENCODER, image_size=SIZE, seed=0, frame_stack=2)
    closing.append(env)
    assert env.num_envs == 2 and env.observation_space == single.observation_space
    assert env.action_space == single.action_space
    obs = env.reset()
    assert obs.shape == (2, 2 * DIM) and obs.dtype == np.float32
    assert all(env.observation_space.contains(o) for o in obs)
    assert len(env.reset_infos) == 2
    assert env.get_attr("image_size") == [SIZE, SIZE]  # SB3's attribute forwarding reaches the sub-envs

    # Channels-first frames (what VecTransposeImage gives) encode to the same features as the (H, W, 3) twin.
    plain = SparkVecEnvWrapper(task_venv(DMC, lengths=[5], seed=7), encoder=ENCODER)
    closing.append(plain)
    transposed = SparkVecEnvWrapper(VecTransposeImage(task_venv(DMC, lengths=[5], seed=7)), encoder=ENCODER)
    closing.append(transposed)
    assert transposed.layout.channels_first
    np.testing.assert_allclose(transposed.reset(), plain.reset(), atol=1e-5, rtol=0)


@pytest.mark.sim
def test_ppo_learns_on_features_and_reloads(tmp_path, closing):
    env = make_sb3_env(DMC, 2, encoder=ENCODER, image_size=SIZE, seed=0, frame_stack=2, fusion="flare")
    closing.append(env)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    assert model.num_timesteps == 64
    obs = env.reset()
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "ppo")
    loaded = PPO.load(tmp_path / "ppo", env=env, device="cpu")
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    trained, reloaded = model.policy.state_dict(), loaded.policy.state_dict()
    assert trained.keys() == reloaded.keys()
    for key, value in trained.items():
        torch.testing.assert_close(reloaded[key], value, rtol=0, atol=0)


@pytest.mark.sim
@pytest.mark.slow
def test_check_env_on_the_gymnasium_wrapper_with_proprio(closing):
    single = SparkObservationWrapper(gym.make(METAWORLD, image_size=SIZE), encoder=ENCODER)
    closing.append(single)
    assert single.observation_space.shape == (DIM + 4,)
    check_env(single, warn=True, skip_render_check=True)


@pytest.mark.sim
@pytest.mark.slow
def test_sac_mlp_on_features_with_proprio(closing):
    env = make_sb3_env(METAWORLD, 1, encoder=ENCODER, image_size=SIZE, seed=0, max_episode_steps=20)
    closing.append(env)
    assert env.observation_space.shape == (DIM + 4,)
    model = SAC("MlpPolicy", env, buffer_size=200, learning_starts=16, batch_size=16, seed=0, device="cpu")
    model.learn(48)
    assert model.num_timesteps == 48 and len(model.ep_info_buffer) == 2


@pytest.mark.sim
@pytest.mark.slow
def test_subproc_workers_match_dummy(closing):
    kwargs = dict(encoder=ENCODER, image_size=SIZE, seed=3, frame_stack=2, max_episode_steps=4)
    dummy = make_sb3_env(DMC, 2, **kwargs)
    closing.append(dummy)
    spawned = make_sb3_env(DMC, 2, vec_env="subproc", **kwargs)
    closing.append(spawned)
    np.testing.assert_allclose(spawned.reset(), dummy.reset(), atol=1e-5, rtol=0)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(5):
        act = actions(dummy, rng)
        a, _, done_a, info_a = spawned.step(act)
        b, _, done_b, info_b = dummy.step(act)
        np.testing.assert_allclose(a, b, atol=1e-5, rtol=0)
        np.testing.assert_array_equal(done_a, done_b)
        for i in np.flatnonzero(done_a):
            ends += 1
            end_a, end_b = info_a[i]["terminal_observation"], info_b[i]["terminal_observation"]
            assert end_a.shape == (2 * DIM,)
            np.testing.assert_allclose(end_a, end_b, atol=1e-5, rtol=0)
    assert ends == 2


# -- the features extractor --------------------------------------------------------------------------
def test_extractor_equals_encoder_for_each_input_convention(encoder):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (3, SIZE, SIZE, 3), dtype=np.uint8)
    reference = np.stack([cls(encoder, f) for f in frames])
    chw = torch.from_numpy(frames).permute(0, 3, 1, 2).float()
    image = spaces.Box(0, 255, (3, SIZE, SIZE), np.uint8)  # what VecTransposeImage gives the policy
    # SB3's default normalize_images=True: the policy has already divided by 255.
    scaled = SparkFeaturesExtractor(image, encoder=ENCODER)
    assert scaled.features_dim == DIM
    np.testing.assert_allclose(scaled(chw / 255.0).numpy(), reference, atol=1e-5, rtol=0)
    raw = SparkFeaturesExtractor(image, encoder=ENCODER, normalize_images=False)
    np.testing.assert_allclose(raw(chw).numpy(), reference, atol=1e-5, rtol=0)
    # A float channels-last image space in [0, 1] passes through unscaled and is transposed here.
    last = SparkFeaturesExtractor(spaces.Box(0.0, 1.0, (SIZE, SIZE, 3), np.float32), encoder=ENCODER)
    np.testing.assert_allclose(last(torch.from_numpy(frames).float() / 255.0).numpy(), reference, atol=1e-5, rtol=0)
    # A Dict: the CLS feature then the proprio vector.
    proprio = torch.arange(12, dtype=torch.float32).view(3, 4)
    both = spaces.Dict({"pixels": image, "proprio": spaces.Box(-np.inf, np.inf, (4,), np.float32)})
    mixed = SparkFeaturesExtractor(both, encoder=ENCODER)
    assert mixed.features_dim == DIM + 4
    out = mixed({"pixels": chw / 255.0, "proprio": proprio}).numpy()
    np.testing.assert_allclose(out, np.concatenate([reference, proprio.numpy()], axis=1), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match=r"float images must lie in \[0, 1\].*normalize_images=False"):
        scaled(chw)


def test_frozen_extractor_has_no_gradients_and_stays_in_eval():
    image = spaces.Box(0, 255, (3, SIZE, SIZE), np.uint8)
    frozen = SparkFeaturesExtractor(image, encoder=ENCODER)
    frozen.train(True)
    assert frozen.training and not frozen.encoder.training
    assert not any(p.requires_grad for p in frozen.parameters())
    assert not frozen(torch.rand(2, 3, SIZE, SIZE)).requires_grad
    tuned = SparkFeaturesExtractor(image, encoder=ENCODER, trainable=True)
    tuned.train(True)
    assert tuned.encoder.training and all(p.requires_grad for p in tuned.encoder.parameters())
    tuned(torch.rand(2, 3, SIZE, SIZE)).sum().backward()
    assert all(p.grad is not None for p in tuned.encoder.blocks.parameters())


@pytest.mark.sim
@pytest.mark.parametrize("trainable", [True, False])
def test_sac_with_extractor_fine_tunes_only_when_trainable(tmp_path, trainable):
    env = make_vec_env(DMC, n_envs=1, seed=0, env_kwargs=dict(image_size=SIZE, max_episode_steps=40))
    policy_kwargs = dict(
        features_extractor_class=SparkFeaturesExtractor,
        features_extractor_kwargs=dict(encoder=ENCODER, trainable=trainable),
        net_arch=[32, 32],
    )
    model = SAC(
        "MultiInputPolicy",
        env,
        policy_kwargs=policy_kwargs,
        buffer_size=200,
        learning_starts=32,  # then 32 gradient steps
        batch_size=16,
        seed=0,
        device="cpu",
    )
    try:
        extractors = {
            "actor": model.actor.features_extractor,
            "critic": model.critic.features_extractor,
            "target": model.critic_target.features_extractor,
        }
        assert len({id(e.encoder) for e in extractors.values()}) == 3  # one copy per network
        start = {name: {k: v.clone() for k, v in e.encoder.state_dict().items()} for name, e in extractors.items()}
        model.learn(64)
        assert model.num_timesteps == 64
        for name in ("actor", "critic"):
            now = extractors[name].encoder.state_dict()
            changed = [k for k, v in now.items() if not torch.equal(v, start[name][k])]
            if trainable:
                assert changed, f"the {name}'s encoder did not change"
            else:
                assert not changed, f"the frozen {name}'s encoder changed: {changed[:3]}"
                assert not extractors[name].encoder.training
        if not trainable:  # Polyak averaging of two equal tensors may round by an ulp, no more
            for k, v in extractors["target"].encoder.state_dict().items():
                torch.testing.assert_close(v, start["target"][k], rtol=0, atol=1e-6)

        obs = env.reset()
        before, _ = model.predict(obs, deterministic=True)
        model.save(tmp_path / "sac")
        loaded = SAC.load(tmp_path / "sac", env=env, device="cpu")
        after, _ = loaded.predict(obs, deterministic=True)
        np.testing.assert_allclose(after, before, atol=1e-6, rtol=0)
        assert loaded.actor.features_extractor.trainable is trainable
    finally:
        env.close()


# -- bad input --------------------------------------------------------------------------------------
@pytest.mark.sim
def test_invalid_input(closing):
    pixels = task_venv(DMC, lengths=[5])
    closing.append(pixels)
    state_only = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    closing.append(state_only)
    with pytest.raises(ValueError, match=r"SparkVecEnvWrapper: the observation space Box.* holds no image.*"):
        SparkVecEnvWrapper(state_only, encoder=ENCODER)
    no_image = DummyVecEnv([lambda: gym.wrappers.FilterObservation(gym.make(METAWORLD, image_size=SIZE), ["proprio"])])
    closing.append(no_image)
    with pytest.raises(ValueError, match=r"observation space Dict.* holds no image.*AddRenderObservation"):
        SparkVecEnvWrapper(no_image, encoder=ENCODER)
    with pytest.raises(ValueError, match=r"encoder='vit-nano-random' is not a preset.*Did you mean"):
        SparkVecEnvWrapper(pixels, encoder="vit-nano-random")
    with pytest.raises(ValueError, match=r"frame_stack=0 must be >= 1"):
        SparkVecEnvWrapper(pixels, encoder=ENCODER, frame_stack=0)
    with pytest.raises(ValueError, match=r"fusion='mean' is unknown; use 'concat' or 'flare'"):
        SparkVecEnvWrapper(pixels, encoder=ENCODER, fusion="mean")
    with pytest.raises(ValueError, match=r"pixel_key='rgb' is not in the observation Dict"):
        SparkVecEnvWrapper(pixels, encoder=ENCODER, pixel_key="rgb")
    with pytest.raises(TypeError, match=r"wraps a stable_baselines3 VecEnv, got .*DummyVecEnv\(\[lambda: env\]\)"):
        SparkVecEnvWrapper(gym.make("Pendulum-v1"), encoder=ENCODER)
    with pytest.raises(TypeError, match=r"encoder must be a preset name.*got int"):
        SparkVecEnvWrapper(pixels, encoder=3)

    with pytest.raises(ValueError, match=r"SparkFeaturesExtractor: the observation space Box.* holds no image"):
        SparkFeaturesExtractor(spaces.Box(-1.0, 1.0, (4,), np.float32), encoder=ENCODER)
    image = spaces.Box(0, 255, (3, SIZE, SIZE), np.uint8)
    with pytest.raises(ValueError, match=r"encoder='vit-nano-random' is not a preset"):
        SparkFeaturesExtractor(image, encoder="vit-nano-random")
    with pytest.raises(TypeError, match=r"encoder must be a preset name.*\(a string: policy kwargs are saved"):
        SparkFeaturesExtractor(image, encoder=load_encoder(ENCODER))
    with pytest.raises(TypeError, match=r"trainable must be True or False, got 'yes'"):
        SparkFeaturesExtractor(image, encoder=ENCODER, trainable="yes")

    with pytest.raises(ValueError, match=r"env_id='SparkGym/DMC-reacher-eazy-v0' is not registered.*Did you mean"):
        make_sb3_env("SparkGym/DMC-reacher-eazy-v0", encoder=ENCODER)
    with pytest.raises(ValueError, match=r"n_envs=0 must be an int >= 1"):
        make_sb3_env(DMC, 0, encoder=ENCODER)
    with pytest.raises(ValueError, match=r"vec_env='thread' is unknown; use 'dummy' or 'subproc'"):
        make_sb3_env(DMC, encoder=ENCODER, vec_env="thread")
    with pytest.raises(ValueError, match=r"make_sb3_env: fusion='mean' is unknown"):
        make_sb3_env(DMC, encoder=ENCODER, fusion="mean")
