"""Learned DMC experts (``spark_gym.demos.experts.dmc``) and their training script, on the real simulator."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
from spark_gym.demos.experts import make_expert
from spark_gym.demos.experts.dmc import WEIGHTS_DIR, DMCExpert, DMCStateEnv, NumpyActor, weights_name
from spark_gym.envs.dmc import PAPER_TASKS, DMCPixelEnv

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "dmc_experts.py"
SIZE = 32  # pixels are never looked at here


def load_script():
    spec = importlib.util.spec_from_file_location("dmc_experts", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def make() -> Iterator[Callable[..., DMCPixelEnv]]:
    envs: list = []

    def _make(domain: str, task: str) -> DMCPixelEnv:
        env = DMCPixelEnv(domain, task, image_size=SIZE)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


def random_actor(state_dim: int, action_dim: int, seed: int = 0) -> NumpyActor:
    rng = np.random.default_rng(seed)
    hidden = [(rng.normal(0, 0.3, (16, state_dim)), rng.normal(0, 0.1, 16))]
    mu = (rng.normal(0, 0.3, (action_dim, 16)), rng.normal(0, 0.1, action_dim))
    return NumpyActor(hidden, mu, -np.ones(action_dim), np.ones(action_dim))


@pytest.mark.slow  # importing torch and SB3 and 50 updates: ~10 s of CPU
def test_numpy_actor_equals_sb3_predict(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import SAC

    env = DMCStateEnv("walker", "stand")
    model = SAC("MlpPolicy", env, buffer_size=1000, learning_starts=0, batch_size=32, seed=0, device="cpu")
    model.learn(50)  # a few updates so the weights are not those of the initialiser
    actor = load_script().export_actor(model)
    actor.save(tmp_path / "actor.npz")
    loaded = NumpyActor.load(tmp_path / "actor.npz")
    rng = np.random.default_rng(0)
    states = [env.reset(seed=1)[0], *rng.normal(0, 3, (64, 24))]
    for state in states:
        expected, _ = model.predict(state, deterministic=True)
        np.testing.assert_allclose(loaded(state), expected, atol=1e-5)
    batch = np.stack(states)
    np.testing.assert_allclose(loaded(batch), model.predict(batch, deterministic=True)[0], atol=1e-5)
    assert loaded(batch).dtype == np.float32
    env.close()


@pytest.mark.parametrize(("domain", "task"), PAPER_TASKS)
def test_state_env_observation_is_registered_info_state(make, tmp_path, domain, task):
    pixel_env, state_env = make(domain, task), DMCStateEnv(domain, task)
    actor = random_actor(pixel_env.state_dim, pixel_env.action_space.shape[0])
    actor.save(tmp_path / f"{weights_name(domain, task)}.npz")
    expert = DMCExpert(pixel_env, weights_dir=tmp_path)
    assert state_env.state_keys == pixel_env.state_keys
    _, info = pixel_env.reset(seed=3)
    state, _ = state_env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        assert state.dtype == np.float64 and state_env.observation_space.contains(state)
        np.testing.assert_array_equal(state, info["state"])
        np.testing.assert_array_equal(expert.state(), info["state"])
        action = rng.uniform(-1, 1, pixel_env.action_space.shape).astype(np.float32)
        _, reward, *_, info = pixel_env.step(action)
        state, state_reward, *_ = state_env.step(action)
        assert state_reward == reward
    _, info = pixel_env.reset(seed=2**40)  # beyond RandomState's int seeds: both split it into words
    np.testing.assert_array_equal(state_env.reset(seed=2**40)[0], info["state"])
    state_env.close()


def test_state_env_action_repeat_holds_the_action_and_sums_rewards():
    single, repeated = DMCStateEnv("cheetah", "run"), DMCStateEnv("cheetah", "run", action_repeat=4)
    state, _ = single.reset(seed=5)
    np.testing.assert_array_equal(repeated.reset(seed=5)[0], state)
    rng = np.random.default_rng(0)
    calls, total, done = 0, 0.0, False
    while not done:
        action = rng.uniform(-1, 1, single.action_space.shape).astype(np.float32)
        expected_reward = 0.0
        for _ in range(4):
            expected_state, reward, *_, info_single = single.step(action)
            expected_reward += reward
        state, reward, terminated, truncated, info = repeated.step(action)
        np.testing.assert_array_equal(state, expected_state)
        assert reward == pytest.approx(expected_reward, abs=1e-12)
        calls, total, done = calls + 1, total + reward, terminated or truncated
    assert calls == 250 and truncated and not terminated  # 1000 control steps
    assert info["score"] == pytest.approx(total / 1000) == pytest.approx(info_single["score"])
    single.close(), repeated.close()
    with pytest.raises(ValueError, match="action_repeat=0 must be an int >= 1"):
        DMCStateEnv("cheetah", "run", action_repeat=0)


def test_expert_holds_its_action_for_the_trained_action_repeat(make, tmp_path):
    env = make("cheetah", "run")
    actor = random_actor(env.state_dim, env.action_space.shape[0])
    actor.save(tmp_path / "dmc-cheetah-run.npz")
    record = {"state_keys": list(env.state_keys), "action_repeat": 3}
    (tmp_path / "dmc-cheetah-run.json").write_text(json.dumps(record))
    expert = DMCExpert(env, weights_dir=tmp_path)
    for seed in (1, 2):  # a second episode starts a new hold at its first step
        _, info = env.reset(seed=seed)
        expert.reset()
        for step in range(10):
            if step % 3 == 0:
                decided = actor(info["state"])
            action = expert.act()
            np.testing.assert_array_equal(action, decided)
            _, _, _, _, info = env.step(action)
    with_repeat_1 = DMCExpert(env, weights_dir=tmp_path)
    with_repeat_1.action_repeat = 1
    env.reset(seed=1), with_repeat_1.reset()
    first = with_repeat_1.act()
    _, _, _, _, info = env.step(first)
    np.testing.assert_array_equal(with_repeat_1.act(), actor(info["state"]))
    assert not np.array_equal(actor(info["state"]), first)


def test_expert_state_is_the_observed_state_through_contacts(make):
    # finger's touch sensors: re-reading them from the physics after a render (mj_forward) gives other values.
    if not (WEIGHTS_DIR / "dmc-finger-spin.npz").exists():
        pytest.skip("no committed weights for finger-spin")
    env = make("finger", "spin")
    expert = DMCExpert(env)
    _, info = env.reset(seed=0)
    expert.reset()
    touch = env.state_slices["touch"]
    touched = 0
    for _ in range(100):  # the spinner is touched on a few steps of each turn
        np.testing.assert_array_equal(expert.state(), info["state"])
        _, _, _, _, info = env.step(expert.act())
        touched += bool(np.any(info["state"][touch]))
    assert touched >= 5  # the finger was on the spinner: the case that differed
    with pytest.raises(RuntimeError, match="call reset"):
        DMCExpert(make("finger", "spin")).state()


@pytest.mark.slow
def test_training_script_trains_resumes_and_skips(tmp_path):
    pytest.importorskip("stable_baselines3")
    weights = tmp_path / "weights"
    common = ["--tasks", "reacher-easy", "--steps", "400", "--learning-starts", "100", "--eval-every", "200"]
    common += ["--eval-episodes", "1", "--final-episodes", "1", "--log-every", "100", "--checkpoint-every", "200"]
    common += ["--work-dir", str(tmp_path / "runs"), "--weights-dir", str(weights)]

    def run(*extra: str, repeat: str = "2") -> str:
        done = subprocess.run(
            [sys.executable, str(SCRIPT), *common, "--action-repeat", repeat, *extra],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr[-3000:]
        return done.stdout

    out = run("--session-steps", "200")  # a run stopped half way, as a killed one would be
    assert "session stopped at 200/400" in out and not weights.exists()
    with pytest.raises(AssertionError, match=r"trained with action repeat 2, not 1; pass --action-repeat 2"):
        run(repeat="1")
    out = run()
    assert "resumed at 200 steps" in out
    record = json.loads((weights / "dmc-reacher-easy.json").read_text())
    assert record["training_steps"] == 400 and [e["step"] for e in record["eval_curve"]] == [200, 400]
    assert record["action_repeat"] == 2 and record["control_steps"] == 800
    assert record["state_keys"] == ["position", "to_target", "velocity"] and len(record["final_scores"]) == 1
    # Never accepted (reacher-easy's default bar is 0.9): the best-checked actor is the result.
    assert record["stop_reason"] == "max_steps 400 reached" and record["checks"][-1]["scores"] == record["final_scores"]
    assert set(record["versions"]) >= {"stable-baselines3", "dm-control"}
    assert NumpyActor.load(weights / "dmc-reacher-easy.npz").state_dim == 6
    assert "weights exist" in run()
    assert (tmp_path / "runs" / "driver.log").read_text().count("reacher-easy: done") == 1


def episode_return(env: DMCPixelEnv, policy: Callable[[], np.ndarray], steps: int) -> float:
    env.reset(seed=7)
    total = 0.0
    for _ in range(steps):
        total += env.step(policy())[1]
    return total


@pytest.mark.slow
@pytest.mark.parametrize(("domain", "task"), PAPER_TASKS)
def test_committed_expert_beats_random(make, domain, task):
    if not (WEIGHTS_DIR / f"{weights_name(domain, task)}.npz").exists():
        pytest.skip(f"no committed weights for {domain}-{task} yet")
    env = make(domain, task)
    expert = make_expert(env)
    assert isinstance(expert, DMCExpert)
    rng = np.random.default_rng(0)
    steps = 300
    expert_return = episode_return(env, expert.act, steps)
    random_return = episode_return(env, lambda: rng.uniform(-1, 1, env.action_space.shape), steps)
    # Per-step rewards are in [0, 1]: the expert earns at least a third of the maximum and far more than chance.
    assert expert_return > max(0.33 * steps, 3 * random_return), (expert_return, random_return)


def test_invalid_input(make, tmp_path):
    env = make("walker", "stand")
    with pytest.raises(
        FileNotFoundError, match=r"no expert weights for DMC walker-stand.*dmc_experts.py --tasks walker-"
    ):
        DMCExpert(env, weights_dir=tmp_path)
    random_actor(24, 6).save(tmp_path / "dmc-walker-stand.npz")
    (tmp_path / "dmc-walker-stand.json").write_text(json.dumps({"state_keys": ["height", "orientations"]}))
    with pytest.raises(ValueError, match="trained on state keys"):
        DMCExpert(env, weights_dir=tmp_path)
    random_actor(5, 6).save(tmp_path / "dmc-walker-stand.npz")
    (tmp_path / "dmc-walker-stand.json").unlink()
    with pytest.raises(ValueError, match="takes 5-d states, the env's are 24"):
        DMCExpert(env, weights_dir=tmp_path)
    with pytest.raises(ValueError, match="takes states of 5 numbers"):
        NumpyActor.load(tmp_path / "dmc-walker-stand.npz")(np.zeros(24))
    state_env = DMCStateEnv("walker", "stand")
    with pytest.raises(TypeError, match="pass the unwrapped registered env"):
        DMCExpert(state_env)
    state_env.close()


def test_expert_imports_neither_torch_nor_sb3():
    code = "import sys, spark_gym.demos.experts.dmc; print(sorted({'torch', 'stable_baselines3'} & set(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.strip() == "[]"
