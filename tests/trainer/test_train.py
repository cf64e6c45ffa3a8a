"""The training loop end to end on real small encoders and real frame files: learning, exact resume
after kill -9, atomic checkpoints, NaN stops, torchrun DDP equivalence, the result in a wrapper."""

from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from spark_gym.encoders import load_encoder
from spark_gym.trainer import SparkConfig, train
from spark_gym.trainer import checkpoint as ckpt
from spark_gym.trainer.data import PairSampling
from spark_gym.trainer.model import SparkLossConfig

ROOT = Path(__file__).resolve().parents[2]
ENCODER = "vit-micro-random"  # 32 px, 16 patches of 8 px, D = 64


def moving_square_clips(folder: Path, count: int = 4, frames: int = 120, size: int = 32) -> Path:
    """``count`` .npz clips of a bright square moving across a dark background, 30 fps."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for c in range(count):
        clip = np.full((frames, size, size, 3), 20, np.uint8)
        x0, y0 = rng.integers(0, size - 8, 2)
        vx, vy = rng.choice([-1, 1], 2) * rng.uniform(0.1, 0.3, 2)
        for t in range(frames):
            x = int(x0 + vx * t) % (size - 8)
            y = int(y0 + vy * t) % (size - 8)
            clip[t, y : y + 8, x : x + 8] = (230, 200, 40)
        np.savez(folder / f"clip{c}.npz", frames=clip)
    return folder


def config(tmp_path: Path, clip_dir: Path, **overrides) -> SparkConfig:
    base = dict(
        encoder=ENCODER,
        data=[str(clip_dir)],
        out_dir=str(tmp_path / "run"),
        batch_size=8,
        steps=6,
        warmup_steps=2,
        lr=1e-3,
        log_every=1,
        save_every=3,
        progress=False,
        tensorboard=False,
        sampling=PairSampling(image_size=32, repeats=4),
        loss=SparkLossConfig(decoder_width=64, decoder_depth=2, decoder_heads=4),
    )
    base.update(overrides)
    return SparkConfig(**base)


def cli_args(cfg: SparkConfig) -> list[str]:
    return [
        "--encoder", cfg.encoder, "--data", *cfg.data, "--out-dir", cfg.out_dir, "--batch-size", str(cfg.batch_size),
        "--steps", str(cfg.steps), "--warmup-steps", str(cfg.warmup_steps), "--lr", str(cfg.lr), "--log-every", "1",
        "--save-every", str(cfg.save_every), "--no-progress", "--no-tensorboard", "--image-size", "32",
        "--repeats", "4", "--decoder-width", "64", "--decoder-depth", "2", "--decoder-heads", "4",
    ]  # fmt: skip


def one_thread_env() -> dict[str, str]:
    # Same thread count in every run: CPU kernels may sum in another order with more threads.
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> Path:
    return moving_square_clips(tmp_path_factory.mktemp("clips"))


def test_training_lowers_the_loss_and_the_result_loads(tmp_path, clips):
    result = train(config(tmp_path, clips, steps=20, save_every=10))
    losses = [h["loss"] for h in result.history]
    assert len(losses) == 20 and all(np.isfinite(losses))
    assert np.mean(losses[-4:]) < np.mean(losses[:4])
    assert {"step", "loss", "loss_da", "loss_r", "lr", "grad_norm", "pairs_per_s"} <= set(result.history[0])
    assert result.history[0]["loss_r"] == pytest.approx(0.0, abs=1e-6)  # f_theta starts equal to f_theta0
    config_json = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config_json["encoder"] == ENCODER and config_json["sampling"]["repeats"] == 4
    adapted = load_encoder(result.encoder_dir)
    base = load_encoder(ENCODER)
    assert adapted.provenance["trainer"] == "spark" and adapted.provenance["steps"] == 20
    changed = [
        not torch.equal(a, b) for a, b in zip(adapted.state_dict().values(), base.state_dict().values(), strict=True)
    ]
    assert any(changed)


def test_result_works_in_the_observation_wrapper(tmp_path, clips):
    import gymnasium as gym

    import spark_gym.envs  # noqa: F401  (registers the SparkGym/* ids; sets MUJOCO_GL before mujoco loads)
    from spark_gym.wrappers import SparkObservationWrapper

    result = train(config(tmp_path, clips, steps=2, save_every=2))
    env = SparkObservationWrapper(
        gym.make("SparkGym/Metaworld-reach-v0", image_size=32), encoder=str(result.encoder_dir)
    )
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (64 + 4,) and np.isfinite(obs).all()
    finally:
        env.close()


def test_epochs_set_the_steps_from_the_clip_count(tmp_path, clips):
    # 4 clips, batch 8 = 2 clips x 4 repeats per step: one epoch is 2 steps, so 2.5 epochs are 5 steps
    result = train(config(tmp_path, clips, epochs=2.5, steps=999))
    assert [h["step"] for h in result.history] == [1, 2, 3, 4, 5]
    written = json.loads((tmp_path / "run" / "config.json").read_text())
    assert written["steps"] == 5 and written["epochs"] == 2.5
    assert load_encoder(result.encoder_dir).provenance["steps"] == 5
    with pytest.raises(ValueError, match=r"epochs=0 must be > 0"):
        config(tmp_path, clips, epochs=0).validate()


def test_kill_minus_9_then_resume_matches_an_uninterrupted_run(tmp_path, clips):
    reference = config(tmp_path / "a", clips, steps=9, save_every=3)
    subprocess.run(
        [sys.executable, "-m", "spark_gym.trainer", *cli_args(reference)],
        check=True,
        env=one_thread_env(),
        capture_output=True,
        timeout=600,
    )
    expected = [h["loss"] for h in json.loads((Path(reference.out_dir) / "history.json").read_text())]

    killed = config(tmp_path / "b", clips, steps=9, save_every=3)
    proc = subprocess.Popen(
        [sys.executable, "-m", "spark_gym.trainer", *cli_args(killed)],
        env=one_thread_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    folder = Path(killed.out_dir) / "checkpoints"
    deadline = time.time() + 300
    while not ckpt.list_checkpoints(folder) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    saved = ckpt.list_checkpoints(folder)
    assert saved and int(saved[-1].stem.split("-")[1]) < 9, "the run finished before it could be killed"
    subprocess.run(
        [sys.executable, "-m", "spark_gym.trainer", *cli_args(killed)],
        check=True,
        env=one_thread_env(),
        capture_output=True,
        timeout=600,
    )
    resumed = [h["loss"] for h in json.loads((Path(killed.out_dir) / "history.json").read_text())]
    assert resumed == expected  # bit-exact on CPU


def test_interrupted_checkpoint_write_leaves_nothing_loadable(tmp_path):
    class Explodes:
        def __reduce__(self):
            raise KeyboardInterrupt("killed while pickling")

    target = tmp_path / "step-00000001.pt"
    with pytest.raises(KeyboardInterrupt):
        ckpt.save_atomic({"weights": torch.zeros(1000), "boom": Explodes()}, target)
    assert not target.exists() and list(tmp_path.iterdir()) == []
    assert ckpt.list_checkpoints(tmp_path) == []


def test_nan_loss_stops_and_keeps_a_good_checkpoint(tmp_path, clips):
    cfg = config(tmp_path, clips, steps=30, save_every=1, lr=1e9, grad_clip=0.0, warmup_steps=0)
    with pytest.raises(FloatingPointError, match=r"(loss became|parameters became) (nan|inf).*last good checkpoint"):
        train(cfg)
    saved = ckpt.list_checkpoints(Path(cfg.out_dir) / "checkpoints")
    state = torch.load(saved[-1], weights_only=False)
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())


def test_resume_refuses_a_checkpoint_from_another_run(tmp_path, clips):
    train(config(tmp_path, clips, steps=3, save_every=3))
    with pytest.raises(
        ValueError,
        match=r"is from another run \(encoder: checkpoint 'vit-micro-random' vs now "
        r"'clip-tiny-random'",
    ):
        train(config(tmp_path, clips, steps=6, encoder="clip-tiny-random"))


@pytest.mark.slow
def test_torchrun_two_processes_equal_one_process(tmp_path, clips):
    one = config(tmp_path / "one", clips, steps=3, save_every=3)
    two = config(tmp_path / "two", clips, steps=3, save_every=3)
    subprocess.run(
        [sys.executable, "-m", "spark_gym.trainer", *cli_args(one)],
        check=True,
        env=one_thread_env(),
        capture_output=True,
        timeout=600,
    )
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
    out = subprocess.run(
        [*torchrun, "-m", "spark_gym.trainer", *cli_args(two)],
        env=one_thread_env(),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    a, b = load_encoder(Path(one.out_dir) / "encoder"), load_encoder(Path(two.out_dir) / "encoder")
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        torch.testing.assert_close(x, y, atol=1e-5, rtol=1e-4, msg=name)
    la = [h["loss"] for h in json.loads((Path(one.out_dir) / "history.json").read_text())]
    lb = [h["loss"] for h in json.loads((Path(two.out_dir) / "history.json").read_text())]
    np.testing.assert_allclose(la, lb, rtol=1e-5)


@pytest.mark.parametrize("objective", ["mae", "siammae"])
def test_baseline_objectives_train_and_their_result_loads(tmp_path, clips, objective):
    loss = SparkLossConfig(decoder_width=64, decoder_depth=2, decoder_heads=4, mask_ratio=0.75)
    result = train(config(tmp_path, clips, objective=objective, loss=loss, steps=16, save_every=16))
    losses = [h["loss"] for h in result.history]
    assert {"step", "loss", "loss_rec", "lr", "grad_norm"} <= set(result.history[0])
    assert "loss_da" not in result.history[0]
    assert np.mean(losses[-3:]) < np.mean(losses[:3])
    adapted = load_encoder(result.encoder_dir)
    assert adapted.provenance["trainer"] == objective
    assert json.loads((tmp_path / "run" / "config.json").read_text())["objective"] == objective


def test_activation_checkpointing_trains_identically(tmp_path, clips):
    plain = train(config(tmp_path / "a", clips, steps=3, save_every=3))
    recomputed = train(config(tmp_path / "b", clips, steps=3, save_every=3, activation_checkpointing=True))
    np.testing.assert_allclose([h["loss"] for h in plain.history], [h["loss"] for h in recomputed.history], rtol=1e-5)


def test_torch_compile_trains_like_eager(tmp_path, clips):
    # aot_eager captures the same graphs as inductor (dynamo + AOT autograd) without minutes of C++ code generation.
    eager = train(config(tmp_path / "a", clips, steps=2, save_every=2))
    compiled = train(config(tmp_path / "b", clips, steps=2, save_every=2, compile="aot_eager"))
    np.testing.assert_allclose([h["loss"] for h in eager.history], [h["loss"] for h in compiled.history], rtol=1e-4)


def test_a_registered_source_feeds_the_trainer(tmp_path, clips):
    from spark_gym.trainer import register_source
    from spark_gym.trainer.data import ArrayClips

    arrays = [np.load(path)["frames"] for path in sorted(clips.glob("*.npz"))]
    calls = []

    def rollouts(spec: str, fps: float) -> ArrayClips:
        calls.append((spec, fps))
        return ArrayClips(arrays[: int(spec)], fps=fps)

    register_source("test-rollouts", rollouts)
    result = train(config(tmp_path, clips, data=["test-rollouts:2"], batch_size=4, steps=2, save_every=2))
    assert calls == [("2", 30.0)] and len(result.history) == 2
    with pytest.raises(ValueError, match=r"names the source scheme 'nosuch', which is not registered"):
        train(config(tmp_path, clips, data=["nosuch:thing"]))
    register_source("test-broken", lambda spec, fps: [1, 2, 3])
    with pytest.raises(TypeError, match=r"the 'test-broken' source factory returned list, not a ClipSource"):
        train(config(tmp_path, clips, data=["test-broken:x"]))
    with pytest.raises(ValueError, match=r"scheme='X' must be a lower-case name"):
        register_source("X", rollouts)


def test_wandb_logs_offline(tmp_path, clips, monkeypatch):
    pytest.importorskip("wandb", reason="wandb is in the test extra")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    train(config(tmp_path, clips, steps=2, save_every=2, wandb_project="spark-gym-test"))
    runs = list((tmp_path / "run" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and any(runs[0].rglob("*.wandb"))


def test_wandb_missing_names_the_install(tmp_path, clips, monkeypatch):
    from spark_gym.errors import DependencyNotInstalled

    monkeypatch.setitem(sys.modules, "wandb", None)  # what Python does for a package that is not installed
    with pytest.raises(DependencyNotInstalled, match=r"'wandb' is not installed.*pip install \"spark-gym\[wandb\]\""):
        train(config(tmp_path, clips, steps=1, wandb_project="p"))


def test_bad_input(tmp_path, clips):
    with pytest.raises(ValueError, match=r"objective='byol' is unknown; use one of 'spark', 'mae', 'siammae', 'dino'"):
        train(config(tmp_path, clips, objective="byol"))
    with pytest.raises(ValueError, match=r"data is empty"):
        train(config(tmp_path, clips, data=[]))
    with pytest.raises(ValueError, match=r"data path '.*nowhere' does not exist"):
        train(config(tmp_path, clips, data=[str(tmp_path / "nowhere")]))
    with pytest.raises(ValueError, match=r"batch_size=6 must be a positive multiple of sampling.repeats \(4\)"):
        train(config(tmp_path, clips, batch_size=6))
    with pytest.raises(ValueError, match=r"batch_size=4 must be a positive multiple .* world size \(2\)"):
        config(tmp_path, clips, batch_size=4).validate(world_size=2)
    with pytest.raises(ValueError, match=r"holds 4 usable clips but one step needs 8"):
        train(config(tmp_path, clips, batch_size=32))
    with pytest.raises(ValueError, match=r"compile='tensorrt-x' is not a torch.compile backend"):
        train(config(tmp_path, clips, compile="tensorrt-x"))
    with pytest.raises(ValueError, match=r"precision='fp16' is unknown"):
        train(config(tmp_path, clips, precision="fp16"))


def test_trainer_imports_only_torch_numpy_and_encoders():
    third_party = {"torch", "numpy", "av", "tqdm", "tyro", "h5py", "lazy_loader"}
    allowed = third_party | {"spark_gym"} | set(sys.stdlib_module_names)
    for path in (ROOT / "spark_gym" / "trainer").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert name.split(".")[0] in allowed, f"{path.name} imports {name}"
                if name.startswith("spark_gym."):
                    assert name.split(".")[1] in ("encoders", "errors", "files", "trainer", "video"), (
                        f"{path.name} imports {name}"
                    )


def test_cli_dry_run_prints_the_plan(tmp_path, clips):
    cfg = config(tmp_path, clips)
    out = subprocess.run(
        [sys.executable, "-m", "spark_gym.cli", "train", *cli_args(cfg), "--dry-run"],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    plan = json.loads(out.stdout)
    assert plan["clips"] == 4 and plan["steps"] == 6 and plan["batch_size"] == 8
    assert plan["parameters"]["frozen"] == plan["parameters"]["encoder_total"] > 0
    assert plan["flops_per_pair_forward"] > 0 and plan["objective"] == "spark"
    assert not (Path(cfg.out_dir) / "checkpoints").exists()  # nothing trained


def test_a_second_trainer_on_a_busy_run_folder_is_refused_and_a_dead_ones_lock_is_gone(tmp_path, clips):
    from spark_gym.files import exclusive_folder

    cfg = config(tmp_path, clips, steps=2, save_every=1)
    run = [sys.executable, "-m", "spark_gym.trainer", *cli_args(cfg)]
    with exclusive_folder(cfg.out_dir, "a test"):  # this process is the other run
        busy = subprocess.run(run, capture_output=True, text=True, timeout=300, env=one_thread_env())
    assert busy.returncode == 1 and "Traceback" not in busy.stderr
    assert f"spark-gym train: error: '{cfg.out_dir}' is in use by pid {os.getpid()}" in busy.stderr
    assert not (Path(cfg.out_dir) / "checkpoints").exists()  # it wrote nothing
    hold = (
        "import time; from spark_gym.files import exclusive_folder\n"
        f"with exclusive_folder({cfg.out_dir!r}, 'x'): print('held', flush=True); time.sleep(600)"
    )
    holder = subprocess.Popen([sys.executable, "-c", hold], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    holder.kill()  # kill -9: the kernel drops its lock
    holder.wait()
    done = subprocess.run(run, capture_output=True, text=True, timeout=300, env=one_thread_env())
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(json.loads((Path(cfg.out_dir) / "history.json").read_text())) == 2
